"""The mission protocol for the three mission types (issue 23): fences (polygons and circles,
inclusion and exclusion, with the GF_MAX_VER_DIST ceiling) and rally points, each stored on its
own, enforced as PX4 does.

Before: a fence or rally upload was refused (UNSUPPORTED), MISSION_CLEAR_ALL of a fence or rally
list deleted the flight mission and was answered with mission_type 0, and a NAV_TAKEOFF item at
60 m with a 50 m ceiling was accepted and flown into the fence failsafe. The protocol tests run a
real bridge on a real UDP socket with pymavlink as the GCS; the flight-logic tests drive
:class:`FlightLogic` directly. Waits are on conditions with time-outs.
"""

from __future__ import annotations

import math
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from test_bridge_helpers import HOME_ALT, M, bridge_gcs  # noqa: E402,F401 (bridge_gcs: a fixture)

from tedhr_fmu.mavlink_bridge import flight as fl  # noqa: E402
from tedhr_fmu.mavlink_bridge.fence import Area  # noqa: E402
from tedhr_fmu.mavlink_bridge.parameters import ParamStore  # noqa: E402
from tedhr_fmu.orchestrator.host.frames import Home  # noqa: E402

pytestmark = pytest.mark.timeout(120)
HOME = Home()
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
FENCE, RALLY, MISSION = M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY, M.MAV_MISSION_TYPE_MISSION
POLY_IN, POLY_EX = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRCLE_IN, CIRCLE_EX = M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION


def e7(east: float, north: float) -> tuple[int, int]:
    lat, lon, _ = HOME.enu_to_geodetic([east, north, 0.0])
    return int(round(lat * 1e7)), int(round(lon * 1e7))


def item(cmd, east=0.0, north=0.0, z=0.0, p1=0.0, p2=0.0, p3=0.0, p4=0.0, frame=REL):
    """(frame, command, p1, p2, p3, p4, x, y, z) of an item at (east, north) of home."""
    x, y = e7(east, north)
    return (frame, cmd, float(p1), float(p2), float(p3), float(p4), x, y, float(z))


def square(half: float, cmd=POLY_IN, east=0.0, north=0.0) -> list[tuple]:
    corners = [(-half, -half), (half, -half), (half, half), (-half, half)]
    return [item(cmd, east + e, north + n, 0.0, p1=4, frame=M.MAV_FRAME_GLOBAL_INT) for e, n in corners]


def upload(g, items, mission_type=MISSION):
    """Upload ``items``; (the MISSION_ACK or None, the mission_types of the vehicle's requests)."""
    g.mav.mission_count_send(1, 1, len(items), mission_type)
    types = []
    for _ in range(len(items)):
        req = g.recv(["MISSION_REQUEST_INT", "MISSION_ACK"], 3)
        assert req is not None
        if req.get_type() == "MISSION_ACK":
            return req, types
        types.append(req.mission_type)
        fr, cmd, p1, p2, p3, p4, x, y, z = items[req.seq]
        g.mav.mission_item_int_send(1, 1, req.seq, fr, cmd, 0, 1, p1, p2, p3, p4, x, y, z, mission_type)
    return g.recv("MISSION_ACK", 3), types


def download(g, mission_type=MISSION) -> list[tuple]:
    g.mav.mission_request_list_send(1, 1, mission_type)
    count = g.recv("MISSION_COUNT", 3)
    assert count is not None and count.mission_type == mission_type
    out = []
    for seq in range(count.count):
        g.mav.mission_request_int_send(1, 1, seq, mission_type)
        it = g.recv("MISSION_ITEM_INT", 3, lambda m, s=seq: m.seq == s)
        assert it is not None and it.mission_type == mission_type
        out.append((it.frame, it.command, it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z))
    g.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, mission_type)
    return out


def clear(g, mission_type):
    g.mav.mission_clear_all_send(1, 1, mission_type)
    return g.recv("MISSION_ACK", 3)


