"""The flight logic's legs: how fast take-off, goto, mission and RTL legs fly, and RTL's climb.

:class:`LegFlight` is a part of :class:`~.flight.FlightLogic` (a base class), in a module of its own
for the size of ``flight.py``. It reads the flight logic's ``params`` and shaped reference ``ref`` and
calls its ``_goto``, ``_set_phase`` and (:class:`~.flight_fence.FenceFlight`'s) ``rtl_target``. As PX4:

- A leg's horizontal speed is ``MPC_XY_CRUISE``, or the speed of the last DO_CHANGE_SPEED (the
  command, or a mission's item), at most ``MPC_XY_VEL_MAX``; it bounds the ground speed along
  the leg whatever its direction (each horizontal axis of the shaping is bounded by the leg's
  direction cosine times it). Vertically ``MPC_Z_VEL_MAX``, or a DO_CHANGE_SPEED of type 2/3
  (climb, descent) below it. Offboard set-points and braking (hold) are bounded by the
  ``MPC_*_VEL_MAX`` only.
- A commanded speed holds for the legs that start after it, until a take-off, a mission start,
  RTL, a hold (PX4: entering Loiter from another mode) or the disarm resets it to the default;
  a speed <= 0 resets it too (PX4's navigator). As PX4, the leg under way (a mission leg, a
  reposition, RTL's leg home) is re-planned to the new speed: faster, the leg is joined again from
  the current state with the new bound; slower, the shaping cannot join a leg from a moving state
  with a bound below its speed (the join would lengthen without end), so the horizontal velocity
  is first brought to the new speed along the leg (a velocity join, the height kept), and the leg
  is joined from there (:meth:`LegFlight._leg_step`). Near the leg's end (within the distance the
  braking needs) the leg keeps its plan.
- RTL: first a climb to ``RTL_RETURN_ALT`` above home (at most ``GF_MAX_VER_DIST``) where the
  vehicle is lower, then the leg to the destination (home or a rally point) at that height or the
  current one if higher, then the landing.
"""

from __future__ import annotations

import math

import numpy as np

from tedhr_fmu.shaping import ShapedReference, ShapingLimits

from .parameters import ParamStore


