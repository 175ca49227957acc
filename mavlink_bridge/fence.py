"""The geofence and the rally points: what MAV_MISSION_TYPE_FENCE and _RALLY items mean, and the checks.

As PX4's navigator (``geofence.cpp``, ``mavlink_mission.cpp``):

- The built-in fence: at most ``GF_MAX_HOR_DIST`` from home, at most ``GF_MAX_VER_DIST`` above it
  (the ceiling of every fence: PX4's polygons and circles carry no altitude of their own).
- Uploaded areas: polygons (MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION, one item per
  vertex, each carrying the vertex count in param1) and circles (MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION /
  _EXCLUSION, param1 the radius [m]), in the global frames (altitude ignored). A point is inside
  when it is in at least one inclusion area (or there is none) and in no exclusion area.
  MAV_CMD_NAV_FENCE_RETURN_POINT is kept (download returns it) and not used, as PX4 on a multicopter.
- Rally points: MAV_CMD_NAV_RALLY_POINT in a global frame (relative or AMSL altitude).

A refusal is a :class:`~.validation.Refused` carrying the MAV_MISSION_RESULT an upload answers
with: ``MAV_MISSION_INVALID_PARAM7`` for an altitude (above the ceiling, below home, not finite),
``MAV_MISSION_INVALID`` for a position outside the fence, ``MAV_MISSION_ERROR`` for a fence that
does not make areas (PX4: fewer than 3 vertices), ``UNSUPPORTED`` / ``UNSUPPORTED_FRAME`` as PX4.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tedhr_fmu.orchestrator.host.frames import Home

from .link import mavlink as M
from .parameters import ParamStore
from .validation import AMSL_FRAMES, RELATIVE_FRAMES, Refused, finite

GLOBAL_FRAMES = RELATIVE_FRAMES + AMSL_FRAMES
POLYGON_CMDS = {M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: True, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: False}
CIRCLE_CMDS = {M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: True, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: False}
FENCE_CMDS = set(POLYGON_CMDS) | set(CIRCLE_CMDS) | {M.MAV_CMD_NAV_FENCE_RETURN_POINT}
MAX_VERTICES = 64
PREDICT_FACTOR = 1.5
"""The predicted braking distance (GF_PREDICT) is lengthened by this factor: the vehicle stops inside."""


@dataclass(frozen=True)
class Area:
    """One uploaded area in ENU about home: a polygon (``xy`` its vertices, (n, 2)) or a circle
    (``xy`` its centre, (1, 2), and ``radius`` [m])."""

    inclusion: bool
    xy: np.ndarray
    radius: float = math.nan

    @property
    def circle(self) -> bool:
        return math.isfinite(self.radius)

    def depth(self, q: np.ndarray) -> float:
        """Signed horizontal distance of ``q`` (2,) to the boundary [m]: > 0 inside, < 0 outside."""
        if self.circle:
            return float(self.radius - np.hypot(*(q - self.xy[0])))
        a, b = self.xy, np.roll(self.xy, -1, axis=0)
        ab = b - a
        s = np.clip(np.einsum("ij,ij->i", q - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0.0, 1.0)
        dist = float(np.min(np.hypot(*(a + s[:, None] * ab - q).T)))
        crosses = (a[:, 1] > q[1]) != (b[:, 1] > q[1])
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = a[:, 0] + (q[1] - a[:, 1]) * ab[:, 0] / ab[:, 1]
        inside = bool(np.count_nonzero(crosses & (q[0] < x_at)) % 2)
        return dist if inside else -dist

    def name(self, i: int) -> str:
        return f"{'inclusion' if self.inclusion else 'exclusion'} {'circle' if self.circle else 'polygon'} {i}"


class Geofence:
    """The built-in fence of ``params`` and the uploaded ``areas``."""

    def __init__(self, params: ParamStore) -> None:
        self.params = params
        self.areas: list[Area] = []

    def violation(self, p: np.ndarray, margin: float = 0.0, ground: bool = False) -> tuple[str, int] | None:
        """Why ``p`` (ENU above home; a NaN component is not checked) is outside the fence, with the
        MAV_MISSION_RESULT for it; None inside. ``margin`` [m] > 0 tolerates that much outside (the
        vehicle), < 0 wants that much inside; ``ground``: a point below home is outside (set-points)."""
        prm = self.params
        z = float(p[2])
        if math.isfinite(z):
            if z > prm["GF_MAX_VER_DIST"] + margin:
                return f"alt {z:.3g} m > GF_MAX_VER_DIST {prm['GF_MAX_VER_DIST']:g}", M.MAV_MISSION_INVALID_PARAM7
            if ground and z < 0.0:
                return f"alt {z:.3g} m below home", M.MAV_MISSION_INVALID_PARAM7
        q = np.asarray(p[:2], dtype=float)
        if not np.all(np.isfinite(q)):
            return None
        r = float(np.hypot(*q))
        if r > prm["GF_MAX_HOR_DIST"] + margin:
            return f"{r:.3g} m from home > GF_MAX_HOR_DIST {prm['GF_MAX_HOR_DIST']:g}", M.MAV_MISSION_INVALID
        included, any_inclusion = False, False
        for i, area in enumerate(self.areas):
            d = area.depth(q)
            if area.inclusion:
                any_inclusion = True
                included = included or d >= -margin
            elif d > margin:
                return f"inside {area.name(i)}", M.MAV_MISSION_INVALID
        if any_inclusion and not included:
            return "outside the inclusion fence", M.MAV_MISSION_INVALID
        return None

    def inside(self, p: np.ndarray, margin: float = 0.0) -> bool:
        return self.violation(p, margin) is None

    def check(self, p: np.ndarray, what: str = "set-point", ground: bool = True) -> None:
        """Refused (with its MAV_MISSION_RESULT) unless ``p`` is inside the fence."""
        v = self.violation(p, ground=ground)
        if v is not None:
            raise Refused(f"{what} {v[0]}", v[1])


def stop_point(p: np.ndarray, v: np.ndarray, a: np.ndarray, a_max, t_min: float) -> np.ndarray:
    """Where a reference at (p, v, a) comes to rest if it holds now (the shaping's braking join: per
    axis T = max(t_min, 1.875 |v| / a_max), distance v T / 2 + a T^2 / 12), the distance lengthened by
    PREDICT_FACTOR (GF_PREDICT, PX4's predicted breach)."""
    T = np.maximum(t_min, 1.875 * np.abs(v) / np.asarray(a_max, dtype=float))
    return p + PREDICT_FACTOR * (0.5 * T * v + T * T * a / 12.0)


def item_position(home: Home, frame: int, lat: float, lon: float, z: float, what: str) -> np.ndarray:
    """ENU above home of a global-frame item (lat/lon in degrees; z relative or AMSL by frame)."""
    if frame not in GLOBAL_FRAMES:
        raise Refused(f"{what}: frame {frame} not supported", M.MAV_MISSION_UNSUPPORTED_FRAME)
    if not (finite(lat) and finite(lon)) or abs(lat) > 90 or abs(lon) > 180:
        raise Refused(f"{what}: latitude/longitude not valid", M.MAV_MISSION_INVALID)
    p = home.geodetic_to_enu(lat, lon, home.alt)
    p[2] = (z if frame in RELATIVE_FRAMES else z - home.alt) if finite(z) else math.nan
    return p


def fence_item(home: Home, frame: int, cmd: int, p1: float, lat: float, lon: float, seq: int) -> None:
    """Refused unless one fence item can be part of a fence (PX4's checks, and a valid radius)."""
    what = f"fence item {seq}"
    if cmd not in FENCE_CMDS:
        raise Refused(f"{what}: command {cmd} not a fence item", M.MAV_MISSION_UNSUPPORTED)
    item_position(home, frame, lat, lon, 0.0, what)
    if cmd in POLYGON_CMDS and not (finite(p1) and 3 <= round(p1) <= MAX_VERTICES):
        raise Refused(f"{what}: vertex count {p1!r}, need 3-{MAX_VERTICES}", M.MAV_MISSION_ERROR)
    if cmd in CIRCLE_CMDS and not (finite(p1) and 0.0 < p1 <= 1e5):
        raise Refused(f"{what}: circle radius {p1!r} m not valid", M.MAV_MISSION_ERROR)


def fence_areas(home: Home, items: list[tuple]) -> list[Area]:
    """The areas of a whole fence upload (items as stored: frame, command, p1-p4, x, y [degE7], z);
    Refused (MAV_MISSION_ERROR) when a polygon's vertices do not come together as its count says."""
    areas, i = [], 0
    while i < len(items):
        frame, cmd, p1 = items[i][:3]
        x, y = items[i][6] * 1e-7, items[i][7] * 1e-7
        if cmd in CIRCLE_CMDS:
            areas.append(Area(CIRCLE_CMDS[cmd], item_position(home, frame, x, y, 0.0, "")[None, :2], float(p1)))
            i += 1
        elif cmd in POLYGON_CMDS:
            n = int(round(p1))
            group = items[i:i + n]
            if len(group) < n or any(it[1] != cmd or int(round(it[2])) != n for it in group):
                raise Refused(f"fence item {i}: polygon of {n} vertices is not {n} items", M.MAV_MISSION_ERROR)
            xy = np.array([item_position(home, it[0], it[6] * 1e-7, it[7] * 1e-7, 0.0, "")[:2] for it in group])
            areas.append(Area(POLYGON_CMDS[cmd], xy))
            i += n
        else:  # the return point: kept, not used
            i += 1
    return areas


def rally_point(home: Home, frame: int, cmd: int, lat: float, lon: float, z: float, seq: int) -> np.ndarray:
    """The ENU position of one rally item; Refused when it is not one."""
    what = f"rally item {seq}"
    if cmd != M.MAV_CMD_NAV_RALLY_POINT:
        raise Refused(f"{what}: command {cmd} not a rally point", M.MAV_MISSION_UNSUPPORTED)
    p = item_position(home, frame, lat, lon, z, what)
    if not math.isfinite(p[2]):
        raise Refused(f"{what}: altitude not finite", M.MAV_MISSION_INVALID_PARAM7)
    return p


def nearest(points: list[np.ndarray], p: np.ndarray) -> np.ndarray | None:
    """The point of ``points`` horizontally nearest ``p``; None when there is none."""
    if not points:
        return None
    return min(points, key=lambda r: float(np.hypot(*(r[:2] - p[:2]))))
