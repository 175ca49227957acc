"""PX4 parity for clients beyond the basic flight (issue 23): the streams GPS_RAW_INT, SYSTEM_TIME,
BATTERY_STATUS and VFR_HUD (with REQUEST_MESSAGE and SET_MESSAGE_INTERVAL for each), DO_CHANGE_SPEED
as a command, yaw in radians, absurd take-off altitudes refused, RTL_RETURN_ALT and MPC_XY_CRUISE,
and ``--tlog`` read by pymavlink's own tools (mavlogdump.py, mavflighttime.py, mavsummarize.py).

A real bridge (in a thread) on a real UDP socket on 127.0.0.1, pymavlink as the ground station;
every wait is on a message or a condition with a time-out.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import time

import pytest

sys.path.insert(0, os.path.dirname(__file__))
from test_bridge_helpers import HOME_ALT, BridgeThread, Gcs, M, bridge_gcs  # noqa: E402,F401 (a fixture)

from tedhr_fmu.orchestrator.host.frames import Home  # noqa: E402

pytestmark = pytest.mark.timeout(180)
HOME = Home()
NEW_STREAMS = {  # message id: PX4's default interval [us] (MAVLINK_MODE_NORMAL; SYSTEM_TIME: ONBOARD)
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 200_000, M.MAVLINK_MSG_ID_VFR_HUD: 250_000,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 2_000_000, M.MAVLINK_MSG_ID_SYSTEM_TIME: 1_000_000}
NAMES = {M.MAVLINK_MSG_ID_GPS_RAW_INT: "GPS_RAW_INT", M.MAVLINK_MSG_ID_VFR_HUD: "VFR_HUD",
         M.MAVLINK_MSG_ID_BATTERY_STATUS: "BATTERY_STATUS", M.MAVLINK_MSG_ID_SYSTEM_TIME: "SYSTEM_TIME"}
BIN = os.path.dirname(sys.executable)  # pymavlink's tools are installed beside the interpreter


def _interval_us(g: Gcs, mid: int) -> int:
    """GET_MESSAGE_INTERVAL's answer (MESSAGE_INTERVAL comes before the COMMAND_ACK)."""
    g.mav.command_long_send(1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, mid, 0, 0, 0, 0, 0, 0)
    return g.recv("MESSAGE_INTERVAL", 3, lambda m: m.message_id == mid).interval_us


def _count_per_sim_second(g: Gcs, name: str, seconds: float = 2.0) -> float:
    """How many ``name`` messages arrive per second of sim time (ATTITUDE's time_boot_ms is the clock)."""
    t0 = g.recv("ATTITUDE", 3).time_boot_ms
    n, t = 0, t0
    deadline = time.monotonic() + 30
    while t - t0 < seconds * 1000 and time.monotonic() < deadline:
        m = g.recv(["ATTITUDE", name], 3)
        if m is None:
            continue
        if m.get_type() == "ATTITUDE":
            t = m.time_boot_ms
        else:
            n += 1
    return n / ((t - t0) / 1000.0)


def test_new_streams_at_px4_rates_with_plausible_content(bridge_gcs):
    bt, g = bridge_gcs()
    assert g.wait_heartbeat()
    for mid, us in NEW_STREAMS.items():
        assert _interval_us(g, mid) == us, NAMES[mid]
    gps = g.recv("GPS_RAW_INT", 3)
    assert (gps.fix_type, gps.satellites_visible) == (M.GPS_FIX_TYPE_3D_FIX, 10)
    assert (gps.lat, gps.lon, gps.alt) == (round(HOME.lat * 1e7), round(HOME.lon * 1e7), round(HOME.alt * 1e3))
    assert gps.eph >= 1 and gps.epv >= 1 and gps.h_acc >= 1 and gps.vel == 0
    nxt = g.recv("GPS_RAW_INT", 3)
    assert nxt.time_usec - gps.time_usec == 200_000  # 5 Hz of sim time, stamped with it
    st = g.recv("SYSTEM_TIME", 5)
    assert abs(st.time_unix_usec / 1e6 - time.time()) < 1.0 and st.time_boot_ms > 0
    bs = g.recv("BATTERY_STATUS", 5)
    assert bs.battery_remaining == 100 and bs.voltages[:4] == [4200] * 4 and bs.voltages[4] == 65535
    assert bs.charge_state == M.MAV_BATTERY_CHARGE_STATE_OK and bs.current_battery == 0  # disarmed: no draw
    hud = g.recv("VFR_HUD", 3)
    assert hud.alt == pytest.approx(HOME_ALT) and hud.groundspeed == 0 and hud.throttle == 0
    assert 3.4 < _count_per_sim_second(g, "VFR_HUD") < 4.6


