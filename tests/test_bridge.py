"""The MAVLink bridge over real UDP sockets on 127.0.0.1, pymavlink as the ground station."""

from __future__ import annotations

import json
import math
import os
import random
import socket
import sys
import threading
import time

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from test_bridge_helpers import HOME_ALT, Gcs, M, bridge_gcs, free_port, mode_of  # noqa: E402,F401

from tedhr_fmu.mavlink_bridge import flight as fl  # noqa: E402
from tedhr_fmu.orchestrator.host.frames import (Q_ENU_TO_NED, Q_FLU_TO_FRD, WIRE_STATE, Home,  # noqa: E402
                                                enu_to_ned, euler_ned, flu_to_frd, frd_to_flu, local_radii, ned_to_enu,
                                                quat_enu_to_ned, quat_ned_to_enu, state_from_wire_into, wire_state_into,
                                                yaw_enu_to_ned, yaw_ned_to_enu)
from tedhr_fmu.mavlink_bridge.parameters import ParamStore  # noqa: E402
from tedhr_fmu.params import ParameterError  # noqa: E402
from tedhr_fmu.rotations import euler_to_quat, quat_conj, quat_mul, quat_to_rotm  # noqa: E402
from tedhr_fmu.shaping import SmoothTarget  # noqa: E402

pytestmark = pytest.mark.timeout(90)
T_ENU_NED = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1.0]])
B_FLU_FRD = np.diag([1.0, -1.0, -1.0])


# ---------------------------------------------------------------- frames (no sockets)
def test_vectors_both_ways():
    v = np.array([1.0, 2.0, 3.0])  # 1 m East, 2 m North, 3 m Up
    assert enu_to_ned(v).tolist() == [2.0, 1.0, -3.0]
    assert ned_to_enu(enu_to_ned(v)).tolist() == v.tolist()
    assert flu_to_frd(v).tolist() == [1.0, -2.0, -3.0]
    assert flu_to_frd(flu_to_frd(v)).tolist() == v.tolist()


