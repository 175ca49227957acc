"""One 60 s scenario-A flight with HC: through the FMUs (fmpy master) and in process.

    python benchmarks/bench_orchestrator.py [--profile]

Targets (issue 5): <= 1 s per FMU flight, FMU / in-process ratio <= 1.5.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

from orchestrator.master import FmuSystem, ensure_fmus
from orchestrator.run import apply_overrides, fly
from orchestrator.scenarios import load_scenario


def best_of(fn, n=3) -> float:
    best = float("inf")
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--profile", action="store_true", help="print where the FMU flight spends its time")
    args = ap.parse_args()
    ensure_fmus(None)
    sc = apply_overrides(load_scenario("A"), seed=1)
    t0 = time.perf_counter()
    system = FmuSystem("hc")
    t_inst = time.perf_counter() - t0
    t0 = time.perf_counter()
    system.fly(sc, record=False)
    t_first = time.perf_counter() - t0
    t_fmu = best_of(lambda: system.fly(sc, record=False))
    fly("hc", sc, "core")
    t_core = best_of(lambda: fly("hc", sc, "core"))
    print("60 s scenario-A flight, HC, delay 12 ms + noise (best of 3 after a warm-up)")
    print(f"  FMU instantiation (5 FMUs, once per process/worker): {t_inst:6.3f} s")
    print(f"  FMU first flight (incl. numba cache load):          {t_first:6.3f} s")
    print(f"  FMU flight (reset + 6000 steps):                    {t_fmu:6.3f} s  target <= 1 s, "
          f"{60 / t_fmu:5.1f}x real time")
    print(f"  in-process core flight:                             {t_core:6.3f} s  {60 / t_core:5.1f}x real time")
    print(f"  ratio FMU / in-process:                             {t_fmu / t_core:6.2f}   target <= 1.5")
    if args.profile:
        pr = cProfile.Profile()
        pr.enable()
        system.fly(sc, record=False)
        pr.disable()
        pstats.Stats(pr).sort_stats("tottime").print_stats(15)
    system.close()


if __name__ == "__main__":
    main()
