"""The command protocol (mavlink.io "Command Protocol"): COMMAND_LONG and COMMAND_INT.

Each command is answered with one COMMAND_ACK: ACCEPTED, DENIED (a STATUSTEXT says why: the
flight logic refused, a parameter is not finite or not an integer where one is needed, a
target outside the geofence) or UNSUPPORTED. As PX4:

- MAV_CMD_COMPONENT_ARM_DISARM: param1 1 arm, 0 disarm; param2 21196 forces a disarm in the air.
- MAV_CMD_NAV_TAKEOFF: altitude param7 AMSL for COMMAND_LONG, per frame for COMMAND_INT;
  NaN -> MIS_TAKEOFF_ALT (what MAVSDK sends); an altitude outside [0.2, GF_MAX_VER_DIST] above home
  (inf, 3.4e38, above the fence ceiling, below home) is refused with its reason.
- MAV_CMD_NAV_LAND (optionally at lat/lon), MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_CMD_DO_REPOSITION
  (lat/lon/alt, NaN/0 keep the current target), MAV_CMD_DO_SET_MODE (PX4 custom modes only),
  MAV_CMD_MISSION_START (param1 the first item).
- DO_REPOSITION's param1 > 0: the ground speed of that reposition only (PX4's navigator); -1 the leg speed.
- Yaw (param4 of NAV_TAKEOFF and DO_REPOSITION) in radians, as PX4 reads it and MAVSDK sends it
  (the MAVLink spec says degrees); NaN keeps the heading.
- MAV_CMD_DO_CHANGE_SPEED: param1 speed type (0/1 horizontal, 2/3 vertical), param2 the speed
  [m/s] of the legs that follow (<= 0: back to the default, as PX4's navigator), param3 (throttle)
  ignored (:mod:`.flight_legs`).
- MAV_CMD_SET/GET_MESSAGE_INTERVAL (:mod:`.telemetry_service`), MAV_CMD_REQUEST_MESSAGE (any
  message the telemetry builds, PARAM_VALUE by index) and MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
  acked first, then the message, as PX4 does.

COMMAND_LONG carries lat/lon as degrees in param5/6, COMMAND_INT as degE7 integers in x/y with
a frame; both are handed to :meth:`CommandService.execute` as seven values plus the frame
(None for COMMAND_LONG). In hil the scenario flies the vehicle: flight commands are refused.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from . import flight as fl
from tedhr_fmu.orchestrator.host.frames import yaw_ned_to_enu
from .link import mavlink as M
from .parameters import ParamStore
from .ports import Clock, Sender, Setup, TelemetryPort
from .validation import AMSL_FRAMES, RELATIVE_FRAMES, Refused, check_geofence, finite

FLIGHT_COMMANDS = (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND, M.MAV_CMD_DO_SET_MODE,
                   M.MAV_CMD_MISSION_START, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_DO_REPOSITION,
                   M.MAV_CMD_DO_CHANGE_SPEED)
"""Commands that move the vehicle: refused in hil, where the scenario flies it."""


class _AlreadyAcked(Exception):
    """The command's COMMAND_ACK went out already (before the message it asked for)."""


def accepted(ok_reason: tuple[bool, str]) -> int:
    """MAV_RESULT_ACCEPTED for a flight-logic ``(True, _)``; Refused with the reason otherwise."""
    ok, reason = ok_reason
    if not ok:
        raise Refused(reason)
    return M.MAV_RESULT_ACCEPTED