def test_request_message_and_set_message_interval_for_each_new_stream(bridge_gcs):
    bt, g = bridge_gcs()
    assert g.wait_heartbeat()
    for mid, name in NAMES.items():
        # REQUEST_MESSAGE: ACCEPTED (was DENIED for 24), then the message
        assert g.command(M.MAV_CMD_REQUEST_MESSAGE, mid) == M.MAV_RESULT_ACCEPTED, name
        assert g.recv(name, 2) is not None, name
        # SET_MESSAGE_INTERVAL: 10 Hz of sim time, read back, measured; off; back to the default
        assert g.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 100_000) == M.MAV_RESULT_ACCEPTED, name
        assert _interval_us(g, mid) == 100_000
        assert 9.0 < _count_per_sim_second(g, name) < 11.0, name
        assert g.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1) == M.MAV_RESULT_ACCEPTED
        assert _interval_us(g, mid) == -1
        g.recv("ATTITUDE", 3)  # whatever was on its way before the change has arrived
        assert _count_per_sim_second(g, name, 1.0) == 0, name
        assert g.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 0) == M.MAV_RESULT_ACCEPTED
        assert _interval_us(g, mid) == NEW_STREAMS[mid]


def _goto(g: Gcs, north: float, east: float, up: float, yaw_rad: float = math.nan) -> int:
    """DO_REPOSITION as COMMAND_INT (degE7: COMMAND_LONG's float32 lat/lon are ~0.4 m coarse), as MAVSDK sends it."""
    lat, lon, _ = HOME.enu_to_geodetic([east, north, 0.0])
    return g.command_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, -1, 1, 0, yaw_rad, round(lat * 1e7),
                         round(lon * 1e7), HOME_ALT + up)


def test_reposition_ground_speed_applies_to_that_reposition_only(bridge_gcs):
    """DO_REPOSITION's param1 (ground speed, m/s; -1 default): before, it was ignored. As PX4's navigator,
    it bounds that reposition's ground speed; the next reposition without it flies MPC_XY_CRUISE again."""
    bt, g = bridge_gcs()
    assert g.wait_heartbeat()
    _takeoff(g, 1.0)
    vmax = [0.0]

    def at(n, e):
        def cond(m):
            vmax[0] = max(vmax[0], math.hypot(m.vx, m.vy))
            return abs(m.x - n) < 0.03 and abs(m.y - e) < 0.03 and abs(m.vx) < 0.02 and abs(m.vy) < 0.02
        return cond

    lat, lon, _ = HOME.enu_to_geodetic([0.0, 4.0, 0.0])  # 4 m North
    assert g.command_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, 0.6, 1, 0, math.nan, round(lat * 1e7),
                         round(lon * 1e7), HOME_ALT + 1.0) == M.MAV_RESULT_ACCEPTED
    assert g.wait_position(at(4.0, 0.0), 60)
    assert 0.55 < vmax[0] <= 0.6 * 1.02, vmax
    vmax[0] = 0.0
    assert _goto(g, 0.0, 0.0, 1.0) == M.MAV_RESULT_ACCEPTED  # param1 -1: the default leg speed (2 m/s)
    assert g.wait_position(at(0.0, 0.0), 60)
    assert 1.5 < vmax[0] <= 2.0 * 1.02, vmax


def _takeoff(g: Gcs, alt: float = 1.0, yaw=math.nan) -> None:
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, yaw, math.nan, math.nan, HOME_ALT + alt) == M.MAV_RESULT_ACCEPTED
    assert g.wait_position(lambda m: abs(m.z + alt) < 0.03 and abs(m.vz) < 0.02, 40)


