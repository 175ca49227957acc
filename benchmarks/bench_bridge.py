"""MAVLink bridge speed figures.

1. sitl, 60 s at --speed 1 (100 Hz): lateness of every control step against its wall deadline
   (median, 99th percentile, max) and missed steps (more than one period late), while a ground
   station in another process arms, takes off and streams offboard set-points at 20 Hz.
2. hil lockstep throughput: tedhr_fmu.loop.simulate (plant, delay, noise, KPIs in this process)
   with the HC on a ``--mode hil`` bridge in another process (its default backend: the controller
   FMU), in steps per second, microseconds per step and x real time, ``--runs`` times; and the
   agreement with the in-process controller. ``--baseline REV`` measures a git revision the same way
   (exported as benchmarks/compare.py does), interleaved with the current tree, the side that goes
   first alternating: each side is one long-lived process with its own bridge, idle (blocked in
   ``select``) while the other side flies. ``--hil-through fmu``: the simulator is the plant's FMUs
   instead, hc-A flown as ``tedhr run --hil-bridge`` flies it (orchestrator.run.fly), and the
   agreement is with the in-process hc-A flight.

    python benchmarks/bench_bridge.py [--sitl-seconds 60] [--hil-seconds 30] [--runs 3]
    python benchmarks/bench_bridge.py --sitl-seconds 0 --hil-seconds 20 --baseline 3f1b62d --runs 5
    python benchmarks/bench_bridge.py --sitl-seconds 0 --hil-seconds 20 --hil-through fmu --runs 5

No target is asserted: the figures are for reading (the machine is shared; see the load average).
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

os.environ["MAVLINK20"] = "1"
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))  # compare.py: the baseline's tree and sides
from compare import RUN_MODULE, TREE_IMPORT  # noqa: E402


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


GCS_SCRIPT = textwrap.dedent("""
    import math, os, sys, time
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil
    M = mavutil.mavlink
    port, seconds = int(sys.argv[1]), float(sys.argv[2])
    g = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    g.wait_heartbeat(timeout=20)
    t0 = time.monotonic()
    g.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    g.mav.command_long_send(1, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, math.nan, math.nan, math.nan, 489.0)
    next_hb = next_sp = 0.0
    offboard = False
    while time.monotonic() - t0 < seconds:
        now = time.monotonic()
        if now >= next_hb:
            g.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            next_hb = now + 1.0
        if now - t0 > 5 and now >= next_sp:
            s = now - t0
            g.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                     math.sin(0.3 * s), math.cos(0.3 * s) - 1, -1.0,
                                                     0, 0, 0, 0, 0, 0, 0, 0)
            next_sp = now + 0.05
            if not offboard and now - t0 > 6:
                g.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
                offboard = True
        g.recv_match(blocking=True, timeout=0.01)
