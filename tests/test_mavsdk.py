"""MAVSDK (the mavsdk 4.x wheel: the native C++ library in this process) against `tedhr bridge`
running in a subprocess, over UDP on loopback: what an offboard program sees of the vehicle.

One bridge (in process backend, --speed 8) and one MAVSDK instance serve the module; every
flight test starts and ends landed and disarmed. All waits are on conditions (telemetry
polled until it holds) with generous deadlines; nothing sleeps for a fixed time.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time

import pytest

from tedhr_fmu.profiles import load_profile

mavsdk = pytest.importorskip("mavsdk", minversion="4")
from mavsdk import Autopilot, ComponentType, Configuration, ConnectionResult, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action, ActionError  # noqa: E402
from mavsdk.plugins.geofence import FenceType, Geofence, GeofenceData, Point, Polygon  # noqa: E402
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan  # noqa: E402
from mavsdk.plugins import mission_raw  # noqa: E402
from mavsdk.plugins.offboard import Attitude, Offboard, PositionNedYaw  # noqa: E402
from mavsdk.plugins.param import Param, ParamError, ParamResult  # noqa: E402
from mavsdk.plugins.telemetry import FixType, FlightMode, LandedState, Telemetry  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from test_bridge_helpers import free_port  # noqa: E402

from tedhr_fmu.orchestrator.host.frames import Home  # noqa: E402

pytestmark = pytest.mark.timeout(300)
SPEED = 8.0
HOME = Home()


def wait_for(cond, timeout: float, what: str):
    """Poll ``cond()`` until truthy; fail naming ``what`` after ``timeout`` wall seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.02)  # a polling interval, not a wait for an event
    pytest.fail(f"timed out after {timeout} s waiting for {what}")


class Drone:
    def __init__(self, system) -> None:
        self.system = system
        self.action = Action(system)
        self.telemetry = Telemetry(system)
        self.param = Param(system)
        self.offboard = Offboard(system)
        self.mission = Mission(system)
        self.geofence = Geofence(system)
        self.mission_raw = mission_raw.MissionRaw(system)

    def ned(self):
        return self.telemetry.position_velocity_ned()

    def at(self, n: float, e: float, d: float, tol: float = 0.05, vtol: float = 0.05) -> bool:
        pv = self.ned()
        p, v = pv.position, pv.velocity
        return (abs(p.north_m - n) < tol and abs(p.east_m - e) < tol and abs(p.down_m - d) < tol
                and math.sqrt(v.north_m_s ** 2 + v.east_m_s ** 2 + v.down_m_s ** 2) < vtol)


@pytest.fixture(scope="module")
def bridge():
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "tedhr_fmu.mavlink_bridge", "--backend", "inprocess",
                             "--speed", str(SPEED), "--endpoint", f"udpout:127.0.0.1:{port}"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    first = proc.stdout.readline()  # printed once set up (signal handlers installed, loop starting)
    assert first.startswith("tedhr bridge: sitl mode"), first + proc.stdout.read()
    yield proc, port
    proc.terminate()
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out  # SIGTERM: a clean stop with the loop statistics
    assert "missed" in out


@pytest.fixture(scope="module")
def sdk(bridge):
    proc, port = bridge
    t0 = time.monotonic()
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    assert m.add_any_connection(f"udpin://127.0.0.1:{port}") == ConnectionResult.SUCCESS
    system = m.first_autopilot(60.0)
    assert system is not None, "no autopilot discovered within 60 s"
    drone = Drone(system)
    drone.discovery_s = time.monotonic() - t0
    yield drone
    m.destroy()


@pytest.fixture
def drone(sdk):
    """The vehicle landed and disarmed at the start (and checked so at the end) of a test."""
    wait_for(lambda: not sdk.telemetry.armed(), 60, "disarmed before the test")
    yield sdk
    wait_for(lambda: not sdk.telemetry.armed(), 60, "disarmed after the test")


def _takeoff(d: Drone, alt: float = 1.0) -> None:
    """Take off where the vehicle stands (home, unless a test landed elsewhere)."""
    d.action.set_takeoff_altitude(alt)
    wait_for(lambda: d.telemetry.health().is_armable, 20, "health().is_armable")
    p0 = d.ned().position
    d.action.arm()
    d.action.takeoff()
    wait_for(lambda: d.telemetry.flight_mode() == FlightMode.HOLD and d.at(p0.north_m, p0.east_m, -alt, 0.05, 0.03),
             60, f"hovering at {alt} m in HOLD after take-off")
    assert d.telemetry.in_air()