@pytest.mark.parametrize("seed", range(5))
def test_attitude_both_ways(seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    q_ned = quat_enu_to_ned(q)
    # R_NED^FRD = T R_ENU^FLU B: a body vector expressed either way lands on the same world vector
    np.testing.assert_allclose(quat_to_rotm(q_ned), T_ENU_NED @ quat_to_rotm(q) @ B_FLU_FRD, atol=1e-12)
    back = quat_ned_to_enu(q_ned)
    assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-12


@pytest.mark.parametrize("seed", range(5))
def test_the_hil_one_call_conversions_are_the_functions_bit_for_bit(seed):
    """wire_state_into (the HIL client's one compiled call per step) and state_from_wire_into (the HIL
    bridge's) give exactly what the per-vector functions give, for attitudes whose converted scalar part
    comes out negative (flipped) or zero; the cached home radii give the geodetic conversion of local_radii."""
    rng = np.random.default_rng(seed)
    out = np.empty(WIRE_STATE)
    cases = [rng.normal(size=4) for _ in range(50)] + [np.array([0.0, 1.0, -1.0, 0.0]), np.array([0.0, 0.0, 0.0, 1.0])]
    flipped = 0
    for q in cases:
        q = q / np.linalg.norm(q)
        flipped += quat_mul(quat_mul(Q_ENU_TO_NED, q), Q_FLU_TO_FRD)[0] < 0.0
        p, v, w = rng.normal(size=3) * 50, rng.normal(size=3), rng.normal(size=3)
        wire_state_into(p, v, q, w, out)
        want = [*enu_to_ned(p).tolist(), *enu_to_ned(v).tolist(), *quat_enu_to_ned(q).tolist(), *flu_to_frd(w).tolist()]
        got = out[:13].tolist()
        assert [math.copysign(1.0, x) for x in got] == [math.copysign(1.0, x) for x in want]  # zeros' signs too
        assert got == want
    assert 0 < flipped < len(cases)  # both branches of the sign rule ran
    # the bridge's way back: the received state (a quaternion not quite of norm 1, as float32 leaves it)
    x, work, back_flipped = np.empty(13), np.empty(8), 0
    for q in cases:
        q = q / np.linalg.norm(q) * (1.0 + 1e-7 * rng.normal())
        nq = math.sqrt(sum(c * c for c in q.tolist()))
        p_n, v_n, w_b = (rng.normal(size=3).tolist() for _ in range(3))
        state_from_wire_into(*p_n, *v_n, *q.tolist(), nq, *w_b, x, work)
        want = [*ned_to_enu(p_n).tolist(), *ned_to_enu(v_n).tolist(), *quat_ned_to_enu(q / nq).tolist(),
                *frd_to_flu(w_b).tolist()]
        assert [math.copysign(1.0, c) for c in x.tolist()] == [math.copysign(1.0, c) for c in want]
        assert x.tolist() == want
        back_flipped += quat_mul(quat_mul(quat_conj(Q_ENU_TO_NED), q / nq), quat_conj(Q_FLU_TO_FRD))[0] < 0.0
    assert 0 < back_flipped < len(cases)
    h = Home(-33.9, 151.2, 40.0)
    e, n, u = 120.5, -75.25, 3.0
    rm, rn = local_radii(h.lat, h.alt)
    assert h.enu_to_geodetic([e, n, u]) == (h.lat + math.degrees(n / rm),
                                            h.lon + math.degrees(e / (rn * math.cos(math.radians(h.lat)))), h.alt + u)


def test_known_attitudes():
    # level, nose to East in ENU (psi = 0) is yaw +90 deg in NED
    e = euler_ned(np.array([1.0, 0, 0, 0]))
    np.testing.assert_allclose(e, [0, 0, math.pi / 2], atol=1e-12)
    # nose up by 10 deg: ENU/FLU theta = -10 deg (rotation about left axis), NED pitch = +10 deg
    e = euler_ned(euler_to_quat(np.radians([0, -10, 90])))  # facing North
    np.testing.assert_allclose(np.degrees(e), [0, 10, 0], atol=1e-9)
    # right side down: FLU phi = +5 deg is NED roll +5 deg
    e = euler_ned(euler_to_quat(np.radians([5, 0, 90])))
    np.testing.assert_allclose(np.degrees(e), [5, 0, 0], atol=1e-9)
    assert yaw_enu_to_ned(0.0) == pytest.approx(math.pi / 2)
    assert yaw_ned_to_enu(yaw_enu_to_ned(0.3)) == pytest.approx(0.3)


def test_geodetic_round_trip():
    h = Home(47.4, 8.5, 488.0)
    p = np.array([12.5, -30.25, 4.0])
    lat, lon, alt = h.enu_to_geodetic(p)
    assert lat < 47.4 and lon > 8.5 and alt == pytest.approx(492.0)
    np.testing.assert_allclose(h.geodetic_to_enu(lat, lon, alt), p, atol=1e-9)


@pytest.mark.parametrize("lat0", [0.0, 47.397742, -60.0])
def test_geodetic_conversion_against_pymap3d(lat0):
    """WGS-84 local radii (meridional for North, prime vertical for East): against pymap3d's exact
    ENU <-> geodetic conversion. Before: the equatorial radius on both axes, 190 mm off at 100 m
    North at 47 deg; now second order in the distance d: within d^2 (1 + |tan lat|) / 2R, 0.8 mm
    at 100 m at 0 deg, 1.7 mm at 47 deg, in every direction."""
    pymap3d = pytest.importorskip("pymap3d")
    h = Home(lat0, 8.5, 488.0)
    for d in (10.0, 100.0):
        tol = 1.2 * d ** 2 * (1.0 + abs(math.tan(math.radians(lat0)))) / (2 * 6.35e6) + 1e-6
        for az in np.radians(np.arange(0, 360, 45)):
            e, n = d * np.sin(az), d * np.cos(az)
            lat, lon, alt = h.enu_to_geodetic([e, n, 3.0])
            E, N, U = pymap3d.geodetic2enu(lat, lon, alt, h.lat, h.lon, h.alt)
            assert math.hypot(E - e, N - n) < tol, (lat0, d, az, E - e, N - n)
            assert abs(U - 3.0) < d ** 2 / (2 * 6.35e6) * 1.05 + 1e-6  # the tangent plane's curvature drop
            back = h.geodetic_to_enu(*pymap3d.enu2geodetic(e, n, 3.0, h.lat, h.lon, h.alt))
            assert math.hypot(back[0] - e, back[1] - n) < tol


# ---------------------------------------------------------------- shaping (core)
def test_shaping_is_c3_and_bounded():
    s = SmoothTarget([0.0, 0.0, 0.0])
    events = {0: ([0.0, 0.0, 1.0], None), 700: ([3.0, -1.0, 1.0], None),  # re-target mid-join
              2000: (None, [0.5, np.nan, np.nan]), 6000: ([np.nan, np.nan, 2.0], None)}  # velocity on x only
    prof = []
    for k in range(12001):  # 1 ms grid, set-points arrive in time order
        t = k * 1e-3
        if k in events:
            before = np.array(s(t))
            s.set_target(t, *events[k])
            np.testing.assert_allclose(np.array(s(t)), before, atol=1e-9)  # x and its 3 derivatives continuous
        prof.append(np.array(s(t)))
    prof = np.array(prof)
    # the derivatives are continuous everywhere (finite differences agree)
    np.testing.assert_allclose(np.diff(prof[:, 0], axis=0) / 1e-3, prof[1:, 1], atol=5e-3)
    np.testing.assert_allclose(np.diff(prof[:, 1], axis=0) / 1e-3, prof[1:, 2], atol=2e-2)
    assert np.abs(prof[:, 1, :2]).max() <= 2.0 * 1.03 and np.abs(prof[:, 1, 2]).max() <= 1.0 * 1.03
    assert np.abs(prof[:, 2]).max() <= 2.0 * 1.03
    x, v, a, j = s(30.0)
    assert v[0] == pytest.approx(0.5) and v[1] == pytest.approx(0.0) and x[2] == pytest.approx(2.0)
    assert x[1] == pytest.approx(-1.0)


def test_param_store_validates_through_core(tmp_path):
    path = tmp_path / "p.toml"
    st = ParamStore(path)
    with pytest.raises(ParameterError):
        st.set("HC_K_PP", math.nan)
    with pytest.raises(ParameterError):
        st.set("HC_K_PP", -1.0)  # the core's range (> 0)
    with pytest.raises(ParameterError):
        st.set("WIND_Z0_FT", 25.0)
    st.set("HC_K_PP", 33.0)
    st.set("TEDHR_CTRL", 0)
    assert st.flush()  # written by the writer thread, off the caller
    assert ParamStore(path).hc_gains().k_pp == 33.0 and ParamStore(path).controller() == "fc"


# ---------------------------------------------------------------- over UDP
def test_discovery_and_identity(bridge_gcs):
    bt, g = bridge_gcs()
    hb = g.wait_heartbeat()
    assert hb is not None
    assert hb.type == M.MAV_TYPE_HEXAROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert mode_of(hb) == (fl.MAIN_AUTO, fl.SUB_LOITER)
    assert g.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    av = g.recv("AUTOPILOT_VERSION", 3)
    assert av is not None and av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert g.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == M.MAV_RESULT_ACCEPTED
    home = g.recv("HOME_POSITION", 3)
    assert home.altitude == round(HOME_ALT * 1000)
    for t in ("SYS_STATUS", "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
              "EXTENDED_SYS_STATE", "SERVO_OUTPUT_RAW", "ACTUATOR_OUTPUT_STATUS"):
        assert g.recv(t, 3) is not None, t
    assert g.last["EXTENDED_SYS_STATE"].landed_state == M.MAV_LANDED_STATE_ON_GROUND
    # SET_MESSAGE_INTERVAL: 5 Hz of sim time for ATTITUDE, then off
    assert g.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 200000) == M.MAV_RESULT_ACCEPTED
    assert g.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1) == M.MAV_RESULT_ACCEPTED
    g.pump(0.2)
    assert g.recv("ATTITUDE", 0.6) is None
    assert g.command(12345) == M.MAV_RESULT_UNSUPPORTED