""")


def bench_sitl(seconds: float) -> dict:
    from tedhr_fmu.mavlink_bridge.bridge import Bridge, BridgeConfig

    port = free_port()
    bridge = Bridge(BridgeConfig(endpoints=(f"udpout:127.0.0.1:{port}",), speed=1.0))
    gcs = subprocess.Popen([sys.executable, "-c", GCS_SCRIPT, str(port), str(seconds + 5)])
    time.sleep(2.0)  # let the GCS process finish its imports (2 CPUs here) before real time starts
    try:
        stats = bridge.run(duration=seconds, wall_limit=seconds + 30)
    finally:
        gcs.terminate()
        gcs.wait(5)
        bridge.close()
    s = stats.summary()
    lat = np.asarray(stats.lateness)
    s["missed_at"] = [round(float(k) / 100.0, 2) for k in np.flatnonzero(lat > 0.01)]
    s["z_end"] = float(bridge.x[2])
    s["mode"] = bridge.flight.mode
    return s


# The measuring process of one side, run in either tree (the packages under the project's namespace, or at
# the top level before issue 15): a hil bridge of that tree in a child process, the HC flown through it by
# the core loop; one JSON line per line of stdin.
_HIL_SIDE = TREE_IMPORT + f"RUN_MODULE = {RUN_MODULE!r}\n" + r'''
import json, os, socket, subprocess, time, warnings
warnings.simplefilter("ignore")
os.environ["MAVLINK20"] = "1"
SECONDS = float(sys.argv[2])

bridge_pkg = imp("mavlink_bridge")
try:  # the HIL client is in the FMI host layer since issue 25, in the bridge before
    hil_client = imp("orchestrator.host.hil_client")
except SystemExit:
    hil_client = imp("mavlink_bridge.hil_client")
from tedhr_fmu.controllers import make_controller
from tedhr_fmu.loop import simulate
from tedhr_fmu.params import TimingParams
from tedhr_fmu.references import make_reference
try:  # the bridge flies its default profile's vehicle and gains: so does the plant here
    from tedhr_fmu.profiles import DEFAULT_PROFILE, load_profile
    profile = load_profile(DEFAULT_PROFILE)
    vehicle, gains, choose = profile.vehicle_params(), profile.hc_gains(), ["--profile", DEFAULT_PROFILE]
except ImportError:  # a tree before profiles: the defaults on both sides
    vehicle, gains, choose = None, None, []

s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
port = s.getsockname()[1]
s.close()
bridge = subprocess.Popen([sys.executable, "-c", RUN_MODULE, str(ROOT), bridge_pkg.__name__, "--mode", "hil",
                           "--endpoint", f"udpin:127.0.0.1:{port}", *choose], stdout=subprocess.DEVNULL, cwd=ROOT)
try:
    import inspect
    takes = inspect.signature(hil_client.HilController).parameters
    wait = {"connect_timeout": 120.0} if "connect_timeout" in takes else {}  # the bridge's first start builds FMUs
    timing = TimingParams(duration=SECONDS)
    if os.environ.get("TEDHR_BENCH_HIL_THROUGH") == "fmu":  # `tedhr run --hil-bridge`: the plant's FMUs, hc-A
        run_mod, cfg_mod, scen_mod = imp("orchestrator.run"), imp("orchestrator.configs"), imp("orchestrator.scenarios")
        base = run_mod.apply_overrides(scen_mod.load_scenario(cfg_mod.parse_config("hc-A").scenario))
        url = f"udpout:127.0.0.1:{port}"
        # one connection first, with the long wait (the bridge's first start builds its FMUs)
        hil_client.HilController(url, "hc", base.reference.attitude, vehicle=base.vehicle, timeout=10.0, **wait).close()
        fly_in = lambda t: run_mod.fly("hc", run_mod.apply_overrides(base, duration=t.duration), "core")
        fly_hil = lambda t: run_mod.fly("hc", run_mod.apply_overrides(base, duration=t.duration), "fmu", None, None, url)
        close = lambda: None  # the orchestrator's FMU system holds its own client
    else:
        ctrl = hil_client.HilController(f"udpout:127.0.0.1:{port}", "hc", "steps", vehicle=vehicle, timeout=10.0,
                                        **wait)
        ref = make_reference("steps")
        inproc = make_controller("hc", vehicle, gains)
        fly_in = lambda t: simulate(inproc, ref, vehicle=vehicle, timing=t)
        fly_hil = lambda t: simulate(ctrl, ref, vehicle=vehicle, timing=t)
        close = ctrl.close
    fly_hil(TimingParams(duration=1.0))  # warm-up: both processes' code paths once
    fly_in(TimingParams(duration=1.0))  # the in-process loop's compilation, not timed
    w0 = time.perf_counter()
    r_in = fly_in(timing)
    wall_in = time.perf_counter() - w0
    r_hil = fly_hil(timing)
    agree = {key: float(abs(r_hil.series[key] - r_in.series[key]).max()) for key in ("p", "euler", "u")}
    print(json.dumps({"ready": True, "agree": agree, "inprocess_steps_per_s": len(r_in.series["t"]) / wall_in}),
          flush=True)
    for line in sys.stdin:
        w0, c0 = time.perf_counter(), time.thread_time()
        r = fly_hil(timing)
        wall, cpu = time.perf_counter() - w0, time.thread_time() - c0
        print(json.dumps({"wall": wall, "cpu": cpu, "steps": len(r.series["t"]),
                          "load": os.getloadavg()[0]}), flush=True)
    close()
finally:
    bridge.terminate()
    bridge.wait(10)
'''


def _hil_figures(m: dict, seconds: float) -> str:
    return (f"{m['steps'] / m['wall']:6.0f} steps/s, {m['wall'] / m['steps'] * 1e6:5.1f} us/step, "
            f"{seconds / m['wall']:5.1f} x real time (load {m['load']:.2f})")


def _spread(xs: list[float], fmt: str = "{:.1f}") -> str:
    return f"median {fmt.format(statistics.median(xs))}, range {fmt.format(min(xs))}-{fmt.format(max(xs))}"


def bench_hil(seconds: float, runs: int, baseline: str | None = None) -> None:
    """Print the hil lockstep figures of this tree (and of ``baseline``, interleaved)."""
    from compare import CompareError, Side, baseline_python, baseline_tree, git

    logs = Path(tempfile.mkdtemp(prefix="tedhr-bench-bridge-"))
    here = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    sides: list[tuple[str, str, dict, Path]] = [("current", sys.executable, here, ROOT)]
    if baseline:
        try:
            tree, sha = baseline_tree(baseline, Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
                                      / "tedhr-fmu-compare")
            python, env, how = baseline_python(tree, False)
        except CompareError as exc:
            raise SystemExit(f"bench_bridge: error: {exc}") from None
        head = git("rev-parse", "--short", "HEAD").strip()
        print(f"  baseline {baseline} = {sha[:12]} in {tree} ({how}); current {head}"
              f"{' + uncommitted changes' if git('status', '--porcelain', '--untracked-files=no').strip() else ''}")
        sides.insert(0, ("baseline", python, env, tree))
    started = []
    try:
        for label, python, env, tree in sides:
            side = Side(label, python, env, tree, seconds, logs / f"{label}.log", script=_HIL_SIDE)
            started.append(side)
            ready = side.ready
            a = ready["agree"]
            print(f"  {label}: vs the in-process loop max |dp| {a['p']:.2e} m, max |d euler| {a['euler']:.2e} rad, "
                  f"max |du| {a['u']:.2e} Hz^2; in-process loop {ready['inprocess_steps_per_s']:.0f} steps/s",
                  flush=True)
        got: dict[str, list[dict]] = {side.label: [] for side in started}
        for k in range(runs):
            order = started if k % 2 == 0 else started[::-1]
            for side in order:
                m = side.ask("time", "hil")
                got[side.label].append(m)
                print(f"  run {k + 1:2d} {side.label:8s} {_hil_figures(m, seconds)}", flush=True)
        for side in started:
            xs = [seconds / m["wall"] for m in got[side.label]]
            us = [m["wall"] / m["steps"] * 1e6 for m in got[side.label]]
            print(f"  {side.label}: x real time {_spread(xs)}; us/step {_spread(us)} (target >= 60 x)")
        if baseline:
            ratios = [b["wall"] / c["wall"] for b, c in zip(got["baseline"], got["current"])]
            print(f"  speed-up current/baseline per run: {_spread(ratios, '{:.2f}')}")
    except CompareError as exc:
        raise SystemExit(f"bench_bridge: error: {exc}") from None
    finally:
        for side in started:
            side.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sitl-seconds", type=float, default=60.0, help="0: skip the sitl figure")
    ap.add_argument("--hil-seconds", type=float, default=30.0, help="0: skip the hil figures")
    ap.add_argument("--runs", type=int, default=3, help="hil flights per side")
    ap.add_argument("--baseline", metavar="REV", help="also measure this git revision's hil lockstep, interleaved")
    ap.add_argument("--hil-through", choices=("core", "fmu"), default="core",
                    help="the simulator of the hil figures: the core loop (default) or the FMUs, as `tedhr run "
                         "--hil-bridge` flies hc-A")
    args = ap.parse_args()
    if args.runs < 1:
        ap.error(f"--runs {args.runs}: need at least one run")
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} (1, 5, 15 min)")
    if args.sitl_seconds > 0:
        print(f"sitl: {args.sitl_seconds:g} s at --speed 1, 100 Hz, GCS streaming offboard set-points at 20 Hz")
        s = bench_sitl(args.sitl_seconds)
        print(f"  steps {s['steps']}, lateness median {s['median_ms']:.3f} ms, p99 {s['p99_ms']:.3f} ms, "
              f"max {s['max_ms']:.3f} ms, missed steps {s['missed']} (target: p99 <= 2 ms, none missed)")
        if s["missed_at"]:
            print(f"  missed steps at sim times [s]: {s['missed_at']}")
        print(f"  messages handled {s['handled']}, bad frames {s['bad_frames']}, final altitude {s['z_end']:.3f} m, "
              f"mode {s['mode']}")
    if args.hil_seconds > 0:
        print(f"hil lockstep: HC, scenario A (delay + noise), {args.hil_seconds:g} s, bridge in another process, "
              f"the simulator {'the FMUs (tedhr run --hil-bridge)' if args.hil_through == 'fmu' else 'the core loop'}")
        os.environ["TEDHR_BENCH_HIL_THROUGH"] = args.hil_through
        bench_hil(args.hil_seconds, args.runs, args.baseline)


if __name__ == "__main__":
    main()