def _land(d: Drone) -> None:
    d.action.land()
    wait_for(lambda: d.telemetry.landed_state() == LandedState.ON_GROUND, 60, "ON_GROUND after landing")
    assert not d.telemetry.in_air()
    wait_for(lambda: not d.telemetry.armed(), 30, "auto-disarm")


# ---------------------------------------------------------------------------------------------
def test_discovery_identity_health_telemetry(sdk):
    d = sdk
    assert d.discovery_s < 60
    assert d.system.has_autopilot()
    assert d.system.autopilot_type() == Autopilot.PX4
    wait_for(lambda: d.telemetry.health().is_armable, 20, "is_armable (SYS_STATUS pre-arm bit)")
    h = d.telemetry.health()
    assert h.is_gyrometer_calibration_ok and h.is_accelerometer_calibration_ok
    wait_for(lambda: d.telemetry.flight_mode() == FlightMode.HOLD, 10, "flight mode HOLD")
    wait_for(lambda: d.telemetry.landed_state() == LandedState.ON_GROUND, 10, "ON_GROUND")
    wait_for(lambda: d.telemetry.battery().remaining_percent == 100.0, 10, "battery 100 %")
    pos = wait_for(lambda: (lambda p: p if math.isfinite(p.latitude_deg) else None)(d.telemetry.position()),
                   10, "a global position")
    assert pos.latitude_deg == pytest.approx(HOME.lat, abs=2e-7)
    assert pos.longitude_deg == pytest.approx(HOME.lon, abs=2e-7)
    assert pos.absolute_altitude_m == pytest.approx(HOME.alt, abs=0.01) and abs(pos.relative_altitude_m) < 0.01
    home = wait_for(lambda: (lambda p: p if math.isfinite(p.latitude_deg) else None)(d.telemetry.home()),
                    10, "the home position")
    assert home.latitude_deg == pytest.approx(HOME.lat, abs=2e-7)
    q = d.telemetry.attitude_quaternion()
    assert math.isclose(q.w ** 2 + q.x ** 2 + q.y ** 2 + q.z ** 2, 1.0, abs_tol=1e-5)


def test_float_and_int_parameters(sdk):
    d = sdk
    assert d.param.get_param_float("HC_K_PP") == pytest.approx(load_profile().hc_gains().k_pp, rel=1e-6)  # the default profile's
    assert d.param.get_param_int("TEDHR_CTRL") == 1        # INT32, byte-wise
    assert d.param.get_param_int("TEDHR_SCENARIO") == 0
    d.param.set_param_int("TEDHR_SCENARIO", 1)
    assert d.param.get_param_int("TEDHR_SCENARIO") == 1
    d.param.set_param_int("TEDHR_SCENARIO", 0)
    d.param.set_param_float("MPC_LAND_SPEED", 0.8)
    assert d.param.get_param_float("MPC_LAND_SPEED") == pytest.approx(0.8)
    d.param.set_param_float("MPC_LAND_SPEED", 0.7)
    with pytest.raises(ParamError) as e:  # types are declared: a float read of an int is refused
        d.param.get_param_float("TEDHR_CTRL")
    assert e.value.result == ParamResult.WRONG_TYPE
    with pytest.raises(ParamError):       # out of range: refused, the old value stays
        d.param.set_param_int("TEDHR_CTRL", 7)
    assert d.param.get_param_int("TEDHR_CTRL") == 1
    allp = d.param.get_all_params()
    names = {p.name for p in allp.int_params} | {p.name for p in allp.float_params}
    assert {"TEDHR_CTRL", "WIND_SEED", "HC_K_PP", "MIS_TAKEOFF_ALT"} <= names
    assert "TEDHR_CTRL" in {p.name for p in allp.int_params}


def test_arm_takeoff_hold_land(drone):
    d = drone
    _takeoff(d, 1.2)
    d.action.hold()
    wait_for(lambda: d.telemetry.flight_mode() == FlightMode.HOLD and d.at(0, 0, -1.2, 0.03, 0.03), 20, "hold")
    _land(d)
    assert abs(d.ned().position.down_m) < 0.02