def test_parameters(bridge_gcs, tmp_path):
    bt, g = bridge_gcs()
    g.wait_heartbeat()
    n = len(bt.bridge.params.defs)
    g.mav.param_request_list_send(1, 1)
    seen = {}
    deadline = time.monotonic() + 10
    while len(seen) < n and time.monotonic() < deadline:
        m = g.recv("PARAM_VALUE", 1)
        if m is not None:
            seen[m.param_index] = m.param_id
            assert m.param_count == n
    assert len(seen) == n
    names = set(seen.values())
    assert {"FC_Q_P", "HC_K_PP", "TEDHR_CTRL", "WIND_W20", "MIS_TAKEOFF_ALT"} <= names
    # a set is echoed, persisted, and takes effect on the controller
    g.mav.param_set_send(1, 1, b"HC_K_PP", 35.5, M.MAV_PARAM_TYPE_REAL32)
    pv = g.recv("PARAM_VALUE", 3, lambda m: m.param_id == "HC_K_PP")
    assert pv.param_value == pytest.approx(35.5)
    assert bt.bridge.controller.gains.k_pp == pytest.approx(35.5)
    assert bt.bridge.params.flush()
    assert json.loads((tmp_path / "params.json").read_text())["HC_K_PP"] == pytest.approx(35.5)
    g.mav.param_set_send(1, 1, b"TEDHR_CTRL", 0.0, M.MAV_PARAM_TYPE_REAL32)
    assert g.recv("PARAM_VALUE", 3, lambda m: m.param_id == "TEDHR_CTRL").param_value == 0.0
    assert bt.bridge.controller.name == "fc"
    g.mav.param_set_send(1, 1, b"WIND_W20", 4.0, M.MAV_PARAM_TYPE_REAL32)
    assert g.recv("PARAM_VALUE", 3, lambda m: m.param_id == "WIND_W20").param_value == 4.0
    assert bt.bridge.world.wind.params.w20 == 4.0
    # refused: NaN and out of range -> the unchanged value plus a STATUSTEXT
    for bad in (math.nan, -3.0):
        g.texts.clear()
        g.mav.param_set_send(1, 1, b"HC_K_PP", bad, M.MAV_PARAM_TYPE_REAL32)
        pv = g.recv("PARAM_VALUE", 3, lambda m: m.param_id == "HC_K_PP")
        assert pv.param_value == pytest.approx(35.5)
        g.pump(0.2)
        assert any("HC_K_PP refused" in t for t in g.texts)
    assert bt.bridge.params.hc_gains().k_pp == pytest.approx(35.5)
    g.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
    assert g.recv("PARAM_VALUE", 3, lambda m: m.param_id == "MIS_TAKEOFF_ALT").param_value == 1.0


