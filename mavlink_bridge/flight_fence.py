"""The flight logic's geofence and rally points: the fence checks of what it is asked to fly, the
breach and the action taken on it, the return destination.

:class:`FenceFlight` is the fence part of :class:`~.flight.FlightLogic` (a base class of it, as
:class:`~.flight_missions.MissionFlight`); it reads the attributes annotated on the class and calls
FlightLogic's ``say``, ``hold``, ``rtl``, ``land``, ``disarm`` and ``on_ground``. As PX4:

- Checks: a reposition (DO_REPOSITION, MAVSDK's goto), a take-off, a landing point, a mission and
  each of its items when it starts are refused outside the fence (:class:`~.fence.Geofence`:
  ``GF_MAX_HOR_DIST``, the ceiling ``GF_MAX_VER_DIST`` and the uploaded areas); arming is refused
  outside it (PX4's pre-arm check "vehicle outside geofence", when GF_ACTION is not 0).
- Breach: the vehicle outside the fence by more than FENCE_MARGIN or, with ``GF_PREDICT`` 1 (PX4's
  default), the point where its reference would come to rest if it held now (a join to rest: not
  beyond its end) outside it. The action is taken when the breach begins, once until the vehicle
  is back inside (a GCS can then fly it back in; a reposition outside stays refused).
- ``GF_ACTION`` (PX4's values): 0 none, 1 warning, 2 hold (PX4's default, kept: the vehicle stops
  before the boundary and waits for the GCS; a return or a landing could cross the fence or land
  where nobody expects it), 3 return (RTL), 4 terminate (motors off at once), 5 land.
- Return destination (``RTL_TYPE``, PX4's values): 0 (PX4's default) the nearest of home and the
  rally points; 1 the nearest destination other than home, a rally point or the mission's landing
  (its last NAV_LAND with a position: a multicopter's "start of mission landing"), home when there
  is neither; 3 the nearest of home, the rally points and the mission's landing. Only destinations
  inside the fence count. RTL flies there at the current altitude (at least 1 m) and lands. Type 2
  (PX4: fly the mission's path to its landing, or back along it) is refused when set.
"""

from __future__ import annotations

import math

import numpy as np

from tedhr_fmu.shaping import ShapedReference

from .fence import Geofence, nearest, stop_point
from .modes import MAIN_AUTO, SUB_LAND
from .parameters import ParamStore

FENCE_MARGIN = 0.5
"""[m] outside the fence before the vehicle itself counts as outside (the shaped joins overshoot by millimetres)."""


class FenceFlight:
    """The fence (``fence``), the rally points (``rally``, ENU) and the breach (``fence_breached``:
    the vehicle outside, SYS_STATUS's GEOFENCE health) of the flight logic."""

    # FlightLogic's, read here
    params: ParamStore
    ref: ShapedReference
    mode: tuple[int, int]
    armed: bool
    mission: list
    _phase: str
    _x: np.ndarray

    def _init_fence(self) -> None:
        self.fence = Geofence(self.params)
        self.rally: list[np.ndarray] = []
        self.fence_breached = False
        self._fence_latched = False

    def inside_fence(self, p: np.ndarray, margin: float = 0.0) -> bool:
        return self.fence.inside(p, margin)

    def fence_refusal(self, p: np.ndarray, what: str) -> str | None:
        """``what: why`` when ``p`` (NaN components unchecked) is outside the fence, else None."""
        v = self.fence.violation(p, ground=True)
        return None if v is None else f"{what}: {v[0]}"

    def arm_refusal(self) -> str | None:
        """PX4's pre-arm geofence check: the vehicle outside the fence (GF_ACTION not 0)."""
        v = None if self.params["GF_ACTION"] == 0 else self.fence.violation(self._x[:3])  # on the ground: z ~ 0
        return None if v is None else f"Arming denied, outside geofence: {v[0]}"

    def mission_fence_problem(self) -> str | None:
        """The first mission item outside the fence (PX4's feasibility check), else None."""
        for seq, it in enumerate(self.mission):
            if it.kind in ("waypoint", "loiter", "takeoff", "land"):
                v = self.fence.violation(it.p, ground=True)
                if v is not None:
                    return f"item {seq} outside geofence: {v[0]}"
        return None

    def mission_landing(self) -> np.ndarray | None:
        """The mission's landing point (its last NAV_LAND item with a position), or None."""
        for it in reversed(self.mission):
            if it.kind == "land" and np.all(np.isfinite(it.p[:2])):
                return np.array([it.p[0], it.p[1], 0.0])
        return None

    def rtl_target(self, cur: np.ndarray) -> np.ndarray:
        """Where RTL flies (RTL_TYPE, the module's docstring): home, a rally point or the mission's
        landing inside the fence, at the current altitude (at least 1 m)."""
        def inside(p: np.ndarray) -> bool:
            return self.fence.inside(np.array([p[0], p[1], math.nan]))
        rally = [r for r in self.rally if inside(r)]
        landing = self.mission_landing()
        landings = [landing] if landing is not None and inside(landing) else []
        home = np.zeros(3)
        kind = int(self.params["RTL_TYPE"])
        if kind == 1:
            dest = nearest(rally + landings, cur) if rally or landings else home
        elif kind == 3:
            dest = nearest(rally + landings + [home], cur)
        else:
            dest = nearest(rally + [home], cur)
        return np.array([dest[0], dest[1], max(cur[2], 1.0)])

    def _fence_step(self, t: float) -> None:
        """Once per control step, armed: the breach and, when it begins, GF_ACTION."""
        p = self._x[:3]
        breach = self.fence.violation(p, FENCE_MARGIN)
        self.fence_breached = breach is not None
        if breach is None and self.params["GF_PREDICT"]:
            pos = self.ref.position
            rp, rv, ra, _ = pos(t)
            stop = stop_point(rp, rv, ra, pos.limits.a_max, pos.limits.t_min)
            x1, v1, a1 = pos.target()
            rest = (v1 == 0.0) & (a1 == 0.0)  # a join to rest ends at its target: not beyond it
            stop = np.where(rest, np.clip(stop, np.minimum(rp, x1), np.maximum(rp, x1)), stop)
            breach = self.fence.violation(stop)
        if breach is None:
            self._fence_latched = False
            return
        if self._fence_latched or self.on_ground(self._x) or self._phase == "land" \
                or self.mode == (MAIN_AUTO, SUB_LAND):
            return
        self._fence_latched = True
        self._fence_action(t, breach[0])

    def _fence_action(self, t: float, reason: str) -> None:
        action = int(self.params["GF_ACTION"])
        if action == 0:
            return
        self.say(4, f"geofence: {reason}")
        if action == 1:
            self.say(4, "geofence breached (GF_ACTION 1: warning only)")
        elif action == 2:
            self.say(2, "geofence breached: holding")
            self.hold(t)
        elif action == 3:
            self.say(2, "geofence breached: returning")
            self.rtl(t)
        elif action == 4:
            self.say(0, "geofence breached: flight terminated")
            self.disarm(t, force=True)
        else:
            self.say(2, "geofence breached: landing")
            self.land(t)

