"""One 60 s scenario-A flight with HC: through the FMUs (fmpy master) and in process.

    python benchmarks/bench_orchestrator.py [--pairs 7] [--profile]
    TEDHR_MASTER_KERNEL=python python benchmarks/bench_orchestrator.py   # stages run in Python

Both flights are timed the same way, KPIs only (as a campaign flies) and with the time series
(as ``tedhr run``), in alternation so that the machine's drifting speed cancels in the per-pair
ratio. Target (issue 15): <= 0.13 s per FMU flight. The in-process flight is one compiled call
(tedhr_fmu.compiled_flight) since issue 15, so the ratio is no longer the FMU master's overhead
over the same Python loop (issue 5's target of 1.5 was for that).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import time

from tedhr_fmu.orchestrator.host.system import FmuSystem
from tedhr_fmu.orchestrator.host.builds import ensure_fmus
from tedhr_fmu.orchestrator.run import apply_overrides
from tedhr_fmu.orchestrator.scenarios import load_scenario
from tedhr_fmu.controllers import make_controller
from tedhr_fmu.loop import simulate


def core_flight(sc, record: bool):
    """The in-process loop, end to end like the FMU flight: controller and reference made anew."""
    return simulate(make_controller("hc", sc.vehicle, rate=sc.timing.rate), sc.reference.build(),
                    vehicle=sc.vehicle, wind=sc.wind, sensors=sc.sensors, timing=sc.timing, kpi=sc.kpi,
                    x0=sc.initial.state(), record=record)


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=7, help="interleaved FMU/in-process pairs per mode")
    ap.add_argument("--profile", action="store_true", help="print where the FMU flight spends its time")
    args = ap.parse_args()
    ensure_fmus(None)
    sc = apply_overrides(load_scenario("A"), seed=1)
    t0 = time.perf_counter()
    system = FmuSystem("hc")
    t_inst = time.perf_counter() - t0
    t_first = timed(lambda: system.fly(sc, record=False))
    core_flight(sc, False)
    print(f"60 s scenario-A flight, HC, delay 12 ms + noise; {args.pairs} interleaved pairs per mode after a warm-up")
    print(f"  master stages run in: {system.kernel}")
    print(f"  FMU instantiation (5 FMUs, once per process/worker): {t_inst:6.3f} s")
    print(f"  FMU first flight (incl. numba cache load):          {t_first:6.3f} s")
    # The machine's speed drifts by tens of percent from one second to the next: the FMU and the
    # in-process flight are timed in alternation, and the ratio is taken per pair (median).
    for record, what in ((False, "KPIs only, as a campaign flies"), (True, "with the time series, as tedhr run")):
        fmu, core = [], []
        for _ in range(args.pairs):
            fmu.append(timed(lambda: system.fly(sc, record=record)))
            core.append(timed(lambda: core_flight(sc, record)))
        in_order = [f / c for f, c in zip(fmu, core)]
        ratios = sorted(in_order)
        print(f"  {what}:")
        print(f"    FMU flight (reset + 6000 steps): best {min(fmu):6.3f} s, median {statistics.median(fmu):6.3f} s "
              f"(target <= 0.13 s, issue 15), {60 / min(fmu):5.1f}x real time")
        print(f"    in-process flight:               best {min(core):6.3f} s, median {statistics.median(core):6.3f} s")
        print(f"    ratio FMU / in-process: median of pairs {statistics.median(ratios):5.2f} "
              f"(range {ratios[0]:.2f}-{ratios[-1]:.2f}), of the bests {min(fmu) / min(core):5.2f} (the in-process flight is one compiled call)")
        print("    pairs in order: " + " ".join(f"{r:.2f}" for r in in_order))
    if args.profile:
        pr = cProfile.Profile()
        pr.enable()
        system.fly(sc, record=False)
        pr.disable()
        pstats.Stats(pr).sort_stats("tottime").print_stats(15)
    system.close()


if __name__ == "__main__":
    main()
