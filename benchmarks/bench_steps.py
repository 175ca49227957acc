"""Per-component cost of one 100 Hz step of the in-process core, and of the whole 60 s flight.

    python benchmarks/bench_steps.py [--configs hc-A hc-B] [--rounds 3] [--baseline REV]

A seeded 60 s flight (scenario and profile as tests/test_golden.py's golden flights) is flown
once with every component's public call recorded (arguments copied). Each component is then
replayed on its own from a reset, with the recorded arguments of the whole flight, and its
thread-CPU time is divided by the number of control steps: us per 100 Hz step. Components:

  wind       WindField.sample (every call of the flight: two per step with a delay)
  sensors    Sensors.measure
  reference  Reference.sample
  controller make_controller(...).step
  kpis       KpiAccumulator.add
  plant      Plant.advance (the recorded state is put back before each call) + applied_input
  flight     tedhr_fmu.loop.simulate, the whole flight (ms)
  sides flight  the same flight driven by a Python event loop on the compiled sides
             (tedhr_fmu.sides, :func:`fly_sides`; ms): what a fused in-process driver costs
  compiled flight  tedhr_fmu.compiled_flight.simulate_compiled: the whole flight in one call (ms)

Thread-CPU time (``time.thread_time``) and best of ``--rounds`` keep the figures stable on a
shared machine. ``--baseline REV`` also measures the tedhr_fmu of a git revision (its ``src/``
extracted into a temporary folder, run in a subprocess), interleaved round by round with this
tree, and prints both columns.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMPONENTS = ("wind", "sensors", "reference", "controller", "kpis", "plant")


def _scenario(config: str):
    sys.path.insert(0, str(ROOT))
    from tedhr_fmu.orchestrator.configs import parse_config
    from tedhr_fmu.orchestrator.run import apply_overrides
    from tedhr_fmu.orchestrator.scenarios import load_scenario
    from tedhr_fmu.profiles import load_profile
    c = parse_config(config)
    return c.controller, apply_overrides(load_scenario(c.scenario, load_profile("paper")), seed=1)


def _parts(name, sc):
    from tedhr_fmu.controllers import make_controller
    return make_controller(name, sc.vehicle, sc.gains(name), sc.timing.rate), sc.reference.build()


def _copy(a):
    import numpy as np
    if isinstance(a, np.ndarray):
        return a.copy()
    if isinstance(a, tuple) and hasattr(a, "_fields"):
        return type(a)(*(_copy(x) for x in a))
    return a


def record(config: str) -> dict:
    """Fly once with the component classes' public methods wrapped; the recorded calls."""
    import tedhr_fmu.loop as loop
    from tedhr_fmu.dynamics import Plant
    from tedhr_fmu.kpis import KpiAccumulator
    from tedhr_fmu.sensors import Sensors
    from tedhr_fmu.wind import WindField
    name, sc = _scenario(config)
    ctrl, ref = _parts(name, sc)
    calls = {k: [] for k in COMPONENTS}
    patched = []

    def wrap(cls, meth, key, pre=None):
        orig = getattr(cls, meth)

        def w(self, *a):
            calls[key].append((pre(self) if pre else None, meth, tuple(_copy(x) for x in a)))
            return orig(self, *a)
        setattr(cls, meth, w)
        patched.append((cls, meth, orig))

    wrap(WindField, "sample", "wind")
    wrap(Sensors, "measure", "sensors")
    wrap(KpiAccumulator, "add", "kpis")
    wrap(Plant, "advance", "plant", pre=lambda self: self.x.copy())
    wrap(Plant, "applied_input", "plant", pre=lambda self: self.x.copy())
    orig_ref, orig_ctrl = ref.sample, ctrl.step
    try:
        object.__setattr__(ref, "sample", lambda t: (calls["reference"].append((None, "sample", (t,))),
                                                     orig_ref(t))[1])
        ctrl.step = lambda t, m, r: (calls["controller"].append((None, "step", (t, _copy(m), _copy(r)))),
                                     orig_ctrl(t, m, r))[1]
        loop.simulate(ctrl, ref, vehicle=sc.vehicle, wind=sc.wind, sensors=sc.sensors, timing=sc.timing,
                      kpi=sc.kpi, x0=sc.initial.state())
    finally:
        for cls, meth, orig in patched:
            setattr(cls, meth, orig)
    return {"calls": calls, "steps": len(calls["controller"])}


