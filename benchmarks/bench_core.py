"""Benchmark of the plant core: speed and accuracy of one simulated minute.

    python benchmarks/bench_core.py [--quick] [--baseline REV]

Flight: 60 s from hover at z = 10 m, 100 Hz ``Plant.advance`` calls, each holding its input
over 10 ms. The input is the hover input plus a deterministic smooth perturbation: a sinusoidal
wrench (one frequency per force/moment axis, mapped to the rotors through [F; M]^-1, every rotor
within 1 % of its hover value, see ``inputs``), so the vehicle translates and rotates but stays
bounded (checked and printed). No wind, rho = 1.225 (the paper's drag law then acts on the
vehicle's own velocity), as the plant runs in scenario A.

Printed figures:
  * wall time per simulated minute, best of 3 after a warm-up call (JIT compile excluded),
    for the default step (Plant's max_step = 0.005 s) and for max_step = 0.01 s and 0.0025 s;
  * the first-call time in this process (compile or numba cache load) and, in a subprocess
    with an empty NUMBA_CACHE_DIR, the cold compile time;
  * the max position error over the minute against a scipy solve_ivp reference (DOP853,
    rtol = 1e-10, atol = 1e-12) integrated interval by interval with the same held inputs;
    the same with rho = 0 (no aerodynamics): the drag law's A(|d_v|) has a kink wherever d_w
    crosses the body x-y plane (and at d_w = 0), which caps RK4 below its 4th order, so the
    smooth case shows the integrator's own accuracy;
  * the wall time with TEDHR_JIT=0 (pure Python kernels), measured in a subprocess because the
    JIT choice is made at import;
  * the closed loop's cost per component and 100 Hz step, and the whole 60 s flight, for hc-A
    and hc-B in process (``bench_steps.py``: through the public methods, through the compiled
    sides, and as one compiled call); ``--baseline REV`` puts a git revision's figures beside
    them, interleaved.
Targets: <= 0.2 s per simulated minute and position error < 1e-6 m at the default step.
Exit status 0 when the targets are met, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

DURATION = 60.0
RATE = 100.0
DT = 1.0 / RATE
N = int(round(DURATION * RATE))
FREQS = np.array([0.11, 0.13, 0.17, 0.19, 0.23, 0.29])  # Hz, one per wrench axis (fx, fy, fz, mx, my, mz)
SHAPE = np.array([0.05, 0.05, 0.02, 0.02, 0.02, 0.2])  # relative motion amplitudes [m, m, m, rad, rad, rad]
REL_AMPLITUDE = 0.01                                   # max |u_i / u_hover,i - 1|
RHO = 1.225
WIND = np.zeros(3)
P0 = (0.0, 0.0, 10.0)
TARGET_TIME = 0.2
TARGET_ERR = 1e-6


def inputs(vp) -> np.ndarray:
    """(N, 6) held inputs u_k = u_hover + [F; M]^-1 w_k.

    Each wrench axis j gets w_j(t) = c_j a_j s_j''(t) with s_j(t) = cos(w_j t) - cos(2 w_j t),
    w_j = 2 pi FREQS[j], c_j = m (forces) or J_jj (moments): s_j(0) = s_j'(0) = 0 and s_j is
    periodic with zero mean, so (to first order) the vehicle oscillates about hover instead of
    drifting. The value held over [t_k, t_k + dt) is the exact interval average
    (s'(t_k + dt) - s'(t_k)) / dt, so the zero-order hold adds no rate bias. The amplitudes are
    scaled so that the largest rotor deviation is REL_AMPLITUDE (1 %) of its hover value; every
    rotor then carries a mix of the six sinusoids at different frequencies.
    """
    from tedhr_fmu.geometry import allocation, hover_input
    u0 = hover_input(vp)
    w = 2.0 * math.pi * FREQS
    t = np.arange(N + 1)[:, None] * DT
    s_dot = -w * np.sin(w * t) + 2.0 * w * np.sin(2.0 * w * t)
    s_ddot_avg = np.diff(s_dot, axis=0) / DT                       # (N, 6) interval averages of s''
    scale = np.concatenate([[vp.mass] * 3, np.diag(vp.J)]) * SHAPE
    du = (allocation(vp).G_inv @ (s_ddot_avg * scale).T).T
    du *= REL_AMPLITUDE / np.abs(du / u0).max()
    return u0[None, :] + du


def fly(plant, U: np.ndarray, rho: float = RHO) -> np.ndarray:
    """One simulated minute; returns the (N + 1, 13) states at the 100 Hz instants."""
    plant.reset()
    X = np.empty((len(U) + 1, 13))
    X[0] = plant.x
    for k in range(len(U)):
        X[k + 1] = plant.advance(DT, U[k], WIND, rho)
    return X


def best_of(fn, repeats: int = 3) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def reference(vp, U: np.ndarray, rho: float = RHO) -> np.ndarray:
    """DOP853 reference, interval by interval with the same held inputs."""
    from scipy.integrate import solve_ivp

    from tedhr_fmu.dynamics import initial_state, rhs_for_solver
    X = np.empty((len(U) + 1, 13))
    X[0] = initial_state(p=P0)
    for k in range(len(U)):
        f = rhs_for_solver(vp, U[k], WIND, rho)
        sol = solve_ivp(f, (0.0, DT), X[k], method="DOP853", rtol=1e-10, atol=1e-12)
        x = sol.y[:, -1]
        x[6:10] /= np.linalg.norm(x[6:10])
        X[k + 1] = x
    return X


def child(max_step: float, repeats: int) -> None:
    """Subprocess entry: time the flight (first call and best of ``repeats``), print JSON."""
    from tedhr_fmu import _jit
    from tedhr_fmu.dynamics import Plant, initial_state
    from tedhr_fmu.params import VehicleParams
    vp = VehicleParams()
    U = inputs(vp)
    plant = Plant(vp, max_step=max_step, x0=initial_state(p=P0))
    t0 = time.perf_counter()
    plant.advance(DT, U[0], WIND, RHO)
    first = time.perf_counter() - t0
    wall = best_of(lambda: fly(plant, U), repeats)
    print(json.dumps({"jit": _jit.ENABLED, "first_call": first, "wall": wall}))


def run_child(env_extra: dict, max_step: float, repeats: int) -> dict:
    env = dict(os.environ, **env_extra)
    out = subprocess.run([sys.executable, __file__, "--child", str(max_step), str(repeats)],
                         env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description="plant core benchmark")
    ap.add_argument("--child", nargs=2, metavar=("MAX_STEP", "REPEATS"), help=argparse.SUPPRESS)
    ap.add_argument("--quick", action="store_true", help="one repeat (instead of 3) for the TEDHR_JIT=0 run")
    ap.add_argument("--baseline", metavar="REV", help="the per-component table also for this git revision, "
                    "interleaved (e.g. 378302a, before the step kernels were compiled)")
    args = ap.parse_args()
    if args.child:
        child(float(args.child[0]), int(args.child[1]))
        return 0

    import numba
    import scipy

    from tedhr_fmu import _jit
    from tedhr_fmu.dynamics import Plant, initial_state
    from tedhr_fmu.params import VehicleParams
    from tedhr_fmu.rotations import quat_angle

    vp = VehicleParams()
    U = inputs(vp)
    default_step = Plant(vp).max_step
    print(f"tedhr_fmu plant benchmark: {DURATION:g} s flight, {RATE:g} Hz advance calls with held input,"
          f" hover + sinusoidal wrench at {FREQS.tolist()} Hz (max rotor deviation"
          f" {100 * np.abs(U / U.mean(axis=0) - 1).max():.2f} %), no wind")
    print(f"python {sys.version.split()[0]}, numpy {np.__version__}, scipy {scipy.__version__}, "
          f"numba {numba.__version__}, JIT enabled: {_jit.ENABLED}, default max_step = {default_step:g} s")

    # first call in this process: numba compile or on-disk cache load
    plant = Plant(vp, x0=initial_state(p=P0))
    t0 = time.perf_counter()
    plant.advance(DT, U[0], WIND, RHO)
    first = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as cache:
        cold = run_child({"NUMBA_CACHE_DIR": cache}, default_step, 1)
    print(f"first advance call: {first:.3f} s in this process (compile or cache load); "
          f"cold compile (empty NUMBA_CACHE_DIR, subprocess): {cold['first_call']:.3f} s")

    results = {}
    bounded = moving = False
    for rho in (RHO, 0.0):
        t0 = time.perf_counter()
        X_ref = reference(vp, U, rho)
        t_ref = time.perf_counter() - t0
        print(f"\nrho = {rho}: reference solve_ivp DOP853 rtol=1e-10 atol=1e-12, {N} intervals, {t_ref:.1f} s")
        disp = np.linalg.norm(X_ref[:, 0:3] - np.array(P0), axis=1).max()
        q0 = X_ref[0, 6:10]
        tilt = max(quat_angle(q0, x[6:10]) for x in X_ref)
        rate = np.linalg.norm(X_ref[:, 10:13], axis=1).max()
        b = bool(np.all(np.isfinite(X_ref)) and disp < 10.0 and tilt < math.radians(45.0))
        m = bool(disp > 1e-2 and tilt > math.radians(0.5))
        print(f"motion: max displacement {disp:.4f} m, max rotation {math.degrees(tilt):.3f} deg, "
              f"max |omega| {rate:.4f} rad/s -> moves: {m}, bounded: {b}")
        if rho > 0:
            bounded, moving = b, m
        print(f"{'max_step [s]':>12} {'wall [s/sim-min]':>17} {'max |p - p_ref| [m]':>20} {'max |q - q_ref|':>16}")
        for step in (0.01, default_step, 0.0025):
            pl = Plant(vp, max_step=step, x0=initial_state(p=P0))
            pl.advance(DT, U[0], WIND, rho)  # warm-up
            wall = best_of(lambda: fly(pl, U, rho))
            X = fly(pl, U, rho)
            err_p = np.linalg.norm(X[:, 0:3] - X_ref[:, 0:3], axis=1).max()
            err_q = np.abs(X[:, 6:10] - X_ref[:, 6:10]).max()
            results[rho, step] = (wall, err_p)
            tag = "  (default)" if step == default_step else ""
            print(f"{step:>12g} {wall:>17.4f} {err_p:>20.3e} {err_q:>16.3e}{tag}")
    print()

    nojit = run_child({"TEDHR_JIT": "0"}, default_step, 1 if args.quick else 3)
    assert not nojit["jit"], "the TEDHR_JIT=0 subprocess still had the JIT enabled"
    wall_jit, err_default = results[RHO, default_step]
    print(f"TEDHR_JIT=0 (pure Python kernels), default step: {nojit['wall']:.3f} s per simulated minute"
          f" -> JIT speed-up x{nojit['wall'] / wall_jit:.0f}")

    print()
    import bench_steps  # the per-component figures of the closed loop (this folder)
    bench_steps.report(["hc-A", "hc-B"], 1 if args.quick else 3, args.baseline)

    ok_time = wall_jit <= TARGET_TIME
    ok_err = err_default < TARGET_ERR
    print(f"targets at the default step: wall {wall_jit:.4f} s <= {TARGET_TIME} s: {'PASS' if ok_time else 'FAIL'}; "
          f"position error {err_default:.2e} m < {TARGET_ERR:g} m: {'PASS' if ok_err else 'FAIL'}; "
          f"bounded motion: {'PASS' if bounded and moving else 'FAIL'}")
    return 0 if (ok_time and ok_err and bounded and moving) else 1


if __name__ == "__main__":
    sys.exit(main())