def _takeoff(g, alt_amsl=HOME_ALT + 1.0):
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert g.wait_armed(True, 5) is not None
    assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, alt_amsl) == M.MAV_RESULT_ACCEPTED
    assert g.wait_mode(fl.MAIN_AUTO, fl.SUB_LOITER, 15) is not None  # PX4: hold after take-off
    m = g.wait_position(lambda m: abs(m.z + 1.0) < 0.02 and abs(m.vz) < 0.02, 10)
    assert m is not None


def test_fly_takeoff_offboard_attitude_land(bridge_gcs):
    bt, g = bridge_gcs(speed=5.0)
    g.wait_heartbeat()
    # refusals first: take-off while disarmed, offboard without set-points
    assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, HOME_ALT + 1) == \
        M.MAV_RESULT_DENIED
    _takeoff(g)
    assert g.set_mode(fl.MAIN_OFFBOARD) == M.MAV_RESULT_DENIED  # no set-point stream yet
    # offboard: 1.5 m North of home at 1 m (NED x = North)
    g.stream = lambda: g.position_target(1.5, 0.0, -1.0)
    g.pump(0.3)
    assert g.set_mode(fl.MAIN_OFFBOARD) == M.MAV_RESULT_ACCEPTED
    m = g.wait_position(lambda m: abs(m.x - 1.5) < 0.02 and abs(m.y) < 0.02 and abs(m.z + 1) < 0.02
                        and math.hypot(m.vx, m.vy) < 0.02, 15)
    assert m is not None
    assert bt.bridge.x[1] == pytest.approx(1.5, abs=0.03) and abs(bt.bridge.x[0]) < 0.03  # ENU y = North
    gp = g.recv("GLOBAL_POSITION_INT", 2)
    assert gp.lat > round(Home().lat * 1e7) + 100  # 1.5 m North is ~135e-7 deg
    # attitude set-point while hovering: roll 5 deg, pitch -4 deg, yaw 30 deg (NED), position held
    q_ned = euler_to_quat(np.radians([5.0, -4.0, 30.0]))  # ZYX Euler in NED/FRD -> quaternion (same formula)
    g.stream = lambda: (g.position_target(1.5, 0.0, -1.0),
                        g.mav.set_attitude_target_send(0, 1, 1, 0b00000111, list(q_ned), 0, 0, 0, 0.5))
    att = g.recv("ATTITUDE", 20, lambda m: abs(math.degrees(m.roll) - 5) < 0.3 and
                 abs(math.degrees(m.pitch) + 4) < 0.3 and abs(math.degrees(m.yaw) - 30) < 0.3)
    assert att is not None
    g.pump(1.0)
    lp = g.last["LOCAL_POSITION_NED"]
    assert abs(lp.x - 1.5) < 0.05 and abs(lp.y) < 0.05 and abs(lp.z + 1) < 0.05
    a = g.last["ATTITUDE"]
    assert abs(math.degrees(a.roll) - 5) < 0.5 and abs(math.degrees(a.pitch) + 4) < 0.5
    # land and disarm
    g.stream = None
    assert g.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    assert g.wait_armed(False, 20) is not None
    assert g.recv("EXTENDED_SYS_STATE", 3).landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert abs(g.last["LOCAL_POSITION_NED"].z) < 0.01


