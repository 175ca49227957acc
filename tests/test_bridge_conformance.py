"""What PX4 does and ground stations rely on (issue 14), over UDP with pymavlink as the GCS.

Each test failed before its fix: SYS_STATUS had no pre-arm/geofence bits and battery -1; all
parameters were REAL32; MISSION_CURRENT went back to NOT_STARTED after the last item;
DO_CHANGE_SPEED in MAV_FRAME_MISSION and a WPL home row were refused; landed_state stayed
LANDING until the auto-disarm; MAVFTP requests were ignored (clients waited for time-outs).
"""

from __future__ import annotations

import math
import os
import struct
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))
from test_bridge_helpers import HOME_ALT, M, bridge_gcs, write_wpl  # noqa: E402,F401 (bridge_gcs: a fixture)

from tedhr_fmu.mavlink_bridge import flight as fl  # noqa: E402
from tedhr_fmu.orchestrator.host.frames import Home  # noqa: E402
from tedhr_fmu.params import HCGains  # noqa: E402

pytestmark = pytest.mark.timeout(120)


def _as_int32(wire: float) -> int:
    return struct.unpack("<i", struct.pack("<f", wire))[0]


def _as_wire(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", value))[0]


def test_sys_status_prearm_geofence_battery(bridge_gcs):
    bt, g = bridge_gcs()
    g.wait_heartbeat()
    st = g.recv("SYS_STATUS", 5)
    for bit in (M.MAV_SYS_STATUS_PREARM_CHECK, M.MAV_SYS_STATUS_GEOFENCE):
        assert st.onboard_control_sensors_present & bit and st.onboard_control_sensors_enabled & bit
        assert st.onboard_control_sensors_health & bit  # on the ground: armable, inside the fence
    assert st.battery_remaining == 100 and st.voltage_battery == 16800


def test_integer_parameters_bytewise_like_px4(bridge_gcs):
    bt, g = bridge_gcs()
    g.wait_heartbeat()
    assert g.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    av = g.recv("AUTOPILOT_VERSION", 3)
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert not av.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    g.mav.param_request_read_send(1, 1, b"TEDHR_CTRL", -1)
    pv = g.recv("PARAM_VALUE", 3, lambda m: m.param_id == "TEDHR_CTRL")
    assert pv.param_type == M.MAV_PARAM_TYPE_INT32 and _as_int32(pv.param_value) == 1
    g.mav.param_request_read_send(1, 1, b"HC_K_PP", -1)
    pv = g.recv("PARAM_VALUE", 3, lambda m: m.param_id == "HC_K_PP")
    assert pv.param_type == M.MAV_PARAM_TYPE_REAL32 and pv.param_value == pytest.approx(HCGains().k_pp)
    # set byte-wise (what QGC and MAVSDK send): 2 (hcplus), echoed byte-wise
    g.mav.param_set_send(1, 1, b"TEDHR_CTRL", _as_wire(2), M.MAV_PARAM_TYPE_INT32)
    pv = g.recv("PARAM_VALUE", 3, lambda m: m.param_id == "TEDHR_CTRL")
    assert _as_int32(pv.param_value) == 2 and bt.bridge.controller.name == "hcplus"
    # a C-cast client (REAL32 with a whole number) still works; a fraction is refused
    g.mav.param_set_send(1, 1, b"TEDHR_CTRL", 1.0, M.MAV_PARAM_TYPE_REAL32)
    assert _as_int32(g.recv("PARAM_VALUE", 3, lambda m: m.param_id == "TEDHR_CTRL").param_value) == 1
    g.mav.param_set_send(1, 1, b"TEDHR_SCENARIO", 1.4, M.MAV_PARAM_TYPE_REAL32)
    assert _as_int32(g.recv("PARAM_VALUE", 3, lambda m: m.param_id == "TEDHR_SCENARIO").param_value) == 0
    # the seed, the largest integer: exact
    g.mav.param_set_send(1, 1, b"WIND_SEED", _as_wire(16777215), M.MAV_PARAM_TYPE_INT32)
    assert _as_int32(g.recv("PARAM_VALUE", 3, lambda m: m.param_id == "WIND_SEED").param_value) == 16777215


def _upload(g, items, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
    """items: (frame or None, command, p1, p2, p3, p4, x, y, z)."""
    g.mav.mission_count_send(1, 1, len(items))
    for _ in range(len(items)):
        req = g.recv("MISSION_REQUEST_INT", 3)
        assert req is not None
        fr, cmd, p1, p2, p3, p4, x, y, z = items[req.seq]
        g.mav.mission_item_int_send(1, 1, req.seq, frame if fr is None else fr, cmd, 0, 1, p1, p2, p3, p4, x, y, z)
    return g.recv("MISSION_ACK", 3)


def test_mission_complete_and_speed_item(bridge_gcs):
    """DO_CHANGE_SPEED in MAV_FRAME_MISSION accepted and honoured on the next leg; MISSION_CURRENT
    goes NOT_STARTED -> ACTIVE -> COMPLETE (PX4), and stays COMPLETE."""
    bt, g = bridge_gcs()
    g.wait_heartbeat()
    lat, lon, _ = Home().enu_to_geodetic([0.0, 3.0, 0.0])
    nan = math.nan
    items = [(None, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, 0, 0, 1.0),
             (M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.4, -1, 0, 0, 0, 0),
             (None, M.MAV_CMD_NAV_WAYPOINT, 0, 0.2, 0, nan, int(lat * 1e7), int(lon * 1e7), 1.0)]
    assert _upload(g, items).type == M.MAV_MISSION_ACCEPTED
    assert [it.kind for it in bt.bridge.flight.mission] == ["takeoff", "speed", "waypoint"]
    assert g.recv("MISSION_CURRENT", 3).mission_state == M.MISSION_STATE_NOT_STARTED
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert g.command(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED
    vmax, states = 0.0, []
    while True:
        m = g.recv(["LOCAL_POSITION_NED", "MISSION_CURRENT"], 40)
        assert m is not None
        if m.get_type() == "LOCAL_POSITION_NED":
            vmax = max(vmax, math.hypot(m.vx, m.vy))
        else:
            states.append(m.mission_state)
            if m.mission_state == M.MISSION_STATE_COMPLETE:
                break
    assert M.MISSION_STATE_ACTIVE in states and m.seq == 2 and m.total == 3
    assert 0.35 < vmax <= 0.4 * 1.03, vmax
    assert abs(g.last["LOCAL_POSITION_NED"].x - 3.0) < 0.25
    assert bt.bridge.flight.mode == fl.HOLD and bt.bridge.flight.mission_done
    # the mission's speed ends with it: the shaping bound is the parameter again
    assert bt.bridge.flight.ref.position.limits.v_max[0] == bt.bridge.params["MPC_XY_VEL_MAX"]
    assert g.recv("MISSION_CURRENT", 3).mission_state == M.MISSION_STATE_COMPLETE  # and stays so


def test_wpl_file_with_home_row_uploads_and_flies(bridge_gcs, tmp_path):
    """A QGC WPL 110 file as MAVProxy's `wp save` writes it: row 0 is home (frame 0, AMSL). Loaded
    with pymavlink's MAVWPLoader (what MAVProxy's `wp load` uses) and uploaded item by item."""
    from pymavlink import mavwp
    bt, g = bridge_gcs()
    g.wait_heartbeat()
    path = tmp_path / "m.waypoints"
    write_wpl(path, Home())
    wp = mavwp.MAVWPLoader()
    assert wp.load(str(path)) == 4
    g.mav.mission_count_send(1, 1, wp.count())
    for _ in range(wp.count()):
        req = g.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST"], 3)
        it = wp.wp(req.seq)
        g.mav.mission_item_int_send(1, 1, req.seq, it.frame, it.command, it.current, it.autocontinue, it.param1,
                                    it.param2, it.param3, it.param4, int(it.x * 1e7), int(it.y * 1e7), it.z)
    ack = g.recv("MISSION_ACK", 3)
    assert ack.type == M.MAV_MISSION_ACCEPTED
    assert [it.kind for it in bt.bridge.flight.mission] == ["home", "takeoff", "waypoint", "land"]
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert g.command(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED
    assert g.recv("MISSION_ITEM_REACHED", 20, lambda m: m.seq == 2) is not None
    assert g.wait_armed(False, 30) is not None
    assert abs(bt.bridge.x[0] - 1.0) < 0.1 and abs(bt.bridge.x[1] - 1.0) < 0.1


def test_on_ground_at_land_detection_before_disarm(bridge_gcs):
    bt, g = bridge_gcs(param_overrides={"COM_DISARM_LAND": 3.0})
    g.wait_heartbeat()
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, HOME_ALT + 1.0) == \
        M.MAV_RESULT_ACCEPTED
    assert g.wait_mode(fl.MAIN_AUTO, fl.SUB_LOITER, 20) is not None
    assert g.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    assert g.recv("EXTENDED_SYS_STATE", 10, lambda m: m.landed_state == M.MAV_LANDED_STATE_LANDING)
    es = g.recv("EXTENDED_SYS_STATE", 20, lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND)
    assert es is not None and bt.bridge.flight.armed  # on the ground, the auto-disarm still to come
    assert g.wait_armed(False, 20) is not None


def test_mavftp_requests_get_an_immediate_nak(bridge_gcs):
    """MAVProxy's parameter fetch opens @PARAM/param.pck over MAVFTP first; before, nothing
    answered and it waited for time-outs. Now: NAK FileNotFound (OpenFileRO), with seq + 1."""
    bt, g = bridge_gcs()
    g.wait_heartbeat()
    path = b"@PARAM/param.pck?withdefaults=1"
    payload = bytearray(251)
    payload[0:2] = (41).to_bytes(2, "little")
    payload[3], payload[4] = 4, len(path)  # OpenFileRO
    payload[12:12 + len(path)] = path
    g.mav.file_transfer_protocol_send(0, 1, 1, list(payload))
    m = g.recv("FILE_TRANSFER_PROTOCOL", 3)
    assert m is not None and m.target_system == 255
    pl = bytes(m.payload)
    assert int.from_bytes(pl[0:2], "little") == 42 and pl[3] == 129 and pl[5] == 4  # NAK of OpenFileRO
    assert pl[4] == 1 and pl[12] == 10  # FileNotFound