def test_goto_and_return_to_launch(drone):
    d = drone
    _takeoff(d, 1.0)
    lat, lon, _ = HOME.enu_to_geodetic([1.0, 2.0, 0.0])  # 1 m East, 2 m North
    d.action.goto_location(lat, lon, HOME.alt + 1.5, float("nan"))
    wait_for(lambda: d.at(2.0, 1.0, -1.5, 0.03, 0.03), 60, "at the goto location")
    with pytest.raises(ActionError):  # outside GF_MAX_HOR_DIST (100 m): refused
        far = HOME.enu_to_geodetic([0.0, 500.0, 0.0])
        d.action.goto_location(far[0], far[1], HOME.alt + 1.5, float("nan"))
    d.action.return_to_launch()
    wait_for(lambda: d.telemetry.flight_mode() == FlightMode.RETURN_TO_LAUNCH, 10, "RTL mode")
    wait_for(lambda: not d.telemetry.armed(), 90, "landed at home and disarmed")
    p = d.ned().position
    assert math.hypot(p.north_m, p.east_m) < 0.05 and abs(p.down_m) < 0.02


def test_gps_time_speed_goto_yaw_and_rtl_altitude(drone):
    """Issue 23, as PX4 answers MAVSDK: gps_info/raw_gps (GPS_RAW_INT), unix_epoch_time (SYSTEM_TIME),
    battery (BATTERY_STATUS), set_current_speed in flight (DO_CHANGE_SPEED), goto_location's yaw
    (radians on the wire), get/set_return_to_launch_altitude (RTL_RETURN_ALT), flown by RTL."""
    d = drone
    gps = wait_for(lambda: (lambda g: g if g.fix_type == FixType.FIX_3D else None)(d.telemetry.gps_info()), 20,
                   "gps_info: a 3D fix")
    assert gps.num_satellites == 10
    raw = d.telemetry.raw_gps()
    assert raw.latitude_deg == pytest.approx(HOME.lat, abs=2e-7) and raw.longitude_deg == pytest.approx(HOME.lon, abs=2e-7)
    assert raw.absolute_altitude_m == pytest.approx(HOME.alt, abs=0.01) and 0 < raw.hdop < 1
    wait_for(lambda: abs(d.telemetry.unix_epoch_time() * 1e-6 - time.time()) < 1.0, 20,
             "unix_epoch_time within 1 s of the host's clock")
    bat = wait_for(lambda: (lambda b: b if b.voltage_v > 0 else None)(d.telemetry.battery()), 20, "BATTERY_STATUS")
    assert 14.0 < bat.voltage_v < 16.81 and 0 < bat.remaining_percent <= 100  # the synthetic 4S pack (float32)
    assert d.action.get_takeoff_altitude() == pytest.approx(1.0)              # MIS_TAKEOFF_ALT
    assert d.action.get_return_to_launch_altitude() == pytest.approx(1.0)     # RTL_RETURN_ALT's default
    d.action.set_return_to_launch_altitude(2.5)
    try:
        assert d.action.get_return_to_launch_altitude() == pytest.approx(2.5)
        _takeoff(d, 1.0)
        d.action.set_current_speed(1.0)
        track = {"vmax": 0.0, "up_max": 0.0}

        def watch(pv, _user_data):
            track["vmax"] = max(track["vmax"], math.hypot(pv.velocity.north_m_s, pv.velocity.east_m_s))
            track["up_max"] = max(track["up_max"], -pv.position.down_m)
        handle = d.telemetry.subscribe_position_velocity_ned(watch)
        try:
            lat, lon, _ = HOME.enu_to_geodetic([0.0, 5.0, 0.0])  # 5 m North, heading 45 deg
            d.action.goto_location(lat, lon, HOME.alt + 1.0, 45.0)
            wait_for(lambda: d.at(5.0, 0.0, -1.0, 0.03, 0.03) and abs(d.telemetry.attitude_euler().yaw_deg - 45.0) < 3.0,
                     60, "at the goto location, heading 45 deg")
            assert 0.9 < track["vmax"] <= 1.05, track   # set_current_speed(1.0), measured in flight
            leg = (track["vmax"], d.telemetry.attitude_euler().yaw_deg)
            track["up_max"] = 0.0
            d.action.return_to_launch()
            wait_for(lambda: not d.telemetry.armed(), 90, "RTL landed at home and disarmed")
        finally:
            d.telemetry.unsubscribe_position_velocity_ned(handle)
        print(f"measured: goto's peak ground speed {leg[0]:.3f} m/s, yaw {leg[1]:.2f} deg; RTL height "
              f"{track['up_max']:.3f} m")
        assert track["up_max"] == pytest.approx(2.5, abs=0.05), track  # climbed to RTL_RETURN_ALT first
        p = d.ned().position
        assert math.hypot(p.north_m, p.east_m) < 0.05 and abs(p.down_m) < 0.02
    finally:
        d.action.set_return_to_launch_altitude(1.0)