def test_takeoff_at_absurd_altitudes_refused_with_a_reason(bridge_gcs):
    bt, g = bridge_gcs()
    assert g.wait_heartbeat()
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    nan = math.nan
    for alt_amsl, reason in ((math.inf, "inf m"), (3.4e38, "3.4e+38 m"), (HOME_ALT + 60, "60 m"),
                             (-math.inf, "-inf m"), (HOME_ALT - 5, "-5 m")):
        assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, alt_amsl) == M.MAV_RESULT_DENIED
        assert g.texts[-1] == f"Takeoff denied: {reason} not in [0.2, 50] m"  # the STATUSTEXT before the ack
    # COMMAND_INT above home: 60 m over the 50 m ceiling refused as well; the vehicle stayed on the ground
    assert g.command_int(M.MAV_CMD_NAV_TAKEOFF, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, z=60.0) == M.MAV_RESULT_DENIED
    assert bt.bridge.flight.armed and bt.bridge.flight.mode != (4, 2) and bt.bridge.x[2] < 0.01
    # NaN is PX4's (and MAVSDK's) "not given": MIS_TAKEOFF_ALT
    assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, nan) == M.MAV_RESULT_ACCEPTED
    assert g.wait_position(lambda m: abs(m.z + 1.0) < 0.03 and abs(m.vz) < 0.02, 40)


def test_change_speed_command_yaw_in_radians_and_the_rtl_return_altitude(bridge_gcs):
    bt, g = bridge_gcs()
    assert g.wait_heartbeat()
    _takeoff(g, 1.0, yaw=math.radians(30.0))  # NAV_TAKEOFF's yaw in radians, as PX4
    assert g.recv("ATTITUDE", 10, lambda m: abs(math.degrees(m.yaw) - 30.0) < 0.5) is not None
    assert g.command(M.MAV_CMD_DO_CHANGE_SPEED, 7, 1.0, -1) == M.MAV_RESULT_DENIED   # no such speed type
    assert g.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.8, -1) == M.MAV_RESULT_ACCEPTED  # ground speed 0.8 m/s
    vmax = [0.0]

    def at(n, e, d):
        def cond(m):
            vmax[0] = max(vmax[0], math.hypot(m.vx, m.vy))
            return abs(m.x - n) < 0.03 and abs(m.y - e) < 0.03 and abs(m.z - d) < 0.03 and abs(m.vx) < 0.02
        return cond

    # a diagonal leg (4 m N, 3 m E): the ground speed, not each axis, is bounded; yaw 45 deg as radians
    assert _goto(g, 4.0, 3.0, 1.5, math.radians(45.0)) == M.MAV_RESULT_ACCEPTED
    assert g.wait_position(at(4.0, 3.0, -1.5), 60)
    assert 0.75 < vmax[0] <= 0.8 * 1.02, vmax
    assert abs(math.degrees(g.recv("ATTITUDE", 3).yaw) - 45.0) < 0.5
    # speed <= 0: back to the default (MPC_XY_CRUISE, 2 m/s), as PX4's navigator
    assert g.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, -1, -1) == M.MAV_RESULT_ACCEPTED
    vmax[0] = 0.0
    assert _goto(g, 0.0, 3.0, 1.5) == M.MAV_RESULT_ACCEPTED
    assert g.wait_position(at(0.0, 3.0, -1.5), 60)
    assert 1.5 < vmax[0] <= 2.0 * 1.02, vmax
    # RTL_RETURN_ALT: bounded, then RTL climbs to it before it returns (PX4)
    g.mav.param_set_send(1, 1, b"RTL_RETURN_ALT", 200.0, M.MAV_PARAM_TYPE_REAL32)
    assert g.recv("PARAM_VALUE", 3, lambda m: m.param_id == "RTL_RETURN_ALT").param_value == 1.0
    g.mav.param_set_send(1, 1, b"RTL_RETURN_ALT", 3.0, M.MAV_PARAM_TYPE_REAL32)
    assert g.recv("PARAM_VALUE", 3, lambda m: m.param_id == "RTL_RETURN_ALT").param_value == 3.0
    assert g.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED
    climbed = g.wait_position(lambda m: m.z < -2.97 and abs(m.vz) < 0.02, 30)
    assert climbed is not None and math.hypot(climbed.x, climbed.y - 3.0) < 0.02  # straight up first
    assert g.wait_armed(False, 60)
    p = g.recv("LOCAL_POSITION_NED", 3)
    assert math.hypot(p.x, p.y) < 0.05 and abs(p.z) < 0.02
    bt.bridge.params.flush()
    assert '"RTL_RETURN_ALT": 3.0' in open(bt.bridge.cfg.params_file).read()  # saved like the others


