"""Per-call cost of one co-simulation round trip per FMU through fmpy, and the adapter's share.

A round trip is fmi2SetReal(all inputs) + fmi2DoStep(h = 0.01 s) + fmi2GetReal(all outputs),
timed through fmpy's FMU2Slave API (Python lists), through the bare ctypes functions with
preallocated arrays, and as one stage of the master's C kernel (orchestrator/host/program.py: the
three calls made from C, as the master makes them).
The physics share is the same core call timed alone in-process (Plant.advance,
WindField.sample, Reference.sample, Sensors.measure, controller.step); the rest is the
adapter: the FMI C wrapper, ctypes in fmpy and the slave's Python bookkeeping.

    python benchmarks/bench_fmus.py [--n 2000] [--fmus DIR]
    python benchmarks/bench_fmus.py --start 3 [--fmus DIR]   # fresh host processes instead

``--start N``: N fresh host processes one after another, each loading the five FMUs of the HC
loop through fmpy from new extraction folders (as every new fmpy or libcosim process does) and
taking one step of each; printed per process: wall time and CPU time (children's user + system,
the sturdier figure on a shared machine). The FMUs' per-user code cache (``TEDHR_FMU_CACHE``,
fmus/stamp.py) starts empty in a temporary folder, so process 1 compiles numba's kernels and
later ones reuse them; FMUs built before the cache existed compile in every process.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from tedhr_fmu.controllers import make_controller
from tedhr_fmu.dynamics import Plant
from tedhr_fmu.geometry import hover_input
from tedhr_fmu.params import SensorParams, VehicleParams, WindParams
from tedhr_fmu.references import make_reference
from tedhr_fmu.sensors import Sensors, exact_measurement
from tedhr_fmu.wind import WindField

H = 0.01


def _best(fn, n: int, repeat: int = 3) -> float:
    for _ in range(min(200, n)):
        fn()
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def _fmu_round_trip(path: Path, params: dict, n: int) -> float:
    md = read_model_description(str(path))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
    fmu.instantiate()
    vr = {v.name: v.valueReference for v in md.modelVariables}
    ins = [v for v in md.modelVariables if v.causality == "input"]
    outs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
    vin = [v.valueReference for v in ins]
    xin = [float(v.start) for v in ins]
    if md.modelName == "TedhrPlant":  # hover input, in the air
        u = hover_input(VehicleParams())
        xin = [u[int(v.name[2]) - 1] if v.name.startswith("u[") else float(v.start) for v in ins]
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    for name, value in params.items():
        if isinstance(value, bool):
            fmu.setBoolean([vr[name]], [value])
        elif isinstance(value, int):
            fmu.setInteger([vr[name]], [value])
        else:
            fmu.setReal([vr[name]], [value])
    fmu.exitInitializationMode()
    t = [0.0]

    def once():
        fmu.setReal(vin, xin)
        fmu.doStep(t[0], H)
        t[0] += H
        fmu.getReal(outs)

    cost = _best(once, n)
    # the same with preallocated ctypes arrays and the bare ctypes functions, as orchestrator/host/fmu.py calls them
    from fmpy.fmi2 import fmi2Real, fmi2ValueReference
    c_vin, c_xin = (fmi2ValueReference * len(vin))(*vin), (fmi2Real * len(xin))(*xin)
    c_outs, c_out = (fmi2ValueReference * len(outs))(*outs), (fmi2Real * len(outs))()
    set_real, do_step, get_real, comp = fmu.dll.fmi2SetReal, fmu.dll.fmi2DoStep, fmu.dll.fmi2GetReal, fmu.component

    def bare():
        set_real(comp, c_vin, len(vin), c_xin)
        do_step(comp, t[0], H, 1)
        t[0] += H
        get_real(comp, c_outs, len(outs), c_out)

    cost_bare = _best(bare, n)
    fmu.terminate()
    fmu.freeInstance()
    return cost, cost_bare, _stage_round_trip(path, params, [v.name for v in ins], xin, n)


def _stage_round_trip(path: Path, params: dict, ins: list[str], xin: list[float], n: int) -> float:
    from tedhr_fmu.orchestrator.host import program
    from tedhr_fmu.orchestrator.host.fmu import Fmu
    f = Fmu(path, "bench-stage")
    f.start(params)
    ln = f.link(ins, [v.name for v in f.md.modelVariables if v.causality == "output"])
    ln.ain[:] = xin
    stage, t = f.stage([program.exchange(ln, 0)]), [0.0]

    def staged():
        stage(t[0], H)
        t[0] += H

    cost = _best(staged, n)
    f.close()
    return cost


def _core_calls() -> dict[str, callable]:
    vp = VehicleParams()
    plant = Plant(vp, 0.005, np.array([0, 0, 1.0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0]))
    u = hover_input(vp)
    wind = WindField(WindParams(w20=10.0, seed=1))
    sens = Sensors(SensorParams(seed=1))
    ref = make_reference("steps")
    s = ref.sample(12.0)
    m = exact_measurement(s.p, s.v, s.q, s.omega)
    ctrls = {k: make_controller(k) for k in ("fc", "hc")}
    tw, tr = [0.0], [0.0]
    p, v, q, w = np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3)

    def wind_call():
        tw[0] += H
        wind.sample(tw[0], np.array([0, 0, 1.0]), v)

    def ref_call():
        tr[0] += H
        ref.sample(tr[0])

    return {
        "TedhrPlant": lambda: plant.advance(H, u, np.zeros(3), 1.225),
        "TedhrWind": wind_call,
        "TedhrReference": ref_call,
        "TedhrSensors": lambda: sens.measure(p, v, q, w),
        "TedhrFC": lambda: ctrls["fc"].step(12.0, m, s),
        "TedhrHC": lambda: ctrls["hc"].step(12.0, m, s),
    }


PARAMS = {"TedhrPlant": {"p_start[3]": 1.0}, "TedhrWind": {"w20": 10.0, "seed": 1},
          "TedhrReference": {}, "TedhrSensors": {"seed": 1}, "TedhrFC": {}, "TedhrHC": {}}


_HOST = """
import os, shutil, sys, tempfile
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
dirs = []
for path in sys.argv[1:]:
    md = read_model_description(path)
    d = extract(path, tempfile.mkdtemp())
    dirs.append(d)
    f = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
    f.instantiate()
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    f.exitInitializationMode()
    f.doStep(0.0, 0.01)