def same(a: list[tuple], b: list[tuple]) -> bool:
    return len(a) == len(b) and all(np.allclose(np.array(x, float), np.array(y, float), rtol=0, atol=1e-5)
                                    for x, y in zip(a, b))


def _takeoff(g, alt=1.0):
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, HOME_ALT + alt) \
        == M.MAV_RESULT_ACCEPTED
    assert g.wait_mode(fl.MAIN_AUTO, fl.SUB_LOITER, 20) is not None
    assert g.wait_position(lambda m: abs(m.z + alt) < 0.03 and abs(m.vz) < 0.03, 15) is not None


# ---------------------------------------------------------------- the protocol, each type on its own
def test_fence_and_rally_lists_upload_download_and_clear_each_on_their_own(bridge_gcs):
    bt, g = bridge_gcs()
    g.wait_heartbeat()
    f = bt.bridge.flight
    mission = [item(M.MAV_CMD_NAV_TAKEOFF, z=2.0), item(M.MAV_CMD_NAV_WAYPOINT, 3.0, 4.0, 2.0, p2=0.3)]
    fence = square(20.0) + [item(CIRCLE_EX, 8.0, -8.0, p1=3.0, frame=M.MAV_FRAME_GLOBAL_INT),
                            item(CIRCLE_IN, 0.0, 0.0, p1=60.0, frame=M.MAV_FRAME_GLOBAL_INT)]
    rally = [item(M.MAV_CMD_NAV_RALLY_POINT, 5.0, 5.0, 2.0), item(M.MAV_CMD_NAV_RALLY_POINT, -10.0, 3.0, 4.0)]
    for items, mt in ((mission, MISSION), (fence, FENCE), (rally, RALLY)):
        ack, types = upload(g, items, mt)
        assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == mt, (mt, ack)
        assert types == [mt] * len(items)  # every MISSION_REQUEST_INT of the transfer carries its type
    assert [it.kind for it in f.mission] == ["takeoff", "waypoint"]
    assert [(a.inclusion, a.circle) for a in f.fence.areas] == [(True, False), (False, True), (True, True)]
    assert len(f.rally) == 2 and np.allclose(f.rally[1], [-10.0, 3.0, 4.0], atol=0.02)
    # downloaded identical, each of its own type
    assert same(download(g, MISSION), mission) and same(download(g, FENCE), fence) and same(download(g, RALLY), rally)
    # the fence cleared: the mission and the rally points untouched
    ack = clear(g, FENCE)
    assert ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == FENCE
    assert download(g, FENCE) == [] and not f.fence.areas
    assert same(download(g, MISSION), mission) and same(download(g, RALLY), rally) and len(f.mission) == 2
    # the rally points cleared (MISSION_COUNT 0 of their type): the mission untouched
    g.mav.mission_count_send(1, 1, 0, RALLY)
    ack = g.recv("MISSION_ACK", 3)
    assert ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == RALLY
    assert download(g, RALLY) == [] and not f.rally and same(download(g, MISSION), mission)
    # a fence upload again, then the mission cleared: the fence stays
    assert upload(g, fence, FENCE)[0].type == M.MAV_MISSION_ACCEPTED
    ack = clear(g, MISSION)
    assert ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == MISSION
    assert not f.mission and same(download(g, FENCE), fence) and len(f.fence.areas) == 3
    # MAV_MISSION_TYPE_ALL clears the three, answered with its own type
    assert upload(g, rally, RALLY)[0].type == M.MAV_MISSION_ACCEPTED
    ack = clear(g, M.MAV_MISSION_TYPE_ALL)
    assert ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == M.MAV_MISSION_TYPE_ALL
    assert download(g, FENCE) == [] and download(g, RALLY) == [] and download(g, MISSION) == []


