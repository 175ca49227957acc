"""Campaign throughput with 1 and 2 local Dask workers (60 s flights, scenario A and B).

    python benchmarks/bench_campaign.py [--runs 12] [--backend core|fmu] [--chunk N]

Prints the steady flights per minute for each worker count (from campaigns of R and 2R
flights per configuration, so the one-off start-up cost is measured apart), the speed-up, and
the projected time of the full default campaign (2,500 flights: 500 x fc-ideal, fc-A, hc-A,
fc-B, hc-B): start-up plus 2,500 flights at the steady rate.
Target (issue 6): full campaign <= 20 min on this 2-core machine, speed-up 1 -> 2 >= 1.8.
"""

from __future__ import annotations

import argparse
import sqlite3
import tempfile
import time
from pathlib import Path

from tedhr_fmu.orchestrator.campaign import run_campaign
from tedhr_fmu.orchestrator.configs import parse_config


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=12, help="flights per configuration per measurement")
    ap.add_argument("--backend", default="core", choices=("core", "fmu"))
    ap.add_argument("--chunk", type=int, default=None,
                    help="flights per Dask task (default: the campaign's own choice, chunk_size)")
    args = ap.parse_args()
    if args.chunk is not None and args.chunk < 1:
        ap.error(f"--chunk {args.chunk}: need at least one flight per task")
    configs = [parse_config("hc-A"), parse_config("fc-B")]
    rates: dict[int, float] = {}
    fixed_cost: dict[int, float] = {}
    n = args.runs * len(configs)
    for workers in (1, 2):
        # two campaigns, of R and 2R flights per configuration: their difference is the steady
        # rate; what is left of the first is the fixed cost (cluster start, FMU load and numba
        # cache per worker), which a campaign pays once
        walls = []
        for runs in (args.runs, 2 * args.runs):
            with tempfile.TemporaryDirectory() as d:
                t0 = time.perf_counter()
                run_campaign(configs, runs, 1, Path(d), workers=workers, backend=args.backend, quiet=True,
                             **({} if args.chunk is None else {"chunk": args.chunk}))
                walls.append(time.perf_counter() - t0)
                db = sqlite3.connect(Path(d) / "store.sqlite")
                flight_wall = db.execute("SELECT avg(wall) FROM flights").fetchone()[0]
                db.close()
        steady = 60 * n / max(walls[1] - walls[0], 1e-9)
        fixed = max(walls[0] - 60 * n / steady, 0.0)
        rates[workers], fixed_cost[workers] = steady, fixed
        print(f"{workers} worker(s): {n} flights in {walls[0]:5.1f} s, {2 * n} in {walls[1]:5.1f} s -> "
              f"steady {steady:6.1f} flights/min, fixed cost {fixed:4.1f} s; "
              f"a flight takes {flight_wall:.3f} s in a worker")
    print(f"speed-up 1 -> 2 workers (steady rates): {rates[2] / rates[1]:.2f} (target >= 1.8)")
    total = (fixed_cost[2] + 60 * 2500 / rates[2]) / 60
    print(f"projected full default campaign (2500 flights) with 2 workers: {total:.1f} min "
          f"(target <= 20 min), backend {args.backend}")


if __name__ == "__main__":
    main()
