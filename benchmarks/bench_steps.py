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
  sides flight  the same flight on the timeline's driver, the sides one compiled call each
             (``loop.simulate(..., compiled=False)``, :func:`fly_sides`; ms)
  compiled flight  tedhr_fmu.loop.simulate_compiled: the whole flight in one call (ms)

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
    """The flight on the timeline's driver with the compiled sides (``loop.simulate(..., compiled=False)``,
    what ``tedhr run`` flies): the Python loop around one compiled call per side. Returns (kpis, table)."""
    import tedhr_fmu.loop as loop
    name, sc0 = _scenario(config)
    sc = sc or sc0
    ctrl, ref = _parts(name, sc)
    r = loop.simulate(ctrl, ref, vehicle=sc.vehicle, wind=sc.wind, sensors=sc.sensors, timing=sc.timing, kpi=sc.kpi,
                      x0=sc.initial.state(), compiled=False)
    return r.kpis, r.table()


def _compiled(config: str):
    from tedhr_fmu.loop import simulate_compiled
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