def test_bad_fence_and_rally_uploads_are_refused_with_their_type_and_change_nothing(bridge_gcs):
    bt, g = bridge_gcs()
    g.wait_heartbeat()
    f = bt.bridge.flight
    good = square(10.0)
    assert upload(g, good, FENCE)[0].type == M.MAV_MISSION_ACCEPTED
    cases = [  # (items, mission_type, MISSION_ACK type): as PX4 where PX4 checks
        ([item(POLY_IN, 0, 0, p1=2, frame=M.MAV_FRAME_GLOBAL_INT)] * 2, FENCE, M.MAV_MISSION_ERROR),  # < 3 vertices
        (square(5.0)[:3] + [item(CIRCLE_IN, p1=5.0)], FENCE, M.MAV_MISSION_ERROR),  # a polygon cut short
        ([item(CIRCLE_EX, 1, 1, p1=-3.0)], FENCE, M.MAV_MISSION_ERROR),            # a negative radius
        ([item(CIRCLE_EX, 1, 1, p1=3.0, frame=M.MAV_FRAME_LOCAL_NED)], FENCE, M.MAV_MISSION_UNSUPPORTED_FRAME),
        ([item(M.MAV_CMD_NAV_WAYPOINT, 1, 1, 2.0)], FENCE, M.MAV_MISSION_UNSUPPORTED),
        ([item(M.MAV_CMD_NAV_RALLY_POINT, 30.0, 0.0, 2.0)], RALLY, M.MAV_MISSION_INVALID),  # outside the fence
        ([item(M.MAV_CMD_NAV_RALLY_POINT, 3.0, 0.0, 80.0)], RALLY, M.MAV_MISSION_INVALID_PARAM7),  # above the ceiling
        ([item(POLY_IN, 0, 0, p1=4)] * 4, MISSION, M.MAV_MISSION_ERROR),  # a fence item in a mission (PX4)
    ]
    for items, mt, expected in cases:
        ack, _ = upload(g, items, mt)
        assert ack is not None and ack.type == expected and ack.mission_type == mt, (items[0][1], mt, ack)
    assert same(download(g, FENCE), good) and len(f.fence.areas) == 1 and not f.rally and not f.mission
    # an item of another mission_type inside a fence transfer: ERROR (PX4), the transfer ends
    g.mav.mission_count_send(1, 1, 2, FENCE)
    assert g.recv("MISSION_REQUEST_INT", 3, lambda m: m.seq == 0 and m.mission_type == FENCE) is not None
    fr, cmd, p1, p2, p3, p4, x, y, z = item(CIRCLE_IN, p1=50.0)
    g.mav.mission_item_int_send(1, 1, 0, fr, cmd, 0, 1, p1, p2, p3, p4, x, y, z, RALLY)
    ack = g.recv("MISSION_ACK", 3)
    assert ack.type == M.MAV_MISSION_ERROR and ack.mission_type == FENCE and bt.bridge.missions.upload is None


def test_takeoff_item_above_the_fence_ceiling_is_refused_at_upload(bridge_gcs):
    """The issue's case: NAV_TAKEOFF at 60 m relative with the 50 m ceiling was ACCEPTED and flown to
    50.7 m; 3.4e38 m was accepted and the vehicle stayed armed on the ground. Now MISSION_ACK
    INVALID_PARAM7 with a STATUSTEXT naming the ceiling; the stored mission unchanged."""
    bt, g = bridge_gcs()
    g.wait_heartbeat()
    assert bt.bridge.params["GF_MAX_VER_DIST"] == 50.0
    ok = [item(M.MAV_CMD_NAV_TAKEOFF, z=2.0)]
    assert upload(g, ok)[0].type == M.MAV_MISSION_ACCEPTED
    for z, frame in ((60.0, REL), (3.4e38, REL), (HOME_ALT + 60.0, M.MAV_FRAME_GLOBAL_INT), (-5.0, REL)):
        g.texts.clear()
        ack, _ = upload(g, [item(M.MAV_CMD_NAV_TAKEOFF, z=z, frame=frame), item(M.MAV_CMD_NAV_LAND)])
        assert ack is not None and ack.type == M.MAV_MISSION_INVALID_PARAM7 and ack.mission_type == MISSION, z
        texts = [t for t in g.texts if t.startswith("item 0: takeoff alt")]  # sent before the MISSION_ACK
        assert len(texts) == 1, g.texts
        assert ("GF_MAX_VER_DIST 50" in texts[0]) == (z > 0), texts  # the ceiling, or below 0.2 m
    assert same(download(g), ok) and [it.kind for it in bt.bridge.flight.mission] == ["takeoff"]
    # a waypoint above the ceiling: INVALID_PARAM7 too; inside a lowered ceiling the 2 m take-off still fits
    ack, _ = upload(g, ok + [item(M.MAV_CMD_NAV_WAYPOINT, 1.0, 1.0, 51.0)])
    assert ack.type == M.MAV_MISSION_INVALID_PARAM7


