"""The mission protocol (mavlink.io "Mission Protocol") for the three mission types, as PX4's
``mavlink_mission.cpp``: MAV_MISSION_TYPE_MISSION (0), _FENCE (1) and _RALLY (2), each stored on
its own (an upload, download or clear of one never touches the others), every MISSION_ACK,
MISSION_COUNT, MISSION_REQUEST(_INT) and MISSION_ITEM(_INT) carrying the transfer's mission_type.

- Upload: MISSION_COUNT, then the vehicle asks for each item with MISSION_REQUEST_INT
  (MISSION_ITEM is accepted too), re-asks after 1 s of silence up to 5 times, then gives up
  with MISSION_ACK OPERATION_CANCELLED; the last item answers MISSION_ACK ACCEPTED and the list
  replaces the old one of its type (count 0: clears it). A refused item answers the refusal's
  MAV_MISSION_RESULT with a STATUSTEXT and ends the upload, the stored list unchanged:
  UNSUPPORTED (command), UNSUPPORTED_FRAME, INVALID_PARAM7 (an altitude above the fence's
  ceiling GF_MAX_VER_DIST or below home), INVALID (not finite, a position outside the fence),
  ERROR (as PX4: an item of another mission_type, a fence or rally item in a mission, a polygon
  of fewer than 3 vertices or whose vertices do not come together). Too many items (mission
  500, fence 64, rally 32, PX4's storage): NO_SPACE.
- Download: MISSION_REQUEST_LIST -> MISSION_COUNT, MISSION_REQUEST(_INT) -> the item as
  uploaded (``current`` set on the active mission item), both of the request's mission_type.
- MISSION_CLEAR_ALL of one type clears that list (MAV_MISSION_TYPE_ALL: the three); MISSION_SET_CURRENT
  (answered with MISSION_CURRENT; in AUTO.MISSION the vehicle flies to that item at once, as PX4),
  MISSION_ITEM_REACHED as items complete.

Mission items (:meth:`MissionService.mission_item`): NAV_WAYPOINT, NAV_TAKEOFF, NAV_LAND,
NAV_RETURN_TO_LAUNCH, NAV_LOITER_TIME/UNLIM, DO_CHANGE_SPEED, in the global frames (relative or
AMSL altitude); each positional one, take-off included, checked against the whole fence (PX4
accepts the upload and then fails its feasibility check, "Geofence violation for waypoint N":
the bridge refuses the upload instead). Fence and rally items: :mod:`.fence`; an accepted fence
replaces the flight logic's areas (the stored mission is checked again when it starts), rally
points become its return destinations.
"""

from __future__ import annotations

import math
import sys
from typing import Any

import numpy as np

from . import flight as fl
from . import mission_store
from tedhr_fmu.orchestrator.host.frames import yaw_ned_to_enu
from .fence import FENCE_CMDS, fence_areas, fence_item, rally_point
from .link import mavlink as M
from .parameters import ParamStore
from .ports import Clock, Sender, Setup, TelemetryPort
from .validation import AMSL_FRAMES, RELATIVE_FRAMES, Refused, finite

MISSION, FENCE, RALLY = M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY
TYPE_NAMES = {MISSION: "mission", FENCE: "fence", RALLY: "rally"}
MAX_ITEMS = 500
MAX_COUNT = {MISSION: MAX_ITEMS, FENCE: 64, RALLY: 32}
UPLOAD_TIMEOUT = 1.0   # [s wall] without the requested item before it is asked for again
UPLOAD_RETRIES = 5     # re-requests before the upload is cancelled


class _Row:
    """A stored row with the fields of the MISSION_ITEM_INT it came from (for the upload's checks)."""

    def __init__(self, mission_type: int, seq: int, row: tuple) -> None:
        (self.frame, self.command, self.param1, self.param2, self.param3, self.param4, self.x, self.y,
         self.z) = row
        self.seq, self.mission_type = seq, mission_type


