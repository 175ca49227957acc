"""Telemetry: the messages the vehicle streams, their intervals, HEARTBEAT and AUTOPILOT_VERSION.

Streams run on sim time (``send_due(t)`` after each control step; in hil on the wall clock) at
PX4-like default rates (:data:`DEFAULT_INTERVALS`), changed per message with
MAV_CMD_SET_MESSAGE_INTERVAL (mavlink.io "Message Interval": interval_us 0 = the default rate,
-1 = off; below one control period it is one control period) and read back with
MAV_CMD_GET_MESSAGE_INTERVAL (MESSAGE_INTERVAL: -1 off, 0 not streamed). HEARTBEAT goes out
once a second of wall time (a GCS's link-loss timer runs on wall time whatever ``--speed`` is).

The streams clients read besides (PX4's rates on its MAVLINK_MODE_NORMAL link, SYSTEM_TIME its
MAVLINK_MODE_ONBOARD rate: see :data:`DEFAULT_INTERVALS`): GPS_RAW_INT (a 3D fix of the exact
position, 10 satellites, the accuracies from the feedback noise), SYSTEM_TIME (the host's clock),
BATTERY_STATUS (the synthetic pack of :mod:`.battery`), VFR_HUD.

Frames: the state is ENU/FLU; every message is NED/FRD on the wire
(:mod:`tedhr_fmu.orchestrator.host.frames`). Values beyond a field's wire type are rounded here
(:func:`_r`) and clamped by the link.
"""

from __future__ import annotations

import math
import time
from typing import Callable, Sequence

import numpy as np

from tedhr_fmu import __version__
from tedhr_fmu.rotations import quat_to_euler
from tedhr_fmu.signals import X_OMEGA, X_P, X_Q, X_V

from . import flight as fl
from .battery import CELLS, Battery
from tedhr_fmu.orchestrator.host.frames import enu_to_ned, euler_ned, flu_to_frd, quat_enu_to_ned, yaw_enu_to_ned
from .link import Link, mavlink as M
from .ports import LoopStats, Sender, Setup, VehicleState
from .validation import Refused, finite

# default telemetry intervals [s of sim time] (HEARTBEAT: 1 s of wall time)
DEFAULT_INTERVALS = {
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 0.02,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0.02,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.03,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    M.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.5,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 0.1,
    M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: 0.1,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    # PX4's defaults (mavlink_main.cpp): GPS_RAW_INT 5 Hz, VFR_HUD 4 Hz, BATTERY_STATUS 0.5 Hz in
    # MAVLINK_MODE_NORMAL (PX4 SITL's GCS link, UDP 14550); SYSTEM_TIME is not streamed in that mode,
    # 1 Hz in MAVLINK_MODE_ONBOARD (PX4 SITL's API link, UDP 14540, MAVSDK's)
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 0.2,
    M.MAVLINK_MSG_ID_VFR_HUD: 0.25,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 2.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
}
GPS_SATELLITES = 10
# PX4's BAT_LOW_THR, BAT_CRIT_THR, BAT_EMERGEN_THR: BATTERY_STATUS charge_state below each
_CHARGE_STATES = ((0.15, M.MAV_BATTERY_CHARGE_STATE_OK), (0.07, M.MAV_BATTERY_CHARGE_STATE_LOW),
                  (0.05, M.MAV_BATTERY_CHARGE_STATE_CRITICAL), (-1.0, M.MAV_BATTERY_CHARGE_STATE_EMERGENCY))

SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
           | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
           | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | M.MAV_SYS_STATUS_GEOFENCE | M.MAV_SYS_STATUS_PREARM_CHECK)
# health bits that depend on the state: pre-arm checks pass / geofence not breached (as PX4)
STATE_HEALTH = M.MAV_SYS_STATUS_GEOFENCE | M.MAV_SYS_STATUS_PREARM_CHECK

CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)