def _replayers(config: str, rec: dict) -> dict:
    """Component -> function replaying its recorded calls once from a reset (fresh objects)."""
    from tedhr_fmu.dynamics import Plant
    from tedhr_fmu.kpis import KpiAccumulator
    from tedhr_fmu.sensors import Sensors
    from tedhr_fmu.wind import WindField
    name, sc = _scenario(config)
    calls = rec["calls"]

    def wind():
        w = WindField(sc.wind)
        for _, _, a in calls["wind"]:
            w.sample(*a)

    def sensors():
        s = Sensors(sc.sensors)
        for _, _, a in calls["sensors"]:
            s.measure(*a)

    def reference():
        r = sc.reference.build()
        for _, _, a in calls["reference"]:
            r.sample(*a)

    def controller():
        c, _ = _parts(name, sc)
        c.reset()
        for _, _, a in calls["controller"]:
            c.step(*a)

    def kpis():
        k = KpiAccumulator(sc.vehicle.spin_max, sc.kpi.diverge_distance)
        for _, _, a in calls["kpis"]:
            k.add(*a)

    def plant():
        p = Plant(sc.vehicle, sc.timing.max_step, sc.initial.state())
        for x, meth, a in calls["plant"]:
            p.x = x
            getattr(p, meth)(*a)

    return {"wind": wind, "sensors": sensors, "reference": reference, "controller": controller,
            "kpis": kpis, "plant": plant}


def _flight(config: str):
    import tedhr_fmu.loop as loop
    name, sc = _scenario(config)

    def fly():
        ctrl, ref = _parts(name, sc)
        return loop.simulate(ctrl, ref, vehicle=sc.vehicle, wind=sc.wind, sensors=sc.sensors, timing=sc.timing,
                             kpi=sc.kpi, x0=sc.initial.state())
    return fly