def test_offboard_position_and_attitude(drone):
    d = drone
    _takeoff(d, 1.0)
    d.offboard.set_position_ned(PositionNedYaw(1.5, -1.0, -1.0, 0.0))
    d.offboard.start()
    wait_for(lambda: d.telemetry.flight_mode() == FlightMode.OFFBOARD, 10, "OFFBOARD")
    wait_for(lambda: d.at(1.5, -1.0, -1.0, 0.02, 0.02), 60, "the offboard position")
    # attitude: roll 5, pitch -4, yaw 30 deg (NED) held while the position stays where it was
    d.offboard.set_attitude(Attitude(5.0, -4.0, 30.0, 0.5))

    def attitude_reached():
        e = d.telemetry.attitude_euler()
        return abs(e.roll_deg - 5.0) < 0.3 and abs(e.pitch_deg + 4.0) < 0.3 and abs(e.yaw_deg - 30.0) < 0.3
    wait_for(attitude_reached, 60, "the offboard attitude")
    wait_for(lambda: d.at(1.5, -1.0, -1.0, 0.05, 0.05), 30, "the position held under the tilted attitude")
    # the attitude target stays until replaced (held independently of the position): level it
    d.offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.5))
    wait_for(lambda: (lambda e: abs(e.roll_deg) < 0.3 and abs(e.pitch_deg) < 0.3 and abs(e.yaw_deg) < 0.3)(
        d.telemetry.attitude_euler()), 60, "level again, yaw North")
    d.offboard.stop()
    wait_for(lambda: d.telemetry.flight_mode() == FlightMode.HOLD, 10, "HOLD after offboard stop")
    _land(d)


def test_mission_upload_download_fly_with_speed_item(drone):
    d = drone
    items = []
    for east, north, alt, speed in ((0.0, 0.0, 1.0, float("nan")), (0.0, 3.0, 1.0, 0.5),
                                    (2.0, 3.0, 1.5, float("nan"))):
        lat, lon, _ = HOME.enu_to_geodetic([east, north, 0.0])
        items.append(MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=alt, speed_m_s=speed,
                                 is_fly_through=False, acceptance_radius_m=0.2, yaw_deg=float("nan"),
                                 loiter_time_s=float("nan"), gimbal_pitch_deg=float("nan"),
                                 gimbal_yaw_deg=float("nan"), camera_photo_interval_s=float("nan"),
                                 camera_photo_distance_m=float("nan")))
    d.mission.upload_mission(MissionPlan(items))
    back = d.mission.download_mission().mission_items
    assert len(back) == 3
    for a, b in zip(items, back):
        assert b.latitude_deg == pytest.approx(a.latitude_deg, abs=2e-7)
        assert b.longitude_deg == pytest.approx(a.longitude_deg, abs=2e-7)
        assert b.relative_altitude_m == pytest.approx(a.relative_altitude_m, abs=1e-3)
    assert back[1].speed_m_s == pytest.approx(0.5)
    assert not d.mission.is_mission_finished()
    vmax = {"north leg": 0.0, "east leg": 0.0}

    def watch(pv, _user_data):  # every POSITION_VELOCITY_NED sample, on MAVSDK's callback thread
        p, v = pv.position, pv.velocity
        speed = math.hypot(v.north_m_s, v.east_m_s)
        if 0.3 < p.north_m < 2.7 and abs(p.east_m) < 0.1:        # before the speed item: 2 m/s bound
            vmax["north leg"] = max(vmax["north leg"], speed)
        if abs(p.north_m - 3.0) < 0.1 and 0.3 < p.east_m < 1.7:  # after it (MAVSDK: item 1's speed)
            vmax["east leg"] = max(vmax["east leg"], speed)
    handle = d.telemetry.subscribe_position_velocity_ned(watch)
    try:
        wait_for(lambda: d.telemetry.health().is_armable, 20, "is_armable")
        d.action.arm()
        d.mission.start_mission()
        wait_for(lambda: d.telemetry.flight_mode() in (FlightMode.MISSION, FlightMode.HOLD), 10, "MISSION mode")
        wait_for(d.mission.is_mission_finished, 120, "is_mission_finished()")
    finally:
        d.telemetry.unsubscribe_position_velocity_ned(handle)
    assert vmax["north leg"] > 1.0, vmax
    assert 0.4 < vmax["east leg"] <= 0.5 * 1.03, vmax  # DO_CHANGE_SPEED 0.5 m/s honoured
    assert d.at(3.0, 2.0, -1.5, 0.2, 0.05)
    wait_for(lambda: d.telemetry.flight_mode() == FlightMode.HOLD, 10, "HOLD after the mission")
    d.mission.clear_mission()
    _land(d)