class LegFlight:
    """Leg speeds (``leg_speeds``, ``change_speed``) and RTL's legs (``_return``, ``_return_step``)."""

    # FlightLogic's, read here
    params: ParamStore
    ref: ShapedReference
    _phase: str
    _cruise: tuple[float | None, float | None] = (None, None)   # commanded (horizontal, vertical) [m/s]
    _rtl_dest: np.ndarray = np.zeros(3)
    _leg: np.ndarray | None = None      # the target of the leg under way (set by _goto)
    _slowing: tuple | None = None       # (the leg's target, the slowing join's target motion)

    def leg_speeds(self) -> tuple[float, float]:
        """(horizontal, vertical) speed bound of an auto leg [m/s]."""
        p = self.params
        vxy, vz = self._cruise
        return (min(vxy if vxy is not None else p["MPC_XY_CRUISE"], p["MPC_XY_VEL_MAX"]),
                min(vz if vz is not None else p["MPC_Z_VEL_MAX"], p["MPC_Z_VEL_MAX"]))

    def change_speed(self, speed: float, vertical: bool = False, t: float | None = None) -> tuple[bool, str]:
        """DO_CHANGE_SPEED: ``speed`` > 0 [m/s] for the following legs (capped by MPC_*_VEL_MAX), <= 0 the
        default; given the time ``t``, the horizontal leg under way too (the module's docstring)."""
        if not math.isfinite(speed):
            return False, "Change speed denied: speed not finite"
        value = float(speed) if speed > 0 else None
        self._cruise = (self._cruise[0], value) if vertical else (value, self._cruise[1])
        if t is not None and not vertical:
            self._replan_leg(t)
        return True, ""

    def _leg_under_way(self, t: float) -> np.ndarray | None:
        """The target of the leg being flown at t, or None (settled, or the reference is no longer that leg's)."""
        pos = self.ref.position
        if self._leg is None or pos.settled(t) or not np.array_equal(pos.target()[0], self._leg):
            return None
        return self._leg

    def _replan_leg(self, t: float) -> None:
        target = self._leg_under_way(t)
        if target is None:
            return
        cur, v_now, a_now, _ = self.ref.position(t)
        vxy = self.leg_speeds()[0]
        speed = float(np.hypot(v_now[0], v_now[1]))
        d = np.asarray(target[:2]) - cur[:2]
        dist = float(np.hypot(d[0], d[1]))
        a = self.params["MPC_ACC_HOR"]
        if speed <= vxy * 1.02 or dist < 1e-6:
            self._goto(t, target)  # faster (or as fast): the leg joined again with the new bound
            return
        if dist <= speed ** 2 / a:  # within (about twice) the braking distance: the leg ends as planned
            return
        v_new = vxy * d / dist
        lim = self.leg_limits(cur, v_now, a_now, target)
        pos = self.ref.position
        pos.set_limits(lim)
        pos.set_target(t, (np.nan, np.nan, target[2]), (v_new[0], v_new[1], 0.0), (0.0, 0.0, 0.0))
        self.apply_limits()
        self._slowing, self._leg = (np.array(target, dtype=float), pos.target()), None

    def _leg_step(self, t: float) -> None:
        """Per step: once a slowing leg's velocity join is done, the leg itself from there; nothing when
        the reference is no longer that join (a hold, a landing, a set-point came in between)."""
        if self._slowing is None:
            return
        target, join = self._slowing
        pos = self.ref.position
        if not np.array_equal(pos.target(), join, equal_nan=True):
            self._slowing = None
        elif pos.settled(t):
            self._slowing = None
            self._goto(t, target)

    def reset_speed(self) -> None:
        self._cruise = (None, None)

    def leg_limits(self, cur: np.ndarray, v_now: np.ndarray, a_now: np.ndarray, target: np.ndarray) -> ShapingLimits:
        """The shaping bounds of the leg from ``cur`` (moving at ``v_now``, accelerating at ``a_now``) to
        ``target``: the horizontal speed split by the leg's direction, each axis at least the speed it
        reaches before the jerk bound lets its acceleration end (a join cannot keep a bound below
        that; the shaping would lengthen it without end)."""
        vxy, vz = self.leg_speeds()
        a = self.params["MPC_ACC_HOR"]
        d = np.abs(np.asarray(target[:2], dtype=float) - cur[:2])
        n = float(np.hypot(d[0], d[1]))
        share = d / n if n > 1e-6 else np.ones(2)
        reach = np.abs(v_now[:2]) + np.asarray(a_now[:2]) ** 2 / (2 * 5 * a)
        vx, vy = (max(vxy * float(s), float(r), 0.05 * vxy) for s, r in zip(share, reach))
        return ShapingLimits((vx, vy, vz), (a, a, a), (5 * a,) * 3)

    def _return(self, t: float) -> None:
        """RTL (the mode or a mission's item): climb to the return altitude where lower, else fly to the destination."""
        cur = self.ref.position(t)[0]
        dest = np.array(self.rtl_target(cur), dtype=float)
        dest[2] = max(cur[2], min(self.params["RTL_RETURN_ALT"], self.params["GF_MAX_VER_DIST"]))
        self.reset_speed()
        self._rtl_dest = dest
        if cur[2] < dest[2] - 0.1:
            self._goto(t, np.array([cur[0], cur[1], dest[2]]))
            self._set_phase(t, "rtl_climb")
        else:
            self._goto(t, dest)
            self._set_phase(t, "rtl")

    def _return_step(self, t: float, settled: bool) -> bool:
        """Per step in RTL's climb: at the return altitude, the leg to the destination. True while climbing."""
        if self._phase != "rtl_climb":
            return False
        if settled:
            self._goto(t, self._rtl_dest)
            self._set_phase(t, "rtl")
        return True

