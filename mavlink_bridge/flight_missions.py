"""The flight logic's missions: the items, starting a mission, flying its items one after another.

:class:`MissionFlight` is the mission part of :class:`~.flight.FlightLogic` (its base class), in a
module of its own for its size. Its methods drive the flight logic's shaped reference, phases and
hold: the attributes it reads are annotated on the class, the methods it calls are
FlightLogic's ``say``, ``hold``, ``apply_limits``, ``_goto``, ``_level_attitude``, ``_set_phase``
and ``_descend``, and :class:`~.flight_fence.FenceFlight`'s ``mission_fence_problem``,
``fence_refusal``, and :class:`~.flight_legs.LegFlight`'s ``change_speed``, ``reset_speed`` and
``_return``. The mission behaviour itself is described in :mod:`.flight`;
a mission with an item outside the geofence is refused at start (PX4's feasibility check), an item
found outside it when it starts (a fence uploaded since) holds instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tedhr_fmu.shaping import ShapedReference

from .modes import MAIN_AUTO, SUB_MISSION
from .parameters import ParamStore


@dataclass
class MissionItem:
    """One mission step in ENU: kind 'waypoint' | 'takeoff' | 'land' | 'rtl' | 'loiter' | 'speed' | 'home'."""

    kind: str
    p: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # NaN: keep that component
    yaw: float = math.nan        # ENU yaw [rad], NaN keep
    hold: float = 0.0            # s at the waypoint
    radius: float = 0.3          # acceptance radius [m]
    speed: float = math.nan      # 'speed': the new bound [m/s] (NaN: back to the parameter)
    vertical: bool = False       # 'speed': bounds climb/descent instead of horizontal speed


class MissionFlight:
    """Missions of the flight logic: ``mission`` (the items), ``mission_seq`` (the active one),
    ``mission_done`` (after the last item), ``reached`` (items completed, for MISSION_ITEM_REACHED)."""

    # FlightLogic's, read here
    params: ParamStore
    ref: ShapedReference
    mode: tuple[int, int]
    armed: bool
    failsafe: str | None
    _phase_t: float

    def _init_missions(self) -> None:
        self.mission: list[MissionItem] = []
        self.mission_seq = 0
        self.mission_done = False
        self.reached: list[int] = []
        self._item_reached_t: float | None = None

    def set_mission(self, items: list[MissionItem]) -> None:
        self.mission = list(items)
        self.mission_seq = 0
        self.mission_done = False
        if self.mode == (MAIN_AUTO, SUB_MISSION) and self.armed:
            self.hold(t=self._phase_t)

    def start_mission(self, t: float, seq: int = 0) -> tuple[bool, str]:
        if not self.mission:
            return False, "Mission denied: no mission uploaded"
        if not self.armed:
            return False, "Mission denied: disarmed (arm first)"
        problem = self.mission_fence_problem()
        if problem is not None:
            return False, f"Mission denied: {problem}"
        self.mission_seq = max(0, min(int(seq), len(self.mission) - 1))
        self.mode = (MAIN_AUTO, SUB_MISSION)
        self.failsafe = None
        self.mission_done = False
        self.apply_limits()
        self.reset_speed()  # the mission's legs at MPC_XY_CRUISE until a speed item (flight_legs)
        self._start_item(t)
        return True, ""

    def _item_done(self, t: float) -> None:
        self.reached.append(self.mission_seq)
        if self.mission_seq + 1 < len(self.mission):
            self.mission_seq += 1
            self._start_item(t)
        else:
            self.mission_done = True
            self.say(6, "Mission finished, holding")
            self.hold(t)

    def _apply_speed(self, it: MissionItem) -> None:
        """The speed of the legs that follow (:mod:`.flight_legs`; a previous item on the other axis stays)."""
        if math.isfinite(it.speed):  # NaN: "no change"
            self.change_speed(it.speed, it.vertical)

    def _start_item(self, t: float) -> None:
        it = self.mission[self.mission_seq]
        cur = self.ref.position(t)[0]
        self._item_reached_t = None
        if it.kind == "speed":  # takes effect for the legs that follow; done at once
            self._apply_speed(it)
            self._item_done(t)
            return
        if it.kind == "home":   # the WPL home row: where the vehicle already is
            self._item_done(t)
            return
        alt = it.p[2] if math.isfinite(it.p[2]) else self.params["MIS_TAKEOFF_ALT"]
        target = {"takeoff": np.array([cur[0], cur[1], alt]), "waypoint": it.p, "loiter": it.p,
                  "land": np.array([it.p[0], it.p[1], math.nan])}.get(it.kind)
        refusal = None if target is None else self.fence_refusal(target, f"mission item {self.mission_seq}")
        if refusal is not None:  # the fence changed since the mission was started
            self.say(3, refusal)
            self.say(3, "Mission item outside geofence, holding")
            self.hold(t)
            return
        if it.kind == "takeoff":
            self._goto(t, np.array([cur[0], cur[1], alt]), it.yaw)
            self._level_attitude(t, it.yaw)
            self._set_phase(t, "m_takeoff")
        elif it.kind in ("waypoint", "loiter"):
            self._goto(t, it.p, it.yaw)
            self._set_phase(t, "m_wp")
        elif it.kind == "land":
            self._level_attitude(t)
            if np.all(np.isfinite(it.p[:2])):
                self._goto(t, np.array([it.p[0], it.p[1], cur[2]]))
                self._set_phase(t, "land_approach")
            else:
                self._descend(t)
        elif it.kind == "rtl":
            self._level_attitude(t)
            self._return(t)  # climb to RTL_RETURN_ALT, then to the destination (flight_legs)

    def _mission_target(self) -> np.ndarray:
        return self.ref.position.target()[0]

    def _fly_item(self, t: float, p: np.ndarray, settled: bool) -> None:
        """One step in a mission take-off or waypoint: the item is done once the vehicle is within its
        acceptance radius of the target, settled, for its hold time."""
        it = self.mission[self.mission_seq]
        if settled and np.linalg.norm(p - self._mission_target()) < it.radius:
            if self._item_reached_t is None:
                self._item_reached_t = t
            if t - self._item_reached_t >= it.hold:
                self._item_done(t)