def test_readme_example_runs_as_written():
    """mavlink_bridge/examples/mavsdk_offboard.py, the README's MAVSDK 4.x example, unchanged,
    against its own bridge (run faster than real time)."""
    example = os.path.join(os.path.dirname(__file__), "..", "mavlink_bridge", "examples", "mavsdk_offboard.py")
    port = free_port()
    bridge = subprocess.Popen([sys.executable, "-m", "tedhr_fmu.mavlink_bridge", "--backend", "inprocess", "--speed", "8",
                               "--endpoint", f"udpout:127.0.0.1:{port}"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        r = subprocess.run([sys.executable, example, f"udpin://127.0.0.1:{port}"], capture_output=True, text=True,
                           timeout=240)
    finally:
        bridge.terminate()
        bridge.wait(timeout=30)
    assert r.returncode == 0, r.stdout + r.stderr
    for line in ("hovering at 1 m", "corner north 1.0 east 1.0", "holding roll 5", "landed and disarmed"):
        assert line in r.stdout


# --------------------------------------------------------------------------------------------- fences (issue 23)
def _mission_item(east: float, north: float, alt: float) -> MissionItem:
    lat, lon, _ = HOME.enu_to_geodetic([east, north, 0.0])
    nan = float("nan")
    return MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=alt, speed_m_s=nan,
                       is_fly_through=False, acceptance_radius_m=0.2, yaw_deg=nan, loiter_time_s=nan,
                       gimbal_pitch_deg=nan, gimbal_yaw_deg=nan, camera_photo_interval_s=nan,
                       camera_photo_distance_m=nan)


def test_geofence_refuses_a_goto_outside_and_clear_geofence_leaves_the_mission_to_fly(drone):
    """Before: upload_geofence was refused (UNSUPPORTED) and clear_geofence deleted the flight mission.
    Now the polygon is stored (download_geofence returns it), a goto outside it is refused and the
    vehicle stays inside; clear_geofence leaves the mission, which then flies to its end."""
    d = drone
    d.mission.upload_mission(MissionPlan([_mission_item(0.0, 2.0, 1.0), _mission_item(2.0, 2.0, 1.5)]))
    corners = [HOME.enu_to_geodetic([e, n, 0.0])[:2] for e, n in ((-6, -6), (6, -6), (6, 6), (-6, 6))]
    d.geofence.upload_geofence(GeofenceData([Polygon([Point(lat, lon) for lat, lon in corners],
                                                     FenceType.INCLUSION)], []))
    back = d.geofence.download_geofence()
    assert len(back.polygons) == 1 and not back.circles and back.polygons[0].fence_type == FenceType.INCLUSION
    for p, (lat, lon) in zip(back.polygons[0].points, corners):
        assert p.latitude_deg == pytest.approx(lat, abs=2e-7) and p.longitude_deg == pytest.approx(lon, abs=2e-7)
    assert len(d.mission.download_mission().mission_items) == 2  # the fence upload left the mission
    farthest = {"m": 0.0}

    def watch(pv, _user_data):  # every POSITION_VELOCITY_NED sample: how far out the vehicle got
        farthest["m"] = max(farthest["m"], abs(pv.position.north_m), abs(pv.position.east_m))
    handle = d.telemetry.subscribe_position_velocity_ned(watch)
    try:
        _takeoff(d, 1.0)
        outside = HOME.enu_to_geodetic([10.0, 0.0, 0.0])  # 10 m East: inside GF_MAX_HOR_DIST, outside the polygon
        with pytest.raises(ActionError):
            d.action.goto_location(outside[0], outside[1], HOME.alt + 1.0, float("nan"))
        inside = HOME.enu_to_geodetic([4.0, -3.0, 0.0])
        d.action.goto_location(inside[0], inside[1], HOME.alt + 1.0, float("nan"))
        wait_for(lambda: d.at(-3.0, 4.0, -1.0, 0.05, 0.03), 60, "at the goto location inside the fence")
        with pytest.raises(ActionError):  # refused again from there: the vehicle holds where it is
            d.action.goto_location(outside[0], outside[1], HOME.alt + 1.0, float("nan"))
        assert d.at(-3.0, 4.0, -1.0, 0.05, 0.05) and d.telemetry.flight_mode() == FlightMode.HOLD
        d.geofence.clear_geofence()
        after = d.geofence.download_geofence()
        assert not after.polygons and not after.circles
        assert len(d.mission.download_mission().mission_items) == 2  # clear_geofence left the mission
        progress = []
        ph = d.mission.subscribe_mission_progress(lambda mp, _u: progress.append((mp.current, mp.total)))
        try:
            d.mission.start_mission()
            wait_for(d.mission.is_mission_finished, 120, "is_mission_finished() after clear_geofence")
        finally:
            d.mission.unsubscribe_mission_progress(ph)
        assert progress and progress[-1] == (2, 2) and any(c == 1 for c, _ in progress), progress
        assert d.at(2.0, 2.0, -1.5, 0.2, 0.05)
    finally:
        d.telemetry.unsubscribe_position_velocity_ned(handle)
    assert farthest["m"] < 6.0, farthest
    d.mission.clear_mission()
    _land(d)


def test_takeoff_item_above_the_fence_ceiling_is_refused_at_upload_and_rally_points_kept_apart(sdk):
    """Before: NAV_TAKEOFF at 60 m relative with the 50 m ceiling (GF_MAX_VER_DIST) was accepted and
    flown into the fence failsafe. Now the upload fails (MISSION_ACK INVALID_PARAM7) and the mission
    on the vehicle is the one before. Rally points upload and download on their own."""
    d = sdk
    d.geofence.clear_geofence()
    assert d.param.get_param_float("GF_MAX_VER_DIST") == 50.0
    rel = 6  # MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    lat, lon, _ = HOME.enu_to_geodetic([1.0, 1.0, 0.0])
    x, y = int(round(lat * 1e7)), int(round(lon * 1e7))

    def raw(seq, cmd, z, mission_type=0, px=x, py=y):
        return mission_raw.MissionItem(seq, rel, cmd, int(seq == 0), 1, 0.0, 0.0, 0.0, float("nan"), px, py, z,
                                       mission_type)
    good = [raw(0, 22, 2.0), raw(1, 21, 0.0)]  # NAV_TAKEOFF 2 m, NAV_LAND
    d.mission_raw.upload_mission(good)
    for z in (60.0, 3.4e38):
        with pytest.raises(mission_raw.MissionRawError):
            d.mission_raw.upload_mission([raw(0, 22, z), raw(1, 21, 0.0)])
    back = d.mission_raw.download_mission()
    assert [(it.command, it.z) for it in back] == [(22, 2.0), (21, 0.0)]
    rally = [raw(0, 5100, 3.0, 2), raw(1, 5100, 4.0, 2, x + 500, y - 300)]  # MAV_CMD_NAV_RALLY_POINT
    d.mission_raw.upload_rally_points(rally)
    got = d.mission_raw.download_rallypoints()
    assert [(it.command, it.x, it.y, it.z) for it in got] == [(5100, x, y, 3.0), (5100, x + 500, y - 300, 4.0)]
    assert [(it.command, it.z) for it in d.mission_raw.download_mission()] == [(22, 2.0), (21, 0.0)]
    d.mission.clear_mission()  # (MAVSDK uploads no empty rally list; tests/test_bridge_fences.py clears one)
    assert not d.mission_raw.download_mission() and len(d.mission_raw.download_rallypoints()) == 2