def test_positions_outside_an_uploaded_fence_are_refused_at_upload_and_command_time(bridge_gcs):
    bt, g = bridge_gcs()
    g.wait_heartbeat()
    fence = square(6.0) + [item(CIRCLE_EX, 3.0, 3.0, p1=1.5, frame=M.MAV_FRAME_GLOBAL_INT)]
    assert upload(g, fence, FENCE)[0].type == M.MAV_MISSION_ACCEPTED
    for east, north in ((8.0, 0.0), (3.0, 3.5)):  # outside the polygon, inside the exclusion circle
        ack, _ = upload(g, [item(M.MAV_CMD_NAV_TAKEOFF, z=1.0), item(M.MAV_CMD_NAV_WAYPOINT, east, north, 1.0)])
        assert ack.type == M.MAV_MISSION_INVALID and ack.mission_type == MISSION, (east, north)
        ack, _ = upload(g, [item(M.MAV_CMD_NAV_LAND, east, north)])
        assert ack.type == M.MAV_MISSION_INVALID
    _takeoff(g)
    for east, north in ((8.0, 0.0), (3.0, 3.5)):
        lat, lon = e7(east, north)
        g.texts.clear()
        assert g.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.nan, lat * 1e-7, lon * 1e-7, HOME_ALT + 1) \
            == M.MAV_RESULT_DENIED
        assert g.command_int(M.MAV_CMD_DO_REPOSITION, REL, -1, 0, 0, math.nan, lat, lon, 1.0) == M.MAV_RESULT_DENIED
        assert g.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, lat * 1e-7, lon * 1e-7, 0) == M.MAV_RESULT_DENIED
        g.pump(0.1)
        assert any("Reposition is outside geofence" in t for t in g.texts), g.texts
    # an offboard position outside: refused
    g.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 0.0, 8.0, -1.0,
                                             0, 0, 0, 0, 0, 0, 0, 0)
    assert g.recv("COMMAND_ACK", 3, lambda m: m.command == 84).result == M.MAV_RESULT_DENIED
    # inside: accepted and flown
    lat, lon = e7(-2.0, 1.0)
    assert g.command_int(M.MAV_CMD_DO_REPOSITION, REL, -1, 0, 0, math.nan, lat, lon, 1.5) == M.MAV_RESULT_ACCEPTED
    assert g.wait_position(lambda m: abs(m.x - 1.0) < 0.05 and abs(m.y + 2.0) < 0.05 and abs(m.z + 1.5) < 0.05,
                           20) is not None


def test_a_velocity_towards_the_fence_holds_inside_it(bridge_gcs):
    """GF_ACTION 2 (PX4's default, hold) with GF_PREDICT 1: offboard at 1 m/s North towards the
    side of a 4 m square: the vehicle holds before the boundary and stays inside."""
    bt, g = bridge_gcs()
    g.wait_heartbeat()
    assert upload(g, square(4.0), FENCE)[0].type == M.MAV_MISSION_ACCEPTED
    _takeoff(g)
    g.stream = lambda: g.position_target(vx=1.0, vy=0.0, vz=0.0)
    g.pump(0.3)
    assert g.set_mode(fl.MAIN_OFFBOARD) == M.MAV_RESULT_ACCEPTED
    assert g.recv("STATUSTEXT", 20, lambda m: "geofence breached: holding" in m.text) is not None
    assert g.wait_mode(fl.MAIN_AUTO, fl.SUB_LOITER, 5) is not None
    north_max = 0.0
    settled = None
    while settled is None:  # LOCAL_POSITION_NED until at rest; x is North
        m = g.recv("LOCAL_POSITION_NED", 10)
        assert m is not None
        north_max = max(north_max, m.x)
        settled = m if abs(m.vx) < 0.01 and m.x > 2.0 else None
    g.stream = None
    assert 2.5 < north_max < 4.0, north_max     # stopped before the boundary, not far from it
    assert not bt.bridge.flight.fence_breached
    assert bt.bridge.flight.armed and bt.bridge.flight.mode == fl.HOLD