def fly_sides(config: str, sc=None):
    """The flight of ``loop.simulate`` driven through the compiled sides (tedhr_fmu.sides): a prototype of
    the fused in-process driver, to measure what the compiled entry points allow (and, in
    tests/test_sides.py, to check they reproduce the loop bit for bit). Returns (kpis, series table)."""
    import numpy as np

    from tedhr_fmu import sides
    from tedhr_fmu._checks import all_finite
    from tedhr_fmu.controllers.hc import HierarchicalController
    from tedhr_fmu.dynamics import RK4_WORK, Plant, plant_outputs, saturate_into
    from tedhr_fmu.kpis import KpiAccumulator, kpi_add_into, new_accumulator
    from tedhr_fmu.loop import CONTROL, SAMPLE, SERIES_COLUMNS, event_schedule
    from tedhr_fmu.references import REF_SIZE, REF_WORK
    from tedhr_fmu.sensors import Sensors
    from tedhr_fmu.wind import WIND_NEED_NOISE, WindField, wind_sample_into
    name, sc0 = _scenario(config)
    sc = sc or sc0
    ctrl, ref = _parts(name, sc)
    ctrl.reset()
    timing, vehicle = sc.timing, sc.vehicle
    plant = Plant(vehicle, timing.max_step, sc.initial.state())
    wf, sens = WindField(sc.wind), Sensors(sc.sensors)
    tb = wf.turbulence
    x = plant.x.copy()
    x_init = x.copy()
    c, max_step, f_ext = plant.consts, plant.max_step, np.zeros(3)
    work, rwork = np.empty(RK4_WORK), np.empty(REF_WORK)
    wind, out, meas, rv = np.empty(4), np.empty(25), np.empty(16), np.empty(REF_SIZE)
    u, u_app, f_delta = np.zeros(6), np.empty(6), np.zeros(3)
    acc = new_accumulator()
    noisy = bool(sens.params.enabled)
    rargs = ref.kernel_args()
    hc = isinstance(ctrl, HierarchicalController)
    cargs = ctrl.kernel_args()
    n = int(round(timing.duration * timing.rate))
    width = sum(w for _, w in SERIES_COLUMNS.values())
    rec = np.full((n, width), np.nan)
    if wind_sample_into(wf.state, tb.turb, tb.noise, wf.packed, 0.0, x[0:3], x[3:6], wind) == WIND_NEED_NOISE:
        tb.refill()
        wind_sample_into(wf.state, tb.turb, tb.noise, wf.packed, 0.0, x[0:3], x[3:6], wind)
    plant_outputs(x, u, wind[0:3], wind[3], c, out)

    def plant_side(t0, t1):
        code = sides.plant_side_into(t0, t1, u, x, c, max_step, f_ext, wf.state, tb.turb, tb.noise, wf.packed,
                                     work, wind, out)
        if code == sides.NEED_WIND_NOISE:
            tb.refill()
            code = sides.plant_side_into(t0, t1, u, x, c, max_step, f_ext, wf.state, tb.turb, tb.noise,
                                         wf.packed, work, wind, out)
        assert code == 0, code

    fn = sides.control_side_hc_into if hc else sides.control_side_fc_into
    tail = (*rargs, *cargs, meas, rv, u, f_delta, rwork) if hc else (*rargs, *cargs, meas, rv, u, rwork)

    def control_side(t, xs):
        if fn(t, xs, sens.noise, sens.k, noisy, *tail) == sides.NEED_SENSOR_NOISE:
            sens.refill()  # a new block: pass it
            fn(t, xs, sens.noise, sens.k, noisy, *tail)

    buffer: dict = {}
    t_cur, last = 0.0, -1
    for te, kind, k in event_schedule(timing.rate, timing.delay, timing.duration):
        if te > t_cur + 1e-12:
            plant_side(t_cur, te)
            t_cur = te
        if kind == SAMPLE:
            buffer[k] = x.copy()
            continue
        t_k = k / timing.rate
        control_side(t_k, buffer.pop(k, x_init))
        finite = all_finite(u)
        if finite:
            saturate_into(u, c, u_app)
        else:
            u_app[:] = u
        last = k
        sides.series_row_into(rec[k], t_k, out, rv, u, u_app, wind, meas)
        if kpi_add_into(acc, t_k, x[0:3], rv[0:3], x[6:10], rv[21:25], u, u_app, vehicle.spin_max,
                        sc.kpi.diverge_distance) or not finite:
            break
    result = KpiAccumulator(vehicle.spin_max, sc.kpi.diverge_distance)
    result.acc = acc
    return result.result(), rec[: last + 1]


def _compiled(config: str):
    from tedhr_fmu.compiled_flight import simulate_compiled
    name, sc = _scenario(config)

    def fly():
        ctrl, ref = _parts(name, sc)
        return simulate_compiled(ctrl, ref, vehicle=sc.vehicle, wind=sc.wind, sensors=sc.sensors, timing=sc.timing,
                                 kpi=sc.kpi, x0=sc.initial.state())
    return fly


def _cpu(fn) -> float:
    t0 = time.thread_time()
    fn()
    return time.thread_time() - t0