def test_setpoint_validation(bridge_gcs):
    bt, g = bridge_gcs()
    g.wait_heartbeat()
    _takeoff(g)
    ref_before = bt.bridge.flight.ref.position.target()[0].copy()
    cases = [dict(x=math.nan, y=0.0, z=-1.0), dict(x=1e6, y=0.0, z=-1.0), dict(x=0.0, y=0.0, z=5.0),
             dict(x=0.0, y=0.0, z=-1.0, vx=50.0)]
    for c in cases:
        g.texts.clear()
        mask = (64 | 128 | 256 | 2048 | 1024) | (0 if "vx" in c else (8 | 16 | 32))
        g.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, c["x"], c["y"], c["z"],
                                                 c.get("vx", 0.0), 0, 0, 0, 0, 0, 0, 0)
        ack = g.recv("COMMAND_ACK", 3, lambda m: m.command == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED)
        assert ack is not None and ack.result == M.MAV_RESULT_DENIED, c
        g.pump(0.1)
        assert g.texts, c
    # NaN take-off altitude means MIS_TAKEOFF_ALT; an altitude below home is refused
    assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 1.0) == M.MAV_RESULT_DENIED
    np.testing.assert_allclose(bt.bridge.flight.ref.position.target()[0], ref_before)
    # disarm in the air refused without the force magic
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_DENIED
    assert g.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, fl.MAIN_MANUAL) == \
        M.MAV_RESULT_DENIED


def test_takeoff_default_altitude_and_command_int(bridge_gcs):
    bt, g = bridge_gcs()
    g.wait_heartbeat()
    g.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 1.5, M.MAV_PARAM_TYPE_REAL32)
    assert g.recv("PARAM_VALUE", 3, lambda m: m.param_id == "MIS_TAKEOFF_ALT").param_value == 1.5
    assert g.command_int(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0) == M.MAV_RESULT_ACCEPTED
    assert g.command_int(M.MAV_CMD_NAV_TAKEOFF, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, z=math.nan) == \
        M.MAV_RESULT_ACCEPTED
    assert g.wait_position(lambda m: abs(m.z + 1.5) < 0.02 and abs(m.vz) < 0.02, 15) is not None


