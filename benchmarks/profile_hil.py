"""Where a HIL lockstep step spends its time: the simulator's side against the bridge's.

    python benchmarks/profile_hil.py [--seconds 20] [--top 12] [--no-profile]

One ``--mode hil`` bridge in a child process (its default backend, the HC FMU) and the HC flown
through it by ``tedhr_fmu.loop.simulate`` in this process (plant, delay, noise, KPIs, the HIL client),
as benchmarks/bench_bridge.py does. Printed: the flight's wall time and steps, each process's CPU
time per step (this process's thread CPU; the bridge's user + system time from /proc), and, unless
``--no-profile``, each side's functions by own time (cProfile, which slows both sides by a similar
factor: the split, not the absolute figures, is what it is for). Nothing is asserted.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"
ROOT = Path(__file__).resolve().parent.parent


def _cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _top(path_or_profile, top: int) -> str:
    out = io.StringIO()
    st = pstats.Stats(path_or_profile, stream=out)
    st.sort_stats("tottime").print_stats(top)
    lines = out.getvalue().splitlines()
    start = next(i for i, line in enumerate(lines) if "ncalls" in line)
    return "\n".join(lines[start:start + top + 1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--top", type=int, default=12)
    ap.add_argument("--no-profile", action="store_true", help="CPU time per step only (no cProfile)")
    args = ap.parse_args()

    from tedhr_fmu.loop import simulate
    from tedhr_fmu.orchestrator.host.hil_client import HilController
    from tedhr_fmu.params import TimingParams
    from tedhr_fmu.profiles import DEFAULT_PROFILE, load_profile
    from tedhr_fmu.references import make_reference

    vehicle = load_profile(DEFAULT_PROFILE).vehicle_params()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    tmp = Path(tempfile.mkdtemp(prefix="tedhr-profile-hil-"))
    prof = tmp / "bridge.prof"
    run = [sys.executable] + ([] if args.no_profile else ["-m", "cProfile", "-o", str(prof)])
    bridge = subprocess.Popen(run + ["-m", "tedhr_fmu.mavlink_bridge", "--mode", "hil", "--endpoint",
                                     f"udpin:127.0.0.1:{port}", "--profile", DEFAULT_PROFILE],
                              stdout=subprocess.DEVNULL, cwd=ROOT)
    try:
        ctrl = HilController(f"udpout:127.0.0.1:{port}", "hc", "steps", vehicle=vehicle, timeout=10.0,
                             connect_timeout=120.0)
        ref = make_reference("steps")
        simulate(ctrl, ref, vehicle=vehicle, timing=TimingParams(duration=1.0))  # both sides' paths once
        waited = [0.0]
        await_controls = ctrl._await_controls

        def timed_await(*a):  # the simulator's wall time blocked on the bridge's answers
            w = time.perf_counter()
            try:
                return await_controls(*a)
            finally:
                waited[0] += time.perf_counter() - w
        ctrl._await_controls = timed_await
        pr = None if args.no_profile else cProfile.Profile()
        b0, c0, w0 = _cpu_seconds(bridge.pid), time.thread_time(), time.perf_counter()
        if pr:
            pr.enable()
        r = simulate(ctrl, ref, vehicle=vehicle, timing=TimingParams(duration=args.seconds))
        if pr:
            pr.disable()
        wall, cpu, bcpu = time.perf_counter() - w0, time.thread_time() - c0, _cpu_seconds(bridge.pid) - b0
        ctrl.close()
    finally:
        bridge.terminate()
        bridge.wait(30)
    n = len(r.series["t"])
    print(f"hil lockstep, HC, {args.seconds:g} s: {n} steps in {wall:.2f} s wall ({args.seconds / wall:.1f}x real "
          f"time{', under cProfile' if pr else ''}), load average {os.getloadavg()[0]:.1f}")
    print(f"  per step: wall {wall / n * 1e6:.0f} us; simulator side (this process) CPU {cpu / n * 1e6:.0f} us; "
          f"bridge CPU {bcpu / n * 1e6:.0f} us; the simulator waited for the bridge's answer {waited[0] / n * 1e6:.0f} us")
    if pr:
        print("\nsimulator side, by own time:")
        print(_top(pr, args.top))
        print("\nbridge side, by own time (the whole run, start-up included):")
        print(_top(str(prof), args.top))
    return 0


if __name__ == "__main__":
    sys.exit(main())
