"""MAVLink bridge speed figures.

1. sitl, 60 s at --speed 1 (100 Hz): lateness of every control step against its wall deadline
   (median, 99th percentile, max) and missed steps (more than one period late), while a ground
   station in another process arms, takes off and streams offboard set-points at 20 Hz.
2. hil lockstep throughput: tedhr_fmu.loop.simulate (plant, delay, noise, KPIs in this process)
   with the HC on a --mode hil bridge in another process, in steps per second and x real time;
   and the agreement with the in-process controller.

    python benchmarks/bench_bridge.py [--sitl-seconds 60] [--hil-seconds 30]
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import textwrap
import time

import numpy as np

os.environ["MAVLINK20"] = "1"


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


def bench_hil(seconds: float) -> dict:
    from tedhr_fmu.mavlink_bridge.hil_client import HilController
    from tedhr_fmu.controllers import make_controller
    from tedhr_fmu.loop import simulate
    from tedhr_fmu.params import TimingParams
    from tedhr_fmu.references import make_reference

    from tedhr_fmu.profiles import DEFAULT_PROFILE, load_profile

    # the bridge flies its default profile's vehicle and gains: so does the plant here
    profile = load_profile(DEFAULT_PROFILE)
    vehicle, gains = profile.vehicle_params(), profile.hc_gains()
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "tedhr_fmu.mavlink_bridge", "--mode", "hil", "--endpoint",
                             f"udpin:127.0.0.1:{port}", "--profile", DEFAULT_PROFILE], stdout=subprocess.DEVNULL)
    try:
        ctrl = HilController(f"udpout:127.0.0.1:{port}", "hc", "steps", vehicle=vehicle, timeout=10.0)
        ref = make_reference("steps")
        simulate(ctrl, ref, vehicle=vehicle, timing=TimingParams(duration=1.0))  # warm-up
        timing = TimingParams(duration=seconds)
        t0 = time.perf_counter()
        r_hil = simulate(ctrl, ref, vehicle=vehicle, timing=timing)
        wall = time.perf_counter() - t0
        t0 = time.perf_counter()
        r_in = simulate(make_controller("hc", vehicle, gains), ref, vehicle=vehicle, timing=timing)
        wall_in = time.perf_counter() - t0
        ctrl.close()
    finally:
        proc.terminate()
        proc.wait(5)
    n = len(r_hil.series["t"])
    return {"steps": n, "wall": wall, "steps_per_s": n / wall, "x_realtime": seconds / wall,
            "inprocess_steps_per_s": n / wall_in,
            "dp_max": float(np.abs(r_hil.series["p"] - r_in.series["p"]).max()),
            "de_max": float(np.abs(r_hil.series["euler"] - r_in.series["euler"]).max()),
            "du_max": float(np.abs(r_hil.series["u"] - r_in.series["u"]).max())}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sitl-seconds", type=float, default=60.0)
    ap.add_argument("--hil-seconds", type=float, default=30.0)
    args = ap.parse_args()
    print(f"sitl: {args.sitl_seconds:g} s at --speed 1, 100 Hz, GCS streaming offboard set-points at 20 Hz")
    s = bench_sitl(args.sitl_seconds)
    print(f"  steps {s['steps']}, lateness median {s['median_ms']:.3f} ms, p99 {s['p99_ms']:.3f} ms, "
          f"max {s['max_ms']:.3f} ms, missed steps {s['missed']} (target: p99 <= 2 ms, none missed)")
    if s["missed_at"]:
        print(f"  missed steps at sim times [s]: {s['missed_at']}")
    print(f"  messages handled {s['handled']}, bad frames {s['bad_frames']}, final altitude {s['z_end']:.3f} m, "
          f"mode {s['mode']}")
    print(f"hil lockstep: HC, scenario A (delay + noise), {args.hil_seconds:g} s, bridge in another process")
    h = bench_hil(args.hil_seconds)
    print(f"  {h['steps']} steps in {h['wall']:.2f} s: {h['steps_per_s']:.0f} steps/s = {h['x_realtime']:.1f} x real "
          f"time (target >= 20 x); in-process loop {h['inprocess_steps_per_s']:.0f} steps/s")
    print(f"  vs in-process: max |dp| {h['dp_max']:.2e} m, max |d euler| {h['de_max']:.2e} rad, "
          f"max |du| {h['du_max']:.2e} Hz^2")


if __name__ == "__main__":
    main()