def test_rtl_flies_to_the_nearest_rally_point_and_lands_there(bridge_gcs):
    bt, g = bridge_gcs()
    g.wait_heartbeat()
    rally = [item(M.MAV_CMD_NAV_RALLY_POINT, 3.0, 0.0, 2.0), item(M.MAV_CMD_NAV_RALLY_POINT, -30.0, 30.0, 2.0)]
    assert upload(g, rally, RALLY)[0].type == M.MAV_MISSION_ACCEPTED
    _takeoff(g)
    lat, lon = e7(2.0, 1.0)  # 1.4 m from the first rally point, 2.2 m from home
    assert g.command_int(M.MAV_CMD_DO_REPOSITION, REL, -1, 0, 0, math.nan, lat, lon, 1.0) == M.MAV_RESULT_ACCEPTED
    assert g.wait_position(lambda m: abs(m.x - 1.0) < 0.05 and abs(m.y - 2.0) < 0.05, 20) is not None
    assert g.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED
    assert g.wait_armed(False, 40) is not None
    x = bt.bridge.x
    assert abs(x[0] - 3.0) < 0.1 and abs(x[1]) < 0.1 and x[2] < 0.05, x[:3]


# ---------------------------------------------------------------- the flight logic on its own
def _flying(overrides: dict | None = None, p=(0.0, 0.0, 2.0)) -> fl.FlightLogic:
    params = ParamStore(overrides=overrides or {})
    f = fl.FlightLogic(params)
    assert f.arm(0.0)[0]
    x = np.zeros(13)
    x[6] = 1.0
    x[:3] = p
    f._x = x
    f.ref.reset(0.0, x[:3], (0.0, 0.0, 0.0))
    f.hold(0.0)
    return f


def _outside(f: fl.FlightLogic, t: float = 0.1) -> None:
    """The vehicle pushed (by wind, say) outside a 5 m inclusion square."""
    f.fence.areas = [Area(True, np.array([[-5.0, -5.0], [5.0, -5.0], [5.0, 5.0], [-5.0, 5.0]]))]
    x = f._x.copy()
    x[:3] = (6.0, 0.0, 2.0)
    f.update(t, 0.0, x)


POSCTL = (fl.MAIN_POSCTL, 0)


@pytest.mark.parametrize("action, mode, armed", [(0, POSCTL, True), (1, POSCTL, True), (2, fl.HOLD, True),
                                                 (3, (fl.MAIN_AUTO, fl.SUB_RTL), True), (4, POSCTL, False),
                                                 (5, (fl.MAIN_AUTO, fl.SUB_LAND), True)])
def test_gf_action_is_taken_once_when_the_breach_begins(action, mode, armed):
    """GF_ACTION as PX4's: 0 none, 1 warning, 2 hold, 3 return, 4 terminate (motors off), 5 land."""
    f = _flying({"GF_ACTION": action})
    f.set_mode(0.0, 0.0, POSCTL)
    _outside(f)
    assert f.mode == mode and f.armed == armed and f.fence_breached
    texts = [t for _, t in f.messages]
    assert (action == 0) == (not any("geofence" in t for t in texts)), texts
    if action == 2:  # the GCS takes over: the breach does not trigger again until it ends
        f.set_mode(0.2, 0.0, POSCTL)
        f.update(0.3, 0.0, f._x)
        assert f.mode == POSCTL


