"""Per-step cost of each controller (issue target: at most 50 microseconds): through the public
``step(t, meas, ref)`` and through the flat compiled entry point a fused control side calls
(``hc_step_into`` / ``fc_step_into`` on the 16-value measurement and 31-value reference vectors).

    python benchmarks/bench_controllers.py
"""

from __future__ import annotations

import time

import numpy as np

from tedhr_fmu.controllers import make_controller
from tedhr_fmu.controllers.fc import fc_step_into
from tedhr_fmu.controllers.hc import hc_step_into
from tedhr_fmu.references import make_reference
from tedhr_fmu.rotations import euler_to_quat
from tedhr_fmu.sensors import exact_measurement


def main(n: int = 20000) -> None:
    ref = make_reference("steps")
    samples = [ref.sample(12.0 + 0.01 * k) for k in range(100)]
    meas = [exact_measurement(s.p + 0.01, s.v, euler_to_quat(s.euler + 0.01), s.omega) for s in samples]
    print(f"controller step, mean of {n} calls after warm-up (target <= 50 us)")
    for name in ("fc", "hc", "hcplus"):
        c = make_controller(name)
        for k in range(200):
            c.step(0.0, meas[k % 100], samples[k % 100])
        best = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            for k in range(n):
                c.step(0.01 * k, meas[k % 100], samples[k % 100])
            best = min(best, (time.perf_counter() - t0) / n)
        mv = [np.concatenate([m.p, m.v, m.euler, m.q, m.omega]) for m in meas]
        rv = [np.concatenate(r) for r in samples]
        u, fd = np.empty(6), np.empty(3)
        args = c.kernel_args()
        flat = (lambda k: hc_step_into(mv[k % 100], rv[k % 100], *args, u, fd)) if name != "fc" else \
            (lambda k: fc_step_into(mv[k % 100], rv[k % 100], *args, u))
        flat(0)
        best_flat = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            for k in range(n):
                flat(k)
            best_flat = min(best_flat, (time.perf_counter() - t0) / n)
        print(f"  {name:7s} {best * 1e6:7.1f} us/step (step), {best_flat * 1e6:5.1f} us/step (flat kernel)")


if __name__ == "__main__":
    main()
