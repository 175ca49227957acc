"""Writing a flight's series against flying it, in alternation.

    python benchmarks/bench_series.py [--rounds 7] [--duration 60]

One hc-A flight of ``--duration`` s in process with its series (``run.fly``), then
``results.write_series_csv`` of its table to a file, ``--rounds`` times in alternation; prints each
pair and the ranges, and the file's size. Asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args()
    from tedhr_fmu.orchestrator.results import write_series_csv
    from tedhr_fmu.orchestrator.run import apply_overrides, fly
    from tedhr_fmu.orchestrator.scenarios import load_scenario
    sc = apply_overrides(load_scenario("A"), duration=args.duration)
    flights, writes = [], []
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "series.csv"
        for i in range(args.rounds):
            t0 = time.perf_counter()
            r = fly("hc", sc, "core")
            t1 = time.perf_counter()
            write_series_csv(path, r.column_names(), r.table())
            t2 = time.perf_counter()
            flights.append(1e3 * (t1 - t0))
            writes.append(1e3 * (t2 - t1))
            print(f"round {i + 1}: flight {flights[-1]:.1f} ms, writing its series {writes[-1]:.1f} ms "
                  f"({r.table().shape[0]} x {r.table().shape[1]})", flush=True)
        size = os.path.getsize(path) / 1e6
    print(f"flight: median {statistics.median(flights):.1f} ms ({min(flights):.1f}-{max(flights):.1f}); series: "
          f"median {statistics.median(writes):.1f} ms ({min(writes):.1f}-{max(writes):.1f}), {size:.1f} MB")


if __name__ == "__main__":
    main()