class CommandService:
    """COMMAND_LONG / COMMAND_INT, answered on ``out``: commands to the ``flight`` logic at the sim
    time of ``clock``, parameters read from ``params`` (PARAM_VALUE messages from ``param_value(i)``),
    message intervals and requests served by the ``telemetry``."""

    def __init__(self, out: Sender, setup: Setup, clock: Clock, flight: fl.FlightLogic, params: ParamStore,
                 telemetry: TelemetryPort, param_value: Callable[[int], object]) -> None:
        self.out, self.setup, self.clock, self.flight = out, setup, clock, flight
        self.params, self.telemetry, self.param_value = params, telemetry, param_value

    def on_command_long(self, link, m, wall) -> None:
        p = [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7]
        self.command(link, m, m.command, p, None, wall)

    def on_command_int(self, link, m, wall) -> None:
        p = [m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z]
        self.command(link, m, m.command, p, m.frame, wall)

    def command(self, link, m, cmd: int, p: list, frame: int | None, wall: float) -> None:
        """Execute ``cmd`` and send its COMMAND_ACK (DENIED with a STATUSTEXT when refused)."""
        out = self.out
        try:
            result = self.execute(link, m, cmd, p, frame, wall)
        except Refused as e:
            out.statustext(M.MAV_SEVERITY_WARNING, str(e)[:50], link)
            result = M.MAV_RESULT_DENIED
        except (ValueError, OverflowError) as e:  # a NaN or huge param where an integer is needed
            out.statustext(M.MAV_SEVERITY_WARNING, f"command {cmd}: bad parameter ({e})"[:50], link)
            result = M.MAV_RESULT_DENIED
        except _AlreadyAcked:
            return
        out.ack(link, m, cmd, result)

    def execute(self, link, m, cmd: int, p: list, frame: int | None, wall: float) -> int:
        """The MAV_RESULT of ``cmd`` with params ``p`` (frame None: COMMAND_LONG); Refused when denied."""
        f, t, home, params, out = self.flight, self.clock(), self.setup.home, self.params, self.out
        if self.setup.mode == "hil" and cmd in FLIGHT_COMMANDS:
            raise Refused("hil mode: the scenario flies the vehicle")
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                return accepted(f.arm(t))
            if p[0] == 0.0:
                return accepted(f.disarm(t, force=(p[1] == fl.FORCE_DISARM_MAGIC)))
            raise Refused(f"arm/disarm: param1 {p[0]!r} is neither 1 nor 0")
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            alt = self.altitude(p[6], frame)
            if alt is None:  # NaN: PX4's default
                alt = params["MIS_TAKEOFF_ALT"]
            if not 0.2 <= alt <= params["GF_MAX_VER_DIST"]:  # inf, 3.4e38, above the ceiling, below home
                raise Refused(f"Takeoff denied: {alt:.3g} m not in [0.2, {params['GF_MAX_VER_DIST']:g}] m")
            yaw = yaw_ned_to_enu(p[3]) if finite(p[3]) else math.nan  # radians, as PX4
            return accepted(f.takeoff(t, alt, yaw))
        if cmd == M.MAV_CMD_NAV_LAND:
            xy = None
            if frame is not None and (p[4] != 0 or p[5] != 0):
                xy = home.geodetic_to_enu(p[4] * 1e-7, p[5] * 1e-7, home.alt)[:2]
            elif frame is None and finite(p[4]) and finite(p[5]) and (p[4] != 0 or p[5] != 0):
                xy = home.geodetic_to_enu(p[4], p[5], home.alt)[:2]
            if xy is not None:
                check_geofence(params, np.array([xy[0], xy[1], 1.0]))
            return accepted(f.land(t, xy))
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return accepted(f.rtl(t))
        if cmd == M.MAV_CMD_DO_SET_MODE:
            if not (int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                raise Refused("set mode: only PX4 custom modes (base mode bit 1)")
            if not (finite(p[1]) and finite(p[2])):
                raise Refused("set mode: main/sub mode not finite")
            return accepted(f.set_mode(t, wall, (int(p[1]), int(p[2]) if int(p[1]) == fl.MAIN_AUTO else 0)))
        if cmd == M.MAV_CMD_MISSION_START:
            seq = int(p[0]) if finite(p[0]) and 0 <= p[0] < max(len(f.mission), 1) else f.mission_seq
            return accepted(f.start_mission(t, seq))
        if cmd == M.MAV_CMD_DO_REPOSITION:
            if frame is not None:
                lat, lon = p[4] * 1e-7, p[5] * 1e-7
                valid_xy = p[4] != 0 or p[5] != 0
            else:
                lat, lon = p[4], p[5]
                valid_xy = finite(lat) and finite(lon)
            cur = f.ref.position(t)[0]
            target = cur.copy()
            if valid_xy:
                target[:2] = home.geodetic_to_enu(lat, lon, home.alt)[:2]
            alt = self.altitude(p[6], frame)
            if alt is not None:
                target[2] = alt
            check_geofence(params, target)
            yaw = yaw_ned_to_enu(p[3]) if finite(p[3]) else math.nan  # radians, as PX4 (the spec: degrees)
            return accepted(f.goto(t, target, yaw, p[0] if finite(p[0]) else math.nan))  # param1: ground speed
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            if not (finite(p[0]) and int(p[0]) in (0, 1, 2, 3)):
                raise Refused(f"change speed: speed type {p[0]!r}; 0-1 horizontal, 2-3 vertical")
            return accepted(f.change_speed(p[1], vertical=int(p[0]) >= 2, t=t))
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.telemetry.set_interval(int(p[0]), p[1])
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            self.telemetry.send_interval(int(p[0]), link)
            return M.MAV_RESULT_ACCEPTED
        if cmd in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            mid = M.MAVLINK_MSG_ID_AUTOPILOT_VERSION if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES else int(p[0])
            if mid == M.MAVLINK_MSG_ID_PARAM_VALUE and finite(p[1]) and 0 <= p[1] < len(params.defs):
                out.send(self.param_value(int(p[1])), link)
                return M.MAV_RESULT_ACCEPTED
            msg = self.telemetry.build(mid, t)
            if msg is None:
                raise Refused(f"request message: {mid} not available")
            out.ack(link, m, cmd, M.MAV_RESULT_ACCEPTED)  # ack first, then the message (as PX4)
            out.send(msg, link)
            raise _AlreadyAcked()
        return M.MAV_RESULT_UNSUPPORTED

    def altitude(self, value: float, frame: int | None) -> float | None:
        """Altitude above home [m] of a command's altitude field; None when not given (NaN; an
        infinite one is returned, for the caller to refuse). COMMAND_LONG (frame None) altitudes are
        AMSL, as PX4's."""
        if math.isnan(value):
            return None
        if frame is None or frame in AMSL_FRAMES:
            return float(value) - self.setup.home.alt
        if frame in RELATIVE_FRAMES:
            return float(value)
        raise Refused(f"frame {frame} not supported for altitudes")