class MissionService:
    """Mission, fence and rally upload/download/clear, mission set-current for the ``flight`` logic,
    answered on ``out``: items about ``setup.home`` checked against the flight logic's fence (built-in
    part from ``params``); MISSION_CURRENT from the ``telemetry`` at the sim time of ``clock``."""

    def __init__(self, out: Sender, setup: Setup, clock: Clock, flight: fl.FlightLogic, params: ParamStore,
                 telemetry: TelemetryPort) -> None:
        self.out, self.home, self.clock, self.flight = out, setup.home, clock, flight
        self.params, self.telemetry = params, telemetry
        self.upload: dict[str, Any] | None = None              # the upload in progress
        self.stored: dict[int, list] = {MISSION: [], FENCE: [], RALLY: []}  # accepted items as uploaded
        # kept across restarts beside the parameter file (mission_store.py), as PX4's dataman
        path = mission_store.store_path(params.path)
        self.writer = mission_store.MissionWriter(path) if path is not None else None
        for problem in self._restore(path):  # a kept list that no longer passes: said at start, dropped
            print(f"tedhr bridge: {problem}", file=sys.stderr, flush=True)

    def close(self) -> None:
        """Wait until the kept lists are on disk."""
        if self.writer is not None:
            self.writer.flush()

    @property
    def raw(self) -> list:
        """The accepted mission items as uploaded (frame, command, p1-p4, x, y [degE7], z)."""
        return self.stored[MISSION]

    def _ack(self, m, result: int, link, mission_type: int) -> None:
        self.out.send(M.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(), result, mission_type),
                      link)

    def _restore(self, path) -> list[str]:
        """The lists a previous bridge kept at ``path``, replayed through the upload's checks (fence and
        rally first: the mission is checked against them); what is refused, in words."""
        try:
            saved = mission_store.load(path)
        except mission_store.MissionFileError as e:
            return [str(e)]
        problems = []
        for mt in (FENCE, RALLY, MISSION):
            rows = saved.get(mt, [])
            if not rows:
                continue
            try:
                items = [self.parse_item(mt, _Row(mt, seq, row), row[6] * 1e-7, row[7] * 1e-7)
                         for seq, row in enumerate(rows)]
                parsed = fence_areas(self.home, rows) if mt == FENCE else items
            except Refused as e:
                problems.append(f"the stored {TYPE_NAMES[mt]} is refused ({e}); starting without it")
                continue
            self._store(mt, rows, parsed, keep=False)
        return problems

    def _store(self, mission_type: int, raw: list, parsed, keep: bool = True) -> None:
        """Replace the list of ``mission_type`` (raw for download, parsed for the flight logic); ``keep``:
        and write the lists for the next start."""
        f = self.flight
        self.stored[mission_type] = raw
        if keep and self.writer is not None:
            self.writer.save(self.stored)
        if mission_type == MISSION:
            f.set_mission(parsed)
        elif mission_type == FENCE:
            f.fence.areas = parsed
            problem = f.mission_fence_problem()
            if problem is not None:  # PX4 checks the mission again: it would not fly now
                self.out.statustext(M.MAV_SEVERITY_WARNING, f"mission {problem}"[:50])
        else:
            f.rally = parsed

    # ---------------------------------------------------------------- upload
    def on_count(self, link, m, wall) -> None:
        mt = getattr(m, "mission_type", MISSION)
        if mt not in TYPE_NAMES:
            self._ack(m, M.MAV_MISSION_UNSUPPORTED, link, mt)
            return
        if m.count == 0:
            self._store(mt, [], [])
            self._ack(m, M.MAV_MISSION_ACCEPTED, link, mt)
            return
        if m.count > MAX_COUNT[mt]:
            self._ack(m, M.MAV_MISSION_NO_SPACE, link, mt)
            return
        self.upload = {"link": link, "sys": m.get_srcSystem(), "comp": m.get_srcComponent(), "count": m.count,
                       "type": mt, "items": [], "raw": [], "wall": wall, "retries": 0, "int": True}
        self.request_item(self.upload)

    def request_item(self, up) -> None:
        """Ask the uploader for the next item (MISSION_REQUEST_INT)."""
        seq = len(up["items"])
        if up["int"]:
            msg = M.MAVLink_mission_request_int_message(up["sys"], up["comp"], seq, up["type"])
        else:
            msg = M.MAVLink_mission_request_message(up["sys"], up["comp"], seq, up["type"])
        self.out.send(msg, up["link"])

    def _end_upload(self, up, result: int, text: str | None = None) -> None:
        self.upload = None
        if text is not None:
            self.out.statustext(M.MAV_SEVERITY_WARNING, text[:50], up["link"])
        self.out.send(M.MAVLink_mission_ack_message(up["sys"], up["comp"], result, up["type"]), up["link"])

    def on_item(self, link, m, wall) -> None:
        up = self.upload
        if up is None or link is not up["link"] or m.get_srcSystem() != up["sys"]:
            return
        if getattr(m, "mission_type", MISSION) != up["type"]:  # PX4: "Unexpected mission type", ERROR
            self._end_upload(up, M.MAV_MISSION_ERROR, f"{TYPE_NAMES[up['type']]} upload: item of mission_type "
                                                      f"{m.mission_type}")
            return
        if m.seq != len(up["items"]):
            self.request_item(up)
            return
        is_int = m.get_type() == "MISSION_ITEM_INT"
        lat = m.x * 1e-7 if is_int else m.x
        lon = m.y * 1e-7 if is_int else m.y
        try:
            item = self.parse_item(up["type"], m, lat, lon)
        except Refused as e:
            default = M.MAV_MISSION_UNSUPPORTED if "command" in str(e) else M.MAV_MISSION_INVALID
            self._end_upload(up, default if e.code is None else e.code, str(e))
            return
        up["items"].append(item)
        up["raw"].append((m.frame, m.command, m.param1, m.param2, m.param3, m.param4,
                          int(round(lat * 1e7)) if finite(lat) else 0, int(round(lon * 1e7)) if finite(lon) else 0,
                          m.z))
        up["wall"], up["retries"] = wall, 0
        if len(up["items"]) < up["count"]:
            self.request_item(up)
            return
        try:
            parsed = fence_areas(self.home, up["raw"]) if up["type"] == FENCE else up["items"]
        except Refused as e:
            self._end_upload(up, M.MAV_MISSION_ERROR if e.code is None else e.code, str(e))
            return
        self._store(up["type"], up["raw"], parsed)
        self._end_upload(up, M.MAV_MISSION_ACCEPTED)
        self.out.statustext(M.MAV_SEVERITY_INFO, f"{TYPE_NAMES[up['type']]} accepted: {len(up['items'])} items", link)

    def parse_item(self, mission_type: int, m, lat: float, lon: float):
        """One uploaded item: a flight MissionItem, a checked fence item (its raw row is parsed with the
        others at the end) or a rally point (ENU); Refused when it is not one of its type."""
        if mission_type == FENCE:
            fence_item(self.home, m.frame, m.command, m.param1, lat, lon, m.seq)
            return m.command
        if mission_type == RALLY:
            p = rally_point(self.home, m.frame, m.command, lat, lon, m.z, m.seq)
            self.flight.fence.check(p, f"rally item {m.seq}:")
            return p
        if m.command in FENCE_CMDS or m.command == M.MAV_CMD_NAV_RALLY_POINT:  # PX4: check_failed, ERROR
            raise Refused(f"item {m.seq}: command {m.command} is a fence or rally item",
                          M.MAV_MISSION_ERROR)
        if not (finite(lat) and finite(lon)):
            raise Refused(f"item {m.seq}: latitude/longitude not finite")
        try:
            return self.mission_item(m.command, m.frame, m.param1, m.param2, m.param4, lat, lon, m.z,
                                     has_xy=(m.x != 0 or m.y != 0), seq=m.seq)
        except Refused as e:
            raise Refused(f"item {m.seq}: {e}", e.code) from None

    def retry_upload(self, wall: float) -> None:
        """An upload silent for UPLOAD_TIMEOUT: ask again, or after UPLOAD_RETRIES cancel it."""
        up = self.upload
        if up is not None and wall - up["wall"] > UPLOAD_TIMEOUT:
            if up["retries"] >= UPLOAD_RETRIES:
                self._end_upload(up, M.MAV_MISSION_OPERATION_CANCELLED, f"{TYPE_NAMES[up['type']]} upload timed out")
            else:
                up["retries"] += 1
                up["wall"] = wall
                self.request_item(up)

    def mission_item(self, cmd, frame, p1, p2, p4, lat, lon, z, has_xy: bool, seq: int = 1) -> fl.MissionItem:
        """The flight item of one MISSION_ITEM(_INT) (lat/lon in degrees); Refused when it is not one."""
        h, fence = self.home, self.flight.fence
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:  # no position: any frame (QGC and MAVSDK send MAV_FRAME_MISSION)
            if not finite(p1) or int(p1) not in (0, 1, 2, 3):
                raise Refused(f"change speed: speed type {p1!r}; 0-1 horizontal, 2-3 vertical", M.MAV_MISSION_INVALID_PARAM1)
            if not finite(p2):
                raise Refused("change speed: speed not finite", M.MAV_MISSION_INVALID_PARAM2)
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
            raise Refused(f"frame {frame} not supported", M.MAV_MISSION_UNSUPPORTED_FRAME)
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
                raise Refused(f"takeoff alt {alt:.3g} m below 0.2 m", M.MAV_MISSION_INVALID_PARAM7)
            fence.check(np.array([np.nan, np.nan, alt]), "takeoff")  # the ceiling; its x/y at execution
            item = fl.MissionItem("takeoff", np.array([np.nan, np.nan, alt]), yaw)
        elif cmd == M.MAV_CMD_NAV_LAND:
            item = fl.MissionItem("land", np.array([p[0], p[1], np.nan]))
            fence.check(item.p, "land point")
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            item = fl.MissionItem("rtl")
        elif cmd == M.MAV_CMD_NAV_LOITER_TIME:
            item = fl.MissionItem("loiter", p, yaw, max(float(p1), 0.0) if finite(p1) else 0.0)
        elif cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
            item = fl.MissionItem("loiter", p, yaw, math.inf)
        else:
            raise Refused(f"command {cmd} not supported", M.MAV_MISSION_UNSUPPORTED)
        if cmd in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_LOITER_UNLIM):
            fence.check(p, "waypoint")
            if np.isfinite(p[2]) and p[2] < 0.2:
                raise Refused(f"waypoint alt {p[2]:.3g} m below 0.2 m", M.MAV_MISSION_INVALID_PARAM7)
        return item

    # ---------------------------------------------------------------- download, clear, current
    def on_request_list(self, link, m, wall) -> None:
        mt = getattr(m, "mission_type", MISSION)
        count = len(self.stored[mt]) if mt in self.stored else 0
        self.out.send(M.MAVLink_mission_count_message(m.get_srcSystem(), m.get_srcComponent(), count, mt), link)

    def on_request(self, link, m, wall) -> None:
        mt = getattr(m, "mission_type", MISSION)
        items = self.stored.get(mt, [])
        if not (0 <= m.seq < len(items)):
            self._ack(m, M.MAV_MISSION_INVALID_SEQUENCE, link, mt)
            return
        fr, cmd, p1, p2, p3, p4, x, y, z = items[m.seq]
        cur = 1 if mt == MISSION and m.seq == self.flight.mission_seq else 0
        if m.get_type() == "MISSION_REQUEST_INT":
            msg = M.MAVLink_mission_item_int_message(m.get_srcSystem(), m.get_srcComponent(), m.seq, fr, cmd, cur, 1,
                                                     p1, p2, p3, p4, x, y, z, mt)
        else:
            msg = M.MAVLink_mission_item_message(m.get_srcSystem(), m.get_srcComponent(), m.seq, fr, cmd, cur, 1,
                                                 p1, p2, p3, p4, x * 1e-7, y * 1e-7, z, mt)
        self.out.send(msg, link)

    def on_clear(self, link, m, wall) -> None:
        mt = getattr(m, "mission_type", MISSION)
        if mt == M.MAV_MISSION_TYPE_ALL:
            for t in TYPE_NAMES:
                self._store(t, [], [])
        elif mt in TYPE_NAMES:
            self._store(mt, [], [])
        else:
            self._ack(m, M.MAV_MISSION_UNSUPPORTED, link, mt)
            return
        self._ack(m, M.MAV_MISSION_ACCEPTED, link, mt)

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