class Telemetry:
    """Builds and paces the outgoing telemetry, sent on ``out``: the vehicle's ``state`` (x, u, t),
    its ``flight`` logic, the loop's ``stats`` and the ``links``' counters (SYS_STATUS errors, the
    signing refusals); ``applied(u)`` is the command the world's motors apply (sitl); ``unix_clock()``
    the host's clock [s since 1970] (SYSTEM_TIME)."""

    def __init__(self, out: Sender, setup: Setup, state: VehicleState, flight: fl.FlightLogic, stats: LoopStats,
                 links: Sequence[Link], applied: Callable[[np.ndarray], np.ndarray],
                 unix_clock: Callable[[], float] = time.time) -> None:
        self.out, self.setup, self.state, self.flight = out, setup, state, flight
        self.stats, self.links, self.applied, self.unix_clock = stats, links, applied, unix_clock
        self.battery = Battery()
        self.intervals = dict(DEFAULT_INTERVALS)     # [s]; 0 = off
        self.next_due = {mid: 0.0 for mid in self.intervals}
        self.next_heartbeat = 0.0                    # [s wall]
        self.last_rejects = 0                        # signing refusals already reported
        self.uid = int.from_bytes(b"TEDHR" + bytes([setup.sysid, 0, 0]), "little")

    # ---------------------------------------------------------------- HEARTBEAT
    def base_mode(self) -> int:
        """MAV_MODE_FLAG bits as PX4 sets them: custom mode and stabilize always, guided in AUTO and
        OFFBOARD, auto in AUTO, safety-armed when armed (always in hil), HIL in hil."""
        f, hil = self.flight, self.setup.mode == "hil"
        bm = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        main = f.mode[0]
        if main in (fl.MAIN_AUTO, fl.MAIN_OFFBOARD):
            bm |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if main == fl.MAIN_AUTO:
            bm |= M.MAV_MODE_FLAG_AUTO_ENABLED
        if f.armed or hil:
            bm |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if hil:
            bm |= M.MAV_MODE_FLAG_HIL_ENABLED
        return bm

    def heartbeat(self):
        """HEARTBEAT: hexarotor, PX4, PX4's custom mode; standby, active when armed, critical in failsafe."""
        f = self.flight
        status = M.MAV_STATE_CRITICAL if f.failsafe else (M.MAV_STATE_ACTIVE if f.armed else M.MAV_STATE_STANDBY)
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_HEXAROTOR, M.MAV_AUTOPILOT_PX4, self.base_mode(),
                                           fl.custom_mode(*f.mode), status, 3)

    def send_heartbeat(self, wall: float) -> None:
        """HEARTBEAT once a wall second on every link, with a STATUSTEXT when signing refused frames since."""
        if wall >= self.next_heartbeat:
            self.next_heartbeat = wall + 1.0
            self.out.send(self.heartbeat())
            rejects = sum(lk.signing.reject_count + lk.signing.badsig_count for lk in self.links)
            if rejects > self.last_rejects:
                self.out.statustext(M.MAV_SEVERITY_WARNING, f"signing: refused {rejects - self.last_rejects} frame(s)")
                self.last_rejects = rejects

    # ---------------------------------------------------------------- streams
    def build(self, mid: int, t: float):
        """Message ``mid`` from the current state, stamped with sim time ``t``; None if not built here."""
        setup, st, f = self.setup, self.state, self.flight
        x = st.x
        ms = int(round(t * 1000.0)) & 0xFFFFFFFF  # time_boot_ms
        if mid == M.MAVLINK_MSG_ID_ATTITUDE:
            e = euler_ned(x[X_Q])
            w = flu_to_frd(x[X_OMEGA])
            return M.MAVLink_attitude_message(ms, e[0], e[1], e[2], w[0], w[1], w[2])
        if mid == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q = quat_enu_to_ned(x[X_Q])
            w = flu_to_frd(x[X_OMEGA])
            return M.MAVLink_attitude_quaternion_message(ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2], [0.0] * 4)
        if mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            p, v = enu_to_ned(x[X_P]), enu_to_ned(x[X_V])
            return M.MAVLink_local_position_ned_message(ms, p[0], p[1], p[2], v[0], v[1], v[2])
        if mid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = setup.home.enu_to_geodetic(x[X_P])
            v = enu_to_ned(x[X_V])
            hdg = math.degrees(yaw_enu_to_ned(quat_to_euler(x[X_Q])[2])) % 360.0
            return M.MAVLink_global_position_int_message(
                ms, _r(lat * 1e7), _r(lon * 1e7), _r(alt * 1e3), _r(x[2] * 1e3),
                _r(v[0] * 100), _r(v[1] * 100), _r(v[2] * 100), _r(hdg * 100) % 36000)
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            h = setup.home
            return M.MAVLink_home_position_message(int(round(h.lat * 1e7)), int(round(h.lon * 1e7)),
                                                   int(round(h.alt * 1e3)), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                                   0.0, 0.0, 0.0, int(t * 1e6))
        if mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, f.landed_state)
        if mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            lat = self.stats.lateness[-100:]
            load = int(min(1000, 1000 * (np.mean(lat) if lat else 0.0) / setup.dt))
            health = SENSORS & ~STATE_HEALTH
            if f.armed or f.can_arm():        # PX4: the pre-arm bit is healthy when arming would pass
                health |= M.MAV_SYS_STATUS_PREARM_CHECK
            if not f.fence_breached:
                health |= M.MAV_SYS_STATUS_GEOFENCE
            b = self.battery  # synthetic (battery.py)
            return M.MAVLink_sys_status_message(SENSORS, SENSORS, health, load, _r(b.voltage * 1000),
                                                _r(b.current * 100), _r(b.remaining * 100), 0,
                                                min(65535, self.stats.bad_frames + sum(lk.bad for lk in self.links)),
                                                0, 0, 0, 0)
        if mid == M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
            u_max = setup.u_max
            ua = self.applied(st.u) if setup.mode == "sitl" else np.clip(st.u, 0, u_max)
            pwm = [int(round(1000 + 1000 * math.sqrt(max(ui, 0.0) / u_max))) if f.armed or
                   setup.mode == "hil" else 900 for ui in ua]
            return M.MAVLink_servo_output_raw_message(int(t * 1e6) & 0xFFFFFFFF, 0, *pwm, 0, 0)
        if mid == M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS:
            ua = self.applied(st.u) if setup.mode == "sitl" else st.u
            return M.MAVLink_actuator_output_status_message(int(t * 1e6), 6, list(map(float, ua)) + [0.0] * 26)
        if mid == M.MAVLINK_MSG_ID_MISSION_CURRENT:
            state = (M.MISSION_STATE_NO_MISSION if not f.mission else
                     M.MISSION_STATE_COMPLETE if f.mission_done else  # PX4: after the last item
                     M.MISSION_STATE_ACTIVE if f.mode == (fl.MAIN_AUTO, fl.SUB_MISSION) else M.MISSION_STATE_NOT_STARTED)
            return M.MAVLink_mission_current_message(f.mission_seq, len(f.mission), state, 0)
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            # flight_sw_version as PX4: major.minor.patch in bytes 3..1, byte 0 the type (0xFF: release)
            major, minor, patch = (int(s) for s in (__version__.split(".") + ["0", "0"])[:3])
            sw = (major << 24) | (minor << 16) | (patch << 8) | 0xFF
            return M.MAVLink_autopilot_version_message(CAPABILITIES, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                       0, 0, self.uid)
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return self.heartbeat()
        if mid == M.MAVLINK_MSG_ID_GPS_RAW_INT:
            return self.gps_raw_int(t)
        if mid == M.MAVLINK_MSG_ID_SYSTEM_TIME:
            return M.MAVLink_system_time_message(int(self.unix_clock() * 1e6), ms)
        if mid == M.MAVLINK_MSG_ID_BATTERY_STATUS:
            return self.battery_status()
        if mid == M.MAVLINK_MSG_ID_VFR_HUD:
            return self.vfr_hud()
        return None

    def _applied(self) -> np.ndarray:
        """The command the motors apply (sitl: the world's saturation; hil: clipped to [0, u_max])."""
        u = self.state.u
        return self.applied(u) if self.setup.mode == "sitl" else np.clip(u, 0.0, self.setup.u_max)

    def gps_raw_int(self, t: float):
        """GPS_RAW_INT: a 3D fix at the vehicle's position (home's geodetic conversion; the geoid taken as the
        ellipsoid), ground speed and course from its velocity; eph/epv are the feedback noise's standard
        deviation in cm (PX4: HDOP/VDOP x 100), h_acc/v_acc in mm, at least 1 (0 is not "perfect" to clients)."""
        x = self.state.x
        lat, lon, alt = self.setup.home.enu_to_geodetic(x[X_P])
        v = enu_to_ned(x[X_V])
        sh, sv = self.setup.pos_std
        return M.MAVLink_gps_raw_int_message(
            int(t * 1e6), M.GPS_FIX_TYPE_3D_FIX, _r(lat * 1e7), _r(lon * 1e7), _r(alt * 1e3),
            max(1, math.ceil(sh * 100)), max(1, math.ceil(sv * 100)), _r(math.hypot(v[0], v[1]) * 100),
            _r(math.degrees(math.atan2(v[1], v[0])) % 360.0 * 100) % 36000, GPS_SATELLITES,
            _r(alt * 1e3), max(1, math.ceil(sh * 1000)), max(1, math.ceil(sv * 1000)), 1, 0, 0)

    def battery_status(self):
        """BATTERY_STATUS of the synthetic pack (:mod:`.battery`): cell voltages, current, charge used, remaining."""
        b = self.battery
        state = next(s for lo, s in _CHARGE_STATES if b.remaining > lo)
        cells = [_r(b.cell_voltage * 1000)] * CELLS + [65535] * (10 - CELLS)  # UINT16_MAX: no such cell
        return M.MAVLink_battery_status_message(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767, cells, _r(b.current * 100),
            _r(b.consumed_ah * 1000), _r(b.consumed_ah * 3600 * 3.7 * CELLS / 100), _r(b.remaining * 100),
            b.time_remaining(), state)

    def vfr_hud(self):
        """VFR_HUD: ground speed as airspeed too (no airspeed sensor), heading, throttle (the applied
        thrust's share of full thrust, 0 disarmed), altitude AMSL, climb rate."""
        x, f = self.state.x, self.flight
        gs = math.hypot(x[3], x[4])
        hdg = math.degrees(yaw_enu_to_ned(quat_to_euler(x[X_Q])[2])) % 360.0
        armed = f.armed or self.setup.mode == "hil"
        throttle = 100.0 * float(np.mean(self._applied())) / self.setup.u_max if armed else 0.0
        alt = self.setup.home.alt + x[2]
        return M.MAVLink_vfr_hud_message(gs, gs, _r(hdg) % 360, _r(throttle), alt, x[5])

    def send_due(self, t: float) -> None:
        """Every stream whose interval has come round by time ``t``, on every link (the battery drains first)."""
        self.battery.step(t, self.state.u, self.setup.u_max, self.flight.armed or self.setup.mode == "hil")
        for mid, interval in self.intervals.items():
            if interval > 0 and t + 1e-9 >= self.next_due.get(mid, 0.0):
                msg = self.build(mid, t)
                if msg is not None:
                    self.out.send(msg)
                self.next_due[mid] = max(self.next_due.get(mid, 0.0) + interval, t)

    # ---------------------------------------------------------------- MAV_CMD_*_MESSAGE_INTERVAL
    def set_interval(self, mid: int, us: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL: ``us`` 0 the default, < 0 off, else us [us], at least one
        control period; the stream restarts now. Refused for a message not streamed here."""
        if not finite(us) or mid not in DEFAULT_INTERVALS:
            raise Refused(f"message interval: message {mid} not streamed here")
        self.intervals[mid] = (DEFAULT_INTERVALS[mid] if us == 0 else (0.0 if us < 0 else us * 1e-6))
        if 0 < self.intervals[mid] < self.setup.dt:
            self.intervals[mid] = self.setup.dt
        self.next_due[mid] = self.state.t

    def send_interval(self, mid: int, link: Link) -> None:
        """MAV_CMD_GET_MESSAGE_INTERVAL's answer, MESSAGE_INTERVAL: -1 off, 0 not streamed, else [us]."""
        iv = self.intervals.get(mid)
        us = -1 if iv == 0 else (0 if iv is None else int(round(iv * 1e6)))
        self.out.send(M.MAVLink_message_interval_message(mid, us), link)


def _r(v: float) -> int | float:
    """Rounded to an int (NaN and inf stay floats); Link.send clamps to the wire type's range
    (inf saturates, NaN becomes 0) when a value does not pack."""
    v = float(v)
    return int(round(v)) if math.isfinite(v) else v