def test_arming_and_missions_outside_the_fence_are_refused():
    params = ParamStore()
    f = fl.FlightLogic(params)
    f.fence.areas = [Area(True, np.array([[2.0, 2.0], [8.0, 2.0], [8.0, 8.0], [2.0, 8.0]]))]  # home outside
    ok, why = f.arm(0.0)
    assert not ok and "outside geofence" in why and not f.can_arm()
    params.set("GF_ACTION", 0, persist=False)  # PX4: no pre-arm geofence check without an action
    assert f.can_arm()
    f = _flying()
    f.set_mission([fl.MissionItem("waypoint", np.array([3.0, 0.0, 2.0])), fl.MissionItem("land")])
    f.fence.areas = [Area(False, np.array([[3.0, 0.0]]), 1.0)]  # a fence uploaded after the mission
    ok, why = f.start_mission(0.0)
    assert not ok and "item 0 outside geofence" in why
    assert f.mission_fence_problem() is not None
    f.fence.areas = []
    assert f.start_mission(0.0)[0] and f.mode == (fl.MAIN_AUTO, fl.SUB_MISSION)
    f.fence.areas = [Area(False, np.array([[3.0, 0.0]]), 1.0)]
    f.mission_seq = 0
    f._start_item(0.5)  # found outside when the item starts: hold
    assert f.mode == fl.HOLD and any("outside geofence" in t for _, t in f.messages)


def test_rtl_type_chooses_home_or_the_nearest_rally_point_inside_the_fence():
    f = _flying(p=(4.0, 0.0, 2.0))
    assert np.allclose(f.rtl_target(f._x[:3]), [0.0, 0.0, 2.0])  # no rally point: home
    f.rally = [np.array([5.0, 1.0, 3.0]), np.array([-50.0, 0.0, 3.0])]
    assert np.allclose(f.rtl_target(f._x[:3]), [5.0, 1.0, 2.0])  # RTL_TYPE 0: the nearest of home and rally
    f.rally = [np.array([9.0, 0.0, 3.0]), np.array([-50.0, 0.0, 3.0])]
    assert np.allclose(f.rtl_target(f._x[:3]), [0.0, 0.0, 2.0])  # home is nearer
    f.params.set("RTL_TYPE", 1, persist=False)
    assert np.allclose(f.rtl_target(f._x[:3]), [9.0, 0.0, 2.0])  # RTL_TYPE 1: a rally point first
    f.fence.areas = [Area(False, np.array([[9.0, 0.0]]), 2.0)]   # ... inside the fence only
    assert np.allclose(f.rtl_target(f._x[:3]), [-50.0, 0.0, 2.0])


def test_rtl_types_1_and_3_count_the_missions_landing_and_2_is_refused():
    """PX4's RTL_TYPE 1: the nearest of the rally points and the mission's landing (not home); 3: the
    nearest of home, the rally points and the mission's landing; 2 (the mission path) refused with why."""
    f = _flying(p=(4.0, 0.0, 2.0))
    f.mission = [fl.MissionItem("takeoff", np.array([np.nan, np.nan, 2.0])),
                 fl.MissionItem("land", np.array([6.0, 2.0, 0.0]))]
    f.rally = [np.array([-20.0, 0.0, 3.0])]
    f.params.set("RTL_TYPE", 1, persist=False)
    assert np.allclose(f.rtl_target(f._x[:3]), [6.0, 2.0, 2.0])    # the landing, nearer than the rally point
    f.params.set("RTL_TYPE", 3, persist=False)
    assert np.allclose(f.rtl_target(f._x[:3]), [6.0, 2.0, 2.0])
    f._x[:3] = (1.0, 0.0, 2.0)
    assert np.allclose(f.rtl_target(f._x[:3]), [0.0, 0.0, 2.0])    # 3: home is nearest now
    f.params.set("RTL_TYPE", 1, persist=False)
    assert np.allclose(f.rtl_target(f._x[:3]), [6.0, 2.0, 2.0])    # 1: never home while there is another
    f.params.set("RTL_TYPE", 0, persist=False)
    assert np.allclose(f.rtl_target(f._x[:3]), [0.0, 0.0, 2.0])    # 0: home and rally points only
    f.mission = [fl.MissionItem("land")]                            # a landing where it is: no landing point
    f.params.set("RTL_TYPE", 1, persist=False)
    assert np.allclose(f.rtl_target(f._x[:3]), [-20.0, 0.0, 2.0])
    with pytest.raises(Exception, match="RTL_TYPE = 2: the mission-path return"):
        f.params.set("RTL_TYPE", 2, persist=False)
    assert f.params["RTL_TYPE"] == 1