# ---------------------------------------------------------------------------------------------- tlog
def _run_tool(tool: str, *args: str) -> str:
    r = subprocess.run([sys.executable, os.path.join(BIN, tool), *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


def test_tlog_read_by_pymavlinks_tools(tmp_path):
    """A ~35 s flight logged with --tlog: take-off, and from 6 cm up a square flown in OFFBOARD with
    velocity set-points (2 m/s, 8 s a side: moving all the time, as mavflighttime.py counts the time
    above a ground speed, not the time in the air), stop, land. mavflighttime.py's time in the air and
    distance within 10 % of the flight's own (LOCAL_POSITION_NED at 33 Hz); every frame in and out
    logged; time stamps on sim time; mavsummarize.py and mavlogdump.py read it.

    Of the time in the air, about 1.8 s is not moving (the climb to 6 cm and its latency, the stop,
    the landing from 0.65 m) and mavflighttime.py counts whole seconds at both ends: hence the 8 s sides
    (in a 20 s flight these 2.8 s would be 14 %)."""
    tlog = tmp_path / "flight.tlog"
    fast = {"MPC_Z_VEL_MAX": 3.0, "MPC_ACC_HOR": 4.0, "MPC_LAND_SPEED": 3.0}
    with BridgeThread(speed=4.0, tlog=str(tlog), param_overrides=fast) as bt:
        g = Gcs(bt.gcs_port)
        try:
            assert g.wait_heartbeat()
            track = []  # (sim s, north, east, up) of every LOCAL_POSITION_NED the ground station gets
            recv_match = g.conn.recv_match

            def recording(*args, **kwargs):
                m = recv_match(*args, **kwargs)
                if m is not None and m.get_type() == "LOCAL_POSITION_NED":
                    track.append((m.time_boot_ms / 1000.0, m.x, m.y, -m.z))
                return m
            g.conn.recv_match = recording
            assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
            assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, HOME_ALT + 1.0) == \
                M.MAV_RESULT_ACCEPTED
            assert g.wait_position(lambda m: -m.z > 0.06, 20)  # in the air: the square starts at once
            velocity = [2.0, 0.0]
            g.stream = lambda: g.position_target(vx=velocity[0], vy=velocity[1], vz=0.0)  # NED [m/s]
            g.recv("LOCAL_POSITION_NED", 2)  # the first set-point is out before the mode change
            assert g.set_mode(6) == M.MAV_RESULT_ACCEPTED  # OFFBOARD
            for vn, ve in ((2.0, 0.0), (0.0, 2.0), (-2.0, 0.0), (0.0, -2.0)):
                velocity[:] = [vn, ve]
                t_end = g.recv("LOCAL_POSITION_NED", 2).time_boot_ms + 8000
                assert g.wait_position(lambda m: m.time_boot_ms >= t_end, 30)
            velocity[:] = [0.0, 0.0]
            assert g.wait_position(lambda m: math.hypot(m.vx, m.vy) < 0.02, 30)
            g.stream = None
            assert g.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
            assert g.wait_armed(False, 60)
            g.pump(0.5)
        finally:
            g.close()
        bt.stop.set()
        bt.thread.join(5.0)
        counted = sum(lk.received + lk.mav.total_packets_sent for lk in bt.bridge.links)
    t_air = [t for t, _, _, up in track if up > 0.05]
    truth_time = t_air[-1] - t_air[0]
    truth_dist = sum(math.hypot(b[1] - a[1], b[2] - a[2]) for a, b in zip(track, track[1:]))
    assert 30.0 < truth_time < 40.0 and truth_dist > 55.0

    # every frame in and out, stamped with sim time
    from pymavlink import mavutil
    log = mavutil.mavlink_connection(str(tlog))
    frames, gps, srcs = 0, [], set()
    while (m := log.recv_match()) is not None:
        assert m.get_type() != "BAD_DATA", m
        frames += 1
        srcs.add(m.get_srcSystem())
        if m.get_type() == "GPS_RAW_INT":
            gps.append((m._timestamp, m.time_usec * 1e-6))
    assert frames == bt.bridge.tlog.frames == counted
    assert srcs == {1, 255}  # the vehicle's frames and the ground station's
    span_log, span_sim = gps[-1][0] - gps[0][0], gps[-1][1] - gps[0][1]
    assert abs(span_log - span_sim) < 0.05, (span_log, span_sim)

    out = _run_tool("mavflighttime.py", "--groundspeed", "0.2", str(tlog))
    mins, secs = re.search(r"Total time in air: (\d+):(\d+)", out).groups()
    dist = float(re.search(r"Total distance travelled: ([\d.]+) meters", out).group(1))
    air = 60 * int(mins) + int(secs)
    print(f"mavflighttime: {air} s, {dist:.1f} m; the flight: {truth_time:.2f} s in the air, {truth_dist:.2f} m")
    assert abs(air - truth_time) <= 0.1 * truth_time, (out, truth_time)
    assert abs(dist - truth_dist) <= 0.1 * truth_dist, (out, truth_dist)

    summary = _run_tool("mavsummarize.py", str(tlog))
    assert "Log started at about" in summary
    summary_dist = float(re.search(r"Total distance : ([\d.]+)m", summary).group(1))
    print(f"mavsummarize: {summary_dist:.1f} m")
    assert abs(summary_dist - truth_dist) <= 0.1 * truth_dist
    dump = _run_tool("mavlogdump.py", "--types", "COMMAND_LONG,COMMAND_ACK,SET_POSITION_TARGET_LOCAL_NED", str(tlog))
    assert dump.count("COMMAND_LONG {") == dump.count("COMMAND_ACK {") == 4  # arm, take-off, offboard, land
    assert dump.count("SET_POSITION_TARGET_LOCAL_NED {") > 20


def test_change_speed_replans_the_leg_under_way(bridge_gcs):
    """DO_CHANGE_SPEED in the middle of a reposition, as PX4 re-plans the leg: faster, the rest of the leg
    flies at the new speed; slower, the vehicle slows down to it and flies the rest of the leg no faster;
    it reaches the target either way. Before, a change applied from the next leg only (the first leg
    would have peaked at 0.5 m/s, the second at 2 m/s)."""
    bt, g = bridge_gcs()
    assert g.wait_heartbeat()
    _takeoff(g, 1.0)

    def speed(m) -> float:
        return math.hypot(m.vx, m.vy)

    def peak_until(cond, timeout):
        seen = []
        last = g.wait_position(lambda m: seen.append(speed(m)) or cond(m), timeout)
        assert last is not None and seen
        return max(seen)

    assert g.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.5, -1) == M.MAV_RESULT_ACCEPTED
    assert _goto(g, 20.0, 0.0, 1.0) == M.MAV_RESULT_ACCEPTED  # a 20 m leg at 0.5 m/s
    assert g.wait_position(lambda m: m.x > 0.2, 30)
    assert g.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 1.5, -1) == M.MAV_RESULT_ACCEPTED  # faster, under way
    v = peak_until(lambda m: abs(m.x - 20.0) < 0.03 and speed(m) < 0.02, 60)
    assert 1.4 < v <= 1.5 * 1.03, v
    assert _goto(g, 0.0, 0.0, 1.0) == M.MAV_RESULT_ACCEPTED  # back, at the 1.5 m/s commanded
    assert g.wait_position(lambda m: speed(m) > 1.0, 30)
    assert g.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.5, -1) == M.MAV_RESULT_ACCEPTED  # slower, under way
    # slowed down into the band first: waiting only for 0.52 let the deceleration's next samples, between
    # 0.52 and 0.515, count as "the rest of the leg" (0.516 once, in a CI run on a loaded machine)
    assert g.wait_position(lambda m: speed(m) <= 0.5 * 1.03, 10)
    v = peak_until(lambda m: abs(m.x) < 0.03 and abs(m.y) < 0.03 and speed(m) < 0.02, 90)
    assert v <= 0.5 * 1.03, v  # the rest of the leg no faster than the new speed
