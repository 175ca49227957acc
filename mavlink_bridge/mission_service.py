"""The mission protocol (mavlink.io "Mission Protocol"), MAV_MISSION_TYPE_MISSION only.

- Upload: MISSION_COUNT, then the vehicle asks for each item with MISSION_REQUEST_INT
  (MISSION_ITEM is accepted too), re-asks after 1 s of silence up to 5 times, then gives up
  with MISSION_ACK OPERATION_CANCELLED; the last item answers MISSION_ACK ACCEPTED and the
  mission replaces the old one. An item that does not make a flight item answers MISSION_ACK
  UNSUPPORTED (command) or INVALID (anything else), with a STATUSTEXT, and ends the upload.
  More than 500 items: NO_SPACE. A fence or rally upload: UNSUPPORTED (their download: count 0).
- Download: MISSION_REQUEST_LIST -> MISSION_COUNT, MISSION_REQUEST(_INT) -> the item as
  uploaded (``current`` set on the active one).
- MISSION_CLEAR_ALL, MISSION_SET_CURRENT (answered with MISSION_CURRENT; in AUTO.MISSION the
  vehicle flies to that item at once, as PX4), MISSION_ITEM_REACHED as items complete.

Items (:meth:`MissionService.mission_item`): NAV_WAYPOINT, NAV_TAKEOFF, NAV_LAND,
NAV_RETURN_TO_LAUNCH, NAV_LOITER_TIME/UNLIM, DO_CHANGE_SPEED, in the global frames (relative or
AMSL altitude); positional items are checked against the geofence.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from . import flight as fl
from tedhr_fmu.orchestrator.host.frames import yaw_ned_to_enu
from .link import mavlink as M
from .parameters import ParamStore
from .ports import Clock, Sender, Setup, TelemetryPort
from .validation import AMSL_FRAMES, RELATIVE_FRAMES, Refused, check_geofence, finite

MAX_ITEMS = 500
UPLOAD_TIMEOUT = 1.0   # [s wall] without the requested item before it is asked for again
UPLOAD_RETRIES = 5     # re-requests before the upload is cancelled


class MissionService:
    """Mission upload/download/clear/set-current for the ``flight`` logic, answered on ``out``: items
    about ``setup.home`` checked against the geofence of ``params``; MISSION_CURRENT from the
    ``telemetry`` at the sim time of ``clock``."""

    def __init__(self, out: Sender, setup: Setup, clock: Clock, flight: fl.FlightLogic, params: ParamStore,
                 telemetry: TelemetryPort) -> None:
        self.out, self.home, self.clock, self.flight = out, setup.home, clock, flight
        self.params, self.telemetry = params, telemetry
        self.upload: dict[str, Any] | None = None   # the upload in progress
        self.raw: list = []                         # the accepted items as uploaded, for download

    def _ack(self, m, result: int, link) -> None:
        self.out.send(M.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(), result), link)

    # ---------------------------------------------------------------- upload
    def on_count(self, link, m, wall) -> None:
        out = self.out
        if getattr(m, "mission_type", 0) != M.MAV_MISSION_TYPE_MISSION:
            out.send(M.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(),
                                                   M.MAV_MISSION_UNSUPPORTED, m.mission_type), link)
            return
        if m.count == 0:
            self.flight.set_mission([])
            self.raw = []
            self._ack(m, M.MAV_MISSION_ACCEPTED, link)
            return
        if m.count > MAX_ITEMS:
            self._ack(m, M.MAV_MISSION_NO_SPACE, link)
            return
        self.upload = {"link": link, "sys": m.get_srcSystem(), "comp": m.get_srcComponent(), "count": m.count,
                       "items": [], "raw": [], "wall": wall, "retries": 0, "int": True}
        self.request_item(self.upload)

    def request_item(self, up) -> None:
        """Ask the uploader for the next item (MISSION_REQUEST_INT)."""
        seq = len(up["items"])
        if up["int"]:
            msg = M.MAVLink_mission_request_int_message(up["sys"], up["comp"], seq)
        else:
            msg = M.MAVLink_mission_request_message(up["sys"], up["comp"], seq)
        self.out.send(msg, up["link"])

    def on_item(self, link, m, wall) -> None:
        out, up = self.out, self.upload
        if up is None or link is not up["link"] or m.get_srcSystem() != up["sys"]:
            return
        if m.seq != len(up["items"]):
            self.request_item(up)
            return
        is_int = m.get_type() == "MISSION_ITEM_INT"
        lat = m.x * 1e-7 if is_int else m.x
        lon = m.y * 1e-7 if is_int else m.y
        try:
            if not (finite(lat) and finite(lon)):
                raise Refused("latitude/longitude not finite")
            item = self.mission_item(m.command, m.frame, m.param1, m.param2, m.param4, lat, lon, m.z,
                                     has_xy=(m.x != 0 or m.y != 0), seq=m.seq)
        except Refused as e:
            out.statustext(M.MAV_SEVERITY_WARNING, f"mission item {m.seq}: {e}"[:50], link)
            code = M.MAV_MISSION_UNSUPPORTED if "command" in str(e) else M.MAV_MISSION_INVALID
            out.send(M.MAVLink_mission_ack_message(up["sys"], up["comp"], code), link)
            self.upload = None
            return
        up["items"].append(item)
        up["raw"].append((m.frame, m.command, m.param1, m.param2, m.param3, m.param4,
                          int(round(lat * 1e7)), int(round(lon * 1e7)), m.z))
        up["wall"], up["retries"] = wall, 0
        if len(up["items"]) < up["count"]:
            self.request_item(up)
            return
        self.flight.set_mission(up["items"])
        self.raw = up["raw"]
        self.upload = None
        out.send(M.MAVLink_mission_ack_message(up["sys"], up["comp"], M.MAV_MISSION_ACCEPTED), link)
        out.statustext(M.MAV_SEVERITY_INFO, f"mission accepted: {len(up['items'])} items", link)

    def retry_upload(self, wall: float) -> None:
        """An upload silent for UPLOAD_TIMEOUT: ask again, or after UPLOAD_RETRIES cancel it."""
        up, out = self.upload, self.out
        if up is not None and wall - up["wall"] > UPLOAD_TIMEOUT:
            if up["retries"] >= UPLOAD_RETRIES:
                out.statustext(M.MAV_SEVERITY_WARNING, "mission upload timed out", up["link"])
                out.send(M.MAVLink_mission_ack_message(up["sys"], up["comp"], M.MAV_MISSION_OPERATION_CANCELLED),
                         up["link"])
                self.upload = None
            else:
                up["retries"] += 1
                up["wall"] = wall
                self.request_item(up)

    def mission_item(self, cmd, frame, p1, p2, p4, lat, lon, z, has_xy: bool, seq: int = 1) -> fl.MissionItem:
        """The flight item of one MISSION_ITEM(_INT) (lat/lon in degrees); Refused when it is not one."""
        h = self.home
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:  # no position: any frame (QGC and MAVSDK send MAV_FRAME_MISSION)
            if not finite(p1) or int(p1) not in (0, 1, 2, 3):
                raise Refused(f"change speed: speed type {p1!r}; 0-1 horizontal, 2-3 vertical")
            if not finite(p2):
                raise Refused("change speed: speed not finite")
            # PX4: -1 (any negative) is "no change"; a speed above the parameter is capped by it
            return fl.MissionItem("speed", speed=float(p2) if p2 > 0 else math.nan, vertical=int(p1) >= 2)
        if cmd in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LOITER_TIME,
                   M.MAV_CMD_NAV_LOITER_UNLIM) and not finite(z):
            raise Refused("altitude not finite")
        if frame in RELATIVE_FRAMES:
            alt = z
        elif frame in AMSL_FRAMES:
            alt = z - h.alt
        elif frame == M.MAV_FRAME_MISSION and cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            alt = math.nan
        else:
            raise Refused(f"frame {frame} not supported")
        p = np.full(3, np.nan)
        if has_xy and finite(lat) and finite(lon):
            p[:2] = h.geodetic_to_enu(lat, lon, h.alt)[:2]
        if finite(alt):
            p[2] = alt
        yaw = yaw_ned_to_enu(math.radians(p4)) if finite(p4) else math.nan
        if seq == 0 and cmd == M.MAV_CMD_NAV_WAYPOINT and np.all(np.isfinite(p)) \
                and np.hypot(p[0], p[1]) <= 1.0 and p[2] < 0.2:
            # QGC WPL 110 files (MAVProxy's `wp save`, Mission Planner) carry home as row 0, and
            # MAVProxy uploads it as item 0. PX4 keeps no special home item: it is a waypoint where
            # the vehicle stands, reached at once. Here too: kept (download returns it), not flown.
            return fl.MissionItem("home", p, yaw)
        if cmd == M.MAV_CMD_NAV_WAYPOINT:
            item = fl.MissionItem("waypoint", p, yaw, max(float(p1), 0.0) if finite(p1) else 0.0,
                                  float(p2) if finite(p2) and p2 > 0 else 0.3)
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            if not (finite(alt) and alt >= 0.2):
                raise Refused("takeoff altitude below 0.2 m")
            item = fl.MissionItem("takeoff", np.array([np.nan, np.nan, alt]), yaw)
        elif cmd == M.MAV_CMD_NAV_LAND:
            item = fl.MissionItem("land", np.array([p[0], p[1], np.nan]))
            if np.all(np.isfinite(p[:2])):
                check_geofence(self.params, np.array([p[0], p[1], 1.0]))
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            item = fl.MissionItem("rtl")
        elif cmd == M.MAV_CMD_NAV_LOITER_TIME:
            item = fl.MissionItem("loiter", p, yaw, max(float(p1), 0.0) if finite(p1) else 0.0)
        elif cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
            item = fl.MissionItem("loiter", p, yaw, math.inf)
        else:
            raise Refused(f"command {cmd} not supported")
        if cmd in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_LOITER_UNLIM):
            chk = np.where(np.isfinite(p), p, [0.0, 0.0, 1.0])
            check_geofence(self.params, chk)
            if np.isfinite(p[2]) and p[2] < 0.2:
                raise Refused("waypoint below 0.2 m")
        return item

    # ---------------------------------------------------------------- download, clear, current
    def on_request_list(self, link, m, wall) -> None:
        out = self.out
        if getattr(m, "mission_type", 0) != M.MAV_MISSION_TYPE_MISSION:
            out.send(M.MAVLink_mission_count_message(m.get_srcSystem(), m.get_srcComponent(), 0, m.mission_type),
                     link)
            return
        out.send(M.MAVLink_mission_count_message(m.get_srcSystem(), m.get_srcComponent(), len(self.raw)), link)

    def on_request(self, link, m, wall) -> None:
        if not (0 <= m.seq < len(self.raw)):
            self._ack(m, M.MAV_MISSION_INVALID_SEQUENCE, link)
            return
        fr, cmd, p1, p2, p3, p4, x, y, z = self.raw[m.seq]
        cur = 1 if m.seq == self.flight.mission_seq else 0
        if m.get_type() == "MISSION_REQUEST_INT":
            msg = M.MAVLink_mission_item_int_message(m.get_srcSystem(), m.get_srcComponent(), m.seq, fr, cmd, cur, 1,
                                                     p1, p2, p3, p4, x, y, z)
        else:
            msg = M.MAVLink_mission_item_message(m.get_srcSystem(), m.get_srcComponent(), m.seq, fr, cmd, cur, 1,
                                                 p1, p2, p3, p4, x * 1e-7, y * 1e-7, z)
        self.out.send(msg, link)

    def on_clear(self, link, m, wall) -> None:
        self.flight.set_mission([])
        self.raw = []
        self._ack(m, M.MAV_MISSION_ACCEPTED, link)

    def on_set_current(self, link, m, wall) -> None:
        f, t = self.flight, self.clock()
        if 0 <= m.seq < len(f.mission):
            f.mission_seq = m.seq
            if f.mode == (fl.MAIN_AUTO, fl.SUB_MISSION) and f.armed:
                f.start_mission(t, m.seq)
        self.out.send(self.telemetry.build(M.MAVLINK_MSG_ID_MISSION_CURRENT, t), link)

    def report_reached(self) -> None:
        """MISSION_ITEM_REACHED on every link for each item the flight logic completed."""
        f = self.flight
        for seq in f.reached:
            self.out.send(M.MAVLink_mission_item_reached_message(seq))
        f.reached.clear()