def test_failsafe_hold_then_land(bridge_gcs):
    bt, g = bridge_gcs(speed=5.0, param_overrides={"COM_DL_LOSS_T": 0.6, "TEDHR_FS_HOLD": 5.0})
    g.wait_heartbeat()
    _takeoff(g)
    g.heartbeats = False  # the link goes quiet: only receive
    fs = g.recv("STATUSTEXT", 5, lambda m: "Failsafe" in m.text)
    assert fs is not None and bt.bridge.flight.mode == fl.HOLD and bt.bridge.flight.armed
    hold_p = bt.bridge.x[:3].copy()
    land = g.wait_mode(fl.MAIN_AUTO, fl.SUB_LAND, 10)
    assert land is not None and land.system_status == M.MAV_STATE_CRITICAL
    assert np.linalg.norm(bt.bridge.x[:2] - hold_p[:2]) < 0.05
    assert g.wait_armed(False, 20) is not None


def test_mission_upload_and_fly(bridge_gcs):
    bt, g = bridge_gcs(speed=5.0)
    g.wait_heartbeat()
    h = Home()
    lat, lon, _ = h.enu_to_geodetic([1.0, 1.0, 0.0])  # 1 m East, 1 m North
    items = [(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 1.0), (M.MAV_CMD_NAV_WAYPOINT, int(lat * 1e7), int(lon * 1e7), 1.2),
             (M.MAV_CMD_NAV_LAND, 0, 0, 0.0)]
    g.mav.mission_count_send(1, 1, len(items))
    for _ in range(len(items)):
        req = g.recv("MISSION_REQUEST_INT", 3)
        assert req is not None
        cmd, x, y, z = items[req.seq]
        g.mav.mission_item_int_send(1, 1, req.seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 0, 1,
                                    0, 0, 0, math.nan, x, y, z)
    ack = g.recv("MISSION_ACK", 3)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert g.command(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED
    reached = g.recv("MISSION_ITEM_REACHED", 20, lambda m: m.seq == 1)
    assert reached is not None
    lp = g.last.get("LOCAL_POSITION_NED")
    assert lp is not None and abs(lp.x - 1.0) < 0.35 and abs(lp.y - 1.0) < 0.35
    assert g.wait_armed(False, 25) is not None
    np.testing.assert_allclose(bt.bridge.x[:2], [1.0, 1.0], atol=0.1)


def test_foreign_and_fuzzed_traffic(bridge_gcs):
    bt, g = bridge_gcs(speed=2.0)
    g.wait_heartbeat()
    # foreign system: a command addressed to system 42 is ignored (no ack, not armed)
    g.mav.command_long_send(42, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert g.recv("COMMAND_ACK", 0.5) is None and not bt.bridge.flight.armed
    # fuzz: random bytes, truncated and bit-flipped frames at a high rate from the GCS's own
    # socket (the peer the bridge's connected socket hears; other sources never reach it)
    src = g.conn.port
    bridge_addr = None
    for lk in bt.bridge.links:
        bridge_addr = ("127.0.0.1", lk.conn.port.getsockname()[1])
    good = g.mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(g.mav)
    rng = random.Random(1)
    stop = threading.Event()
    sent = [0]

    def fuzz():
        while not stop.is_set():
            kind = rng.randrange(4)
            if kind == 0:
                data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
            elif kind == 1:
                data = good[: rng.randrange(1, len(good))]
            elif kind == 2:
                b = bytearray(good)
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
                data = bytes(b)
            else:  # valid header, unknown message id, bad CRC
                data = bytes([0xFD, 9, 0, 0, 7, 200, 1, 0x34, 0x12, 0x00]) + bytes(11)
            try:
                src.sendto(data, bridge_addr)
            except OSError:
                pass
            sent[0] += 1
            if sent[0] % 50 == 0:
                time.sleep(0.001)

    th = threading.Thread(target=fuzz, daemon=True)
    k0 = bt.bridge.stats.steps
    t0 = time.monotonic()
    th.start()
    try:
        # it keeps answering while flooded
        for name in (b"HC_K_PP", b"FC_Q_P", b"WIND_W20"):
            g.mav.param_request_read_send(1, 1, name, -1)
            assert g.recv("PARAM_VALUE", 3, lambda m: m.param_id == name.decode()) is not None
        assert g.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
        g.pump(1.5)
    finally:
        stop.set()
        th.join(2)
    wall = time.monotonic() - t0
    steps = bt.bridge.stats.steps - k0
    assert sent[0] > 2000
    # the control loop kept stepping through the flood (its pace on a loaded machine is a benchmark's
    # business, benchmarks/bench_bridge.py, not a test's: it was 0.9 x 200 steps per wall second here, and
    # failed when the machine's two cores ran other work)
    assert steps >= 100, (steps, wall)
    assert sum(lk.bad for lk in bt.bridge.links) > 500
    # every arm frame in the flood was truncated or bit-flipped (the CRC covers all but the magic)
    assert not bt.bridge.flight.armed
    assert bt.thread.is_alive()


def test_signing(bridge_gcs, tmp_path):
    key = bytes(range(32))
    bt, g = bridge_gcs(key=key)  # the GCS starts unsigned
    # unsigned: refused (no ack, not armed); the bridge's own heartbeats are signed
    g.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert g.recv("COMMAND_ACK", 1.0) is None and not bt.bridge.flight.armed
    # wrong key: refused
    bad = Gcs(0, key=bytes(32), url=f"udpout:127.0.0.1:{bt.bridge.links[0].conn.port.getsockname()[1]}")
    bad.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    time.sleep(0.5)
    assert not bt.bridge.flight.armed
    bad.close()
    # signed: accepted
    g.conn.setup_signing(key, sign_outgoing=True, link_id=7)
    assert g.wait_heartbeat() is not None
    for _ in range(3):  # UDP may drop a datagram on a loaded machine: a fresh signed frame each try
        arm_frame = g.mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0,
                                              0).pack(g.mav)
        g.conn.write(arm_frame)
        ack = g.recv("COMMAND_ACK", 3, lambda m: m.command == M.MAV_CMD_COMPONENT_ARM_DISARM)
        if ack is not None:
            break
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED and bt.bridge.flight.armed
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
    assert not bt.bridge.flight.armed
    # replay of the captured signed arm frame: refused (timestamp not newer)
    g.conn.write(arm_frame)
    assert g.recv("COMMAND_ACK", 1.0) is None and not bt.bridge.flight.armed
    assert bt.bridge.links[0].signing.badsig_count + bt.bridge.links[0].signing.reject_count >= 3


def test_cli_parses_and_runs(tmp_path):
    import argparse
    from tedhr_fmu.mavlink_bridge import cli
    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    port = free_port()
    args = p.parse_args(["--controller", "fc", "--endpoint", f"udpout:127.0.0.1:{port}", "--speed", "10",
                         "--duration", "0.5", "--home", "45.0,7.0,300", "--params", str(tmp_path / "x.toml"),
                         "--set", "MIS_TAKEOFF_ALT=2"])
    assert cli.main(args) == 0
    args = p.parse_args(["--home", "bad"])
    assert cli.main(args) == 2


def test_sitl_through_fmus(bridge_gcs):
    """The default world of `tedhr bridge`: plant, wind and sensors FMUs plus the controller FMU,
    through fmpy. Take off to 1 m, move 1 m North in offboard, land and disarm."""
    bt, g = bridge_gcs(speed=5.0, backend="fmu")
    g.wait_heartbeat()
    from tedhr_fmu.mavlink_bridge.fmu_backends import FmuController, FmuWorld
    assert isinstance(bt.bridge.world, FmuWorld) and isinstance(bt.bridge.controller, FmuController)
    _takeoff(g)
    g.stream = lambda: g.position_target(1.0, 0.0, -1.0)
    g.pump(0.3)
    assert g.set_mode(fl.MAIN_OFFBOARD) == M.MAV_RESULT_ACCEPTED
    m = g.wait_position(lambda m: abs(m.x - 1.0) < 0.02 and abs(m.y) < 0.02 and abs(m.z + 1) < 0.02, 15)
    assert m is not None and bt.bridge.x[1] == pytest.approx(1.0, abs=0.03)
    g.stream = None
    assert g.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    assert g.wait_armed(False, 20) is not None