def test_the_lists_are_kept_across_a_restart(tmp_path):
    """As PX4 keeps missions, fences and rally points (dataman): a bridge started again on the same
    parameter file has the lists the last one accepted, downloaded identical; a clear is kept too; a
    damaged store is named at start and the bridge starts without it (before: every list was lost)."""
    import contextlib
    import subprocess

    from test_bridge_helpers import BridgeThread, Gcs
    params = str(tmp_path / "params.json")
    fence = square(20.0)
    rally = [item(M.MAV_CMD_NAV_RALLY_POINT, 5.0, 5.0, 3.0)]
    mission = [item(M.MAV_CMD_NAV_TAKEOFF, z=1.0), item(M.MAV_CMD_NAV_WAYPOINT, 3.0, 2.0, 1.0)]

    @contextlib.contextmanager
    def bridge():
        """A bridge on the parameter file and its GCS, closed (its writes on disk) at the end."""
        bt = BridgeThread(params_file=params).__enter__()
        g = Gcs(bt.gcs_port)
        try:
            g.wait_heartbeat()
            yield bt, g
        finally:
            g.close()
            bt.__exit__(None, None, None)

    with bridge() as (bt, g):
        for items, mt in ((fence, FENCE), (rally, RALLY), (mission, MISSION)):
            assert upload(g, items, mt)[0].type == M.MAV_MISSION_ACCEPTED
        before = {mt: download(g, mt) for mt in (FENCE, RALLY, MISSION)}
    with bridge() as (bt, g):
        assert {mt: download(g, mt) for mt in (FENCE, RALLY, MISSION)} == before
        assert len(bt.bridge.flight.fence.areas) == 1 and len(bt.bridge.flight.mission) == 2
        g.mav.mission_clear_all_send(1, 1, RALLY)
        assert g.recv("MISSION_ACK", 3).mission_type == RALLY
    with bridge() as (bt, g):
        assert download(g, RALLY) == [] and download(g, FENCE) == before[FENCE]
    (tmp_path / "params.missions.json").write_text("{not json")
    r = subprocess.run([sys.executable, "-m", "tedhr_fmu.mavlink_bridge", "--backend", "inprocess", "--params", params,
                        "--endpoint", "udpout:127.0.0.1:9", "--duration", "0.1"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0 and "not a valid mission store" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_a_hold_during_a_slowed_leg_is_not_undone():
    """DO_CHANGE_SPEED slows a leg under way with a velocity join first; a hold before that join ends
    stays a hold (the vehicle does not resume the old leg when the hold's braking settles)."""
    f = _flying(p=(0.0, 0.0, 2.0))
    t, x = 0.0, f._x

    def fly(seconds):
        nonlocal t
        for _ in range(int(seconds * 100)):
            t += 0.01
            x[0:3], x[3:6] = f.ref.position(t)[0], f.ref.position(t)[1]
            f.update(t, 0.0, x)

    assert f.goto(t, np.array([20.0, 0.0, 2.0]))[0]
    fly(7.0)
    assert np.hypot(*x[3:5]) > 1.0
    assert f.change_speed(0.3, t=t)[0] and f._slowing is not None  # the velocity join, then the leg
    fly(0.2)
    f.hold(t)
    fly(20.0)
    stop = x[:3].copy()
    fly(10.0)
    assert np.allclose(x[:3], stop) and stop[0] < 15.0  # held where it stopped, not back on the leg
