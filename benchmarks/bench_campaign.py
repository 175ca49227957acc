"""Campaign throughput with 1 and 2 local Dask workers (60 s flights, scenario A and B).

    python benchmarks/bench_campaign.py [--runs 12] [--backend core|fmu]

Prints flights per minute for each worker count, the speed-up, and the projected time of
the full default campaign (2,500 flights: 500 x fc-ideal, fc-A, hc-A, fc-B, hc-B).
Target (issue 6): full campaign <= 20 min on this 2-core machine, speed-up 1 -> 2 >= 1.8.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from orchestrator.campaign import run_campaign
from orchestrator.configs import parse_config


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=12, help="flights per configuration per measurement")
    ap.add_argument("--backend", default="core", choices=("core", "fmu"))
    args = ap.parse_args()
    configs = [parse_config("hc-A"), parse_config("fc-B")]
    rates = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            run_campaign(configs, args.runs, 1, Path(d), workers=workers, backend=args.backend, quiet=True)
            wall = time.perf_counter() - t0
        n = args.runs * len(configs)
        rates[workers] = 60 * n / wall
        print(f"{workers} worker(s): {n} flights in {wall:6.1f} s (cluster start included) -> "
              f"{rates[workers]:6.1f} flights/min")
    print(f"speed-up 1 -> 2 workers: {rates[2] / rates[1]:.2f} (target >= 1.8)")
    print(f"projected full default campaign (2500 flights) with 2 workers: {2500 / rates[2]:.1f} min "
          f"(target <= 20 min), backend {args.backend}")


if __name__ == "__main__":
    main()
