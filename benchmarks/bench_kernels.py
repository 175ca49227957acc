"""The kernels' cost per call: reference-counted against uncounted arrays, and each slave's C step.

    python benchmarks/bench_kernels.py [--rounds 5] [--n 100000]

1. One plant doStep (``dynamics.plant_io_step``: two RK4 steps of 5 ms and the outputs) in a compiled
   loop, on the slave's arrays as numba passes them (reference-counted) and on the same memory through
   ``numba.carray`` (no counts, what ``_jit.bare`` gives a flight), the two in alternation, per call.
2. Each slave's C step (fmus/native_steps.py) called through ctypes, less the cost of calling an empty
   C function of the same signature, per call: what a doStep of each FMU costs inside the binary.

Prints the best and the range over the rounds; asserts nothing.
"""

from __future__ import annotations

import argparse
import ctypes
import time

import numpy as np


def ranges(values: list[float]) -> str:
    return f"best {min(values):.3f} us, range {min(values):.3f}-{max(values):.3f}"


def counted_vs_bare(rounds: int, n: int) -> None:
    from numba import carray, njit

    from tedhr_fmu.dynamics import plant_io_step
    from tedhr_fmu.fmus import slaves
    from tedhr_fmu.fmus.native_steps import _voidptr

    s = slaves.TedhrPlant(instance_name="bench")
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    x, io, _, consts, f, work = s._native_args()
    io[0:6] = 1000.0  # some thrust, the vehicle in the air

    @njit
    def counted(n, x, io, consts, f, work):
        for _ in range(n):
            x[:] = 0.0
            x[6] = 1.0
            x[2] = 1.0
            plant_io_step(x, io, 0.01, 0.005, consts, f, work)

    @njit
    def bare(n, ax, nx, aio, nio, ac, nc, af, nf, aw, nw):
        x = carray(_voidptr(ax), (nx,), np.float64)
        io = carray(_voidptr(aio), (nio,), np.float64)
        consts = carray(_voidptr(ac), (nc,), np.float64)
        f = carray(_voidptr(af), (nf,), np.float64)
        work = carray(_voidptr(aw), (nw,), np.float64)
        for _ in range(n):
            x[:] = 0.0
            x[6] = 1.0
            x[2] = 1.0
            plant_io_step(x, io, 0.01, 0.005, consts, f, work)

    def addr(a):
        return a.ctypes.data, a.size

    args = (*addr(x), *addr(io), *addr(consts), *addr(f), *addr(work))
    counted(10, x, io, consts, f, work)
    bare(10, *args)
    a, b = [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        counted(n, x, io, consts, f, work)
        t1 = time.perf_counter()
        bare(n, *args)
        t2 = time.perf_counter()
        a.append((t1 - t0) / n * 1e6)
        b.append((t2 - t1) / n * 1e6)
    print(f"plant doStep (2 RK4 steps + outputs), counted arrays:   {ranges(a)}")
    print(f"plant doStep (2 RK4 steps + outputs), uncounted arrays: {ranges(b)}")


def c_steps(rounds: int, n: int) -> None:
    from numba import cfunc, types

    from tedhr_fmu.fmus import slaves

    proto = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_double, ctypes.c_double, ctypes.c_void_p, ctypes.c_void_p)
    sig = types.int32(types.float64, types.float64, types.CPointer(types.intp), types.CPointer(types.float64))

    @cfunc(sig)
    def empty(t, h, p, c):
        return 0

    def per_call(fn, table, cells) -> float:
        t0 = time.perf_counter()
        for _ in range(n):
            fn(1.0, 0.01, table, cells)
        return (time.perf_counter() - t0) / n

    from tedhr_fmu.fmus.native_steps import DONE
    fe = proto(empty.address)
    for cls in slaves.SLAVES:
        s = cls(instance_name="bench")
        s.setup_experiment(0.0)
        s.enter_initialization_mode()
        s.exit_initialization_mode()
        if cls is slaves.TedhrSensors:  # blocks long enough for every call (no refill in the loop)
            s._sensors._BLOCK = n + 10
            s._sensors.refill()
        if cls is slaves.TedhrWind:
            s._wind.turbulence._BLOCK = n + 10
            s._wind.turbulence.refill()
        if cls in (slaves.TedhrFC, slaves.TedhrHC):
            s._u_valid = True  # as after its first step
        fn, table, cells = s._native_step()
        f = proto(fn)
        assert f(1.0, 0.01, table, cells) == DONE, cls.__name__  # made in C, not handed back to Python
        got = []
        for _ in range(rounds):
            got.append((per_call(f, table, cells) - per_call(fe, 0, 0)) * 1e6)
        print(f"{cls.__name__:15s} C step: {ranges(got)}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--n", type=int, default=100_000, help="calls per round")
    args = ap.parse_args()
    counted_vs_bare(args.rounds, args.n)
    c_steps(args.rounds, max(1, args.n // 5))


if __name__ == "__main__":
    main()