def measure(configs: list[str], rounds: int) -> dict:
    """{config: {component: us/step, 'flight': ms}}, best of ``rounds`` (after one warm-up)."""
    out = {}
    for cfg in configs:
        rec = record(cfg)
        reps = _replayers(cfg, rec)
        fly = _flight(cfg)
        fly()
        res = {}
        for comp, fn in reps.items():
            fn()
            res[comp] = min(_cpu(fn) for _ in range(rounds)) / rec["steps"] * 1e6
        res["flight"] = min(_cpu(fly) for _ in range(rounds)) * 1e3
        try:
            from tedhr_fmu import compiled_flight  # noqa: F401  (absent before issue 15's compiled sides)
        except ImportError:
            res["sides flight"] = res["compiled flight"] = float("nan")
        else:
            fly_sides(cfg)
            res["sides flight"] = min(_cpu(lambda: fly_sides(cfg)) for _ in range(rounds)) * 1e3
            fc = _compiled(cfg)
            fc()
            res["compiled flight"] = min(_cpu(fc) for _ in range(rounds)) * 1e3
        out[cfg] = res
    return out


def _child_run(src: Path, configs: list[str], rounds: int) -> dict:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(src), str(ROOT)]))
    p = subprocess.run([sys.executable, __file__, "--child", "--rounds", str(rounds), "--configs", *configs],
                       env=env, capture_output=True, text=True, cwd=str(ROOT))
    if p.returncode != 0:
        raise SystemExit(f"bench_steps child for {src} failed:\n{p.stderr}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def _fmt(v: float) -> str:
    return f"{v:.2f}" if v < float("inf") else "n/a"  # n/a: the revision has no compiled sides


def report(configs: list[str], rounds: int = 3, baseline: str | None = None, interleave: int = 3) -> None:
    """Print the per-component table for this tree (subprocess), or interleaved with ``baseline``."""
    rows = ["flight", "sides flight", "compiled flight", *COMPONENTS]
    if not baseline:
        res = _child_run(ROOT / "src", configs, rounds)
        print(f"in-process core, thread CPU, best of {rounds} replays: components in us per 100 Hz step, flights in ms")
        for cfg, r in res.items():
            print(f"{cfg}: " + ", ".join(f"{k} {_fmt(r[k])}" + (" ms" if "flight" in k else "") for k in rows))
        return
    with tempfile.TemporaryDirectory() as tmp:
        arch = subprocess.run(["git", "-C", str(ROOT), "archive", baseline, "src"], capture_output=True, check=True)
        subprocess.run(["tar", "-x", "-C", tmp], input=arch.stdout, check=True)
        base_src = Path(tmp) / "src"
        best: dict = {"base": {}, "new": {}}
        for _ in range(interleave):
            for tag, src in (("base", base_src), ("new", ROOT / "src")):
                for cfg, r in _child_run(src, configs, rounds).items():
                    b = best[tag].setdefault(cfg, {})
                    for k, v in r.items():
                        b[k] = min(b.get(k, float("inf")), v if v == v else float("inf"))
    print(f"in-process core, thread CPU, best of {interleave} interleaved subprocess pairs x {rounds} replays;"
          f" components in us per 100 Hz step, flights in ms")
    print(f"{'':16s}" + "".join(f"{cfg + ' ' + baseline[:7]:>16s}{cfg + ' new':>12s}" for cfg in configs))
    for k in rows:
        print(f"{k:16s}" + "".join(f"{_fmt(best['base'][c][k]):>16s}{_fmt(best['new'][c][k]):>12s}" for c in configs))


def main() -> int:
    ap = argparse.ArgumentParser(description="per-component us/step of the in-process core")
    ap.add_argument("--configs", nargs="+", default=["hc-A", "hc-B"])
    ap.add_argument("--rounds", type=int, default=3, help="best of this many replays per component")
    ap.add_argument("--baseline", metavar="REV", help="also measure this git revision, interleaved")
    ap.add_argument("--interleave", type=int, default=3, help="baseline/new subprocess pairs (with --baseline)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(measure(args.configs, args.rounds)))
        return 0
    report(args.configs, args.rounds, args.baseline, args.interleave)
    return 0


if __name__ == "__main__":
    sys.exit(main())