for d in dirs:  # only now: the FMUs of one build share the code imported from the first folder
    shutil.rmtree(d, ignore_errors=True)
sys.stdout.flush()
os._exit(0)
"""


def host_start(folder: Path, runs: int, cache: Path) -> list[tuple[float, float]]:
    """(wall, CPU) seconds of ``runs`` fresh host processes loading the HC loop's FMUs (see module doc)."""
    import os
    import resource
    import subprocess
    import sys
    fmus = [str(folder / f"{m}.fmu") for m in ("TedhrReference", "TedhrSensors", "TedhrHC", "TedhrPlant", "TedhrWind")]
    env = dict(os.environ, TEDHR_FMU_CACHE=str(cache))
    out = []
    for _ in range(runs):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", _HOST, *fmus], check=True, env=env, cwd=tempfile.gettempdir())
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        out.append((wall, after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--fmus", default=None, help="folder with built FMUs (default: build into a temp folder)")
    ap.add_argument("--start", type=int, default=0, metavar="N", help="time N fresh host processes instead")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(args.fmus) if args.fmus else Path(tmp)
        if not args.fmus:
            from tedhr_fmu.fmus.build import build_all
            build_all(folder)
        if args.start:
            for k, (wall, cpu) in enumerate(host_start(folder, args.start, Path(tmp) / "cache"), 1):
                print(f"host process {k}: {wall:.2f} s wall, {cpu:.2f} s CPU (5 FMUs loaded, one step each)")
            return
        core = _core_calls()
        print(f"round trip = setReal(inputs) + doStep({H}) + getReal(outputs), best of 3 x {args.n} calls;")
        print("'fmpy API': FMU2Slave.setReal/getReal with Python lists; 'bare': preallocated ctypes arrays and")
        print("the bare ctypes functions; 'stage': one call of the master's C kernel making the three calls.")
        print("adapter = stage round trip - core call alone")
        print(f"{'FMU':<16}{'fmpy API [us]':>14}{'bare [us]':>11}{'stage [us]':>12}{'core [us]':>11}"
              f"{'adapter [us]':>14}{'adapter share':>15}")
        for name in PARAMS:
            total, bare, staged = _fmu_round_trip(folder / f"{name}.fmu", PARAMS[name], args.n)
            phys = _best(core[name], args.n)
            print(f"{name:<16}{total * 1e6:>14.1f}{bare * 1e6:>11.1f}{staged * 1e6:>12.1f}{phys * 1e6:>11.1f}"
                  f"{(staged - phys) * 1e6:>14.1f}{(staged - phys) / staged:>14.0%}")


if __name__ == "__main__":
    main()
