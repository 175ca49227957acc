"""Flight logic of the bridge: arming, PX4 modes, take-off, landing, offboard, missions, failsafe.

Everything here is in the project's frames (ENU world, FLU body, SI, rad); the MAVLink side (the
bridge's services) converts before calling. The references the controllers fly come from
:class:`tedhr_fmu.shaping.ShapedReference` (core): this module only decides which target to join
and when. The PX4 mode numbers are :mod:`.modes`'s, the mission part of the class is
:mod:`.flight_missions`'s (both re-exported here), the fence part :mod:`.flight_fence`'s.

Behaviour (PX4-like, with no RC):

- Arming only on the ground; disarming only on the ground unless forced (param2 = 21196).
  Auto-disarm ``COM_DISARM_LAND`` s after a landing.
- Modes: AUTO.LOITER (hold: stop, then hold position, level, keep yaw), AUTO.TAKEOFF,
  AUTO.LAND, AUTO.RTL (home at the current altitude, then land), AUTO.MISSION, OFFBOARD.
  POSCTL and ALTCTL behave as hold (no sticks). MANUAL, STABILIZED and ACRO need sticks and
  are accepted only while disarmed (arming then holds on the ground).
- OFFBOARD needs a set-point received in the last ``COM_OF_LOSS_T`` s (as PX4).
  Position/velocity/acceleration/yaw set-points join the position reference; attitude
  set-points join the attitude reference independently (the vehicle is fully actuated).
- Failsafe: armed in the air with no GCS message for ``COM_DL_LOSS_T`` s (after one was
  heard), in OFFBOARD with no set-point for ``COM_OF_LOSS_T`` s or a failed controller step
  (:meth:`FlightLogic.fail_safe`): hold for ``TEDHR_FS_HOLD`` s (sim time), then land.
  Time-outs are wall-clock seconds (the GCS lives in wall time whatever ``--speed`` is);
  flight phases are sim time.
- Geofence (:mod:`.flight_fence`): repositions, take-offs, landing points and missions outside
  the fence (``GF_MAX_HOR_DIST``, ``GF_MAX_VER_DIST``, the uploaded polygons and circles) are
  refused; a breach (predicted, ``GF_PREDICT``) takes ``GF_ACTION`` (PX4's default: hold). RTL
  flies to home or the nearest rally point (``RTL_TYPE``).
- Missions: after the last item ``mission_done`` (MISSION_CURRENT: COMPLETE, as PX4). A
  ``speed`` item (DO_CHANGE_SPEED) bounds the horizontal (or vertical) speed of the legs
  that follow, up to MPC_XY_VEL_MAX / MPC_Z_VEL_MAX, until the mission ends; a ``home`` item
  (a waypoint at home on the ground, the row 0 of a QGC WPL file) is reached at once.
- Landing: ``landed_state`` is ON_GROUND from the land detection on (settled on the ground),
  before the auto-disarm, as PX4's land detector.
"""

from __future__ import annotations

import math

import numpy as np

from tedhr_fmu.rotations import quat_to_euler
from tedhr_fmu.shaping import ShapedReference, ShapingLimits, nearest_angle
from tedhr_fmu.signals import X_P, X_Q, X_V

from .flight_fence import FENCE_MARGIN, FenceFlight  # noqa: F401 - FENCE_MARGIN re-exported
from .flight_legs import LegFlight
from .flight_missions import MissionFlight, MissionItem  # noqa: F401 - MissionItem re-exported
from .modes import (FORCE_DISARM_MAGIC, HOLD, IN_AIR, LANDED_UNDEFINED, LANDING, MAIN_ACRO,  # noqa: F401 - re-exported
                    MAIN_ALTCTL, MAIN_AUTO, MAIN_MANUAL, MAIN_OFFBOARD, MAIN_POSCTL, MAIN_STABILIZED, MODE_NAMES,
                    ON_GROUND, SUB_LAND, SUB_LOITER, SUB_MISSION, SUB_READY, SUB_RTL, SUB_TAKEOFF, TAKING_OFF,
                    custom_mode, decode_custom_mode, mode_name)
from .parameters import ParamStore


class FlightLogic(MissionFlight, FenceFlight, LegFlight):
    """The vehicle's behaviour; call :meth:`update` once per control step. Its missions: :class:`MissionFlight`;
    its geofence and rally points: :class:`FenceFlight`; its legs' speeds and RTL's climb: :class:`LegFlight`."""

    def __init__(self, params: ParamStore, t: float = 0.0, x: np.ndarray | None = None) -> None:
        self.params = params
        self.armed = False
        self.mode = HOLD
        self.ref = ShapedReference()
        self.messages: list[tuple[int, str]] = []   # (MAV_SEVERITY, text) for STATUSTEXT
        self._init_missions()                       # mission, mission_seq, mission_done, reached
        self.need_controller_reset = True
        self._init_fence()                          # fence, rally, fence_breached
        self.failsafe: str | None = None
        self._fs_land_at = math.inf
        self.last_gcs_wall: float | None = None
        self.last_setpoint_wall: float | None = None
        self._sp_pos: tuple | None = None
        self._sp_att: np.ndarray | None = None
        self._phase = ""
        self._phase_t = 0.0
        self._landed_since: float | None = None
        self._x = np.zeros(13) if x is None else np.asarray(x, dtype=float)
        self._x[6] = 1.0 if x is None else self._x[6]
        self.apply_limits()
        self._rest(t, self._x)

    # ------------------------------------------------------------------ helpers
    def say(self, severity: int, text: str) -> None:
        self.messages.append((severity, text))

    def apply_limits(self) -> None:
        p = self.params
        vxy, vz, a = p["MPC_XY_VEL_MAX"], p["MPC_Z_VEL_MAX"], p["MPC_ACC_HOR"]
        self.ref.position.set_limits(ShapingLimits((vxy, vxy, vz), (a, a, a), (5 * a,) * 3))

    def _rest(self, t: float, x: np.ndarray) -> None:
        psi = quat_to_euler(x[X_Q])[2]
        self.ref.reset(t, x[X_P], (0.0, 0.0, psi))

    def on_ground(self, x: np.ndarray) -> bool:
        return bool(x[2] < 0.05 and np.linalg.norm(x[X_V]) < 0.2)

    def can_arm(self) -> bool:
        """Pre-arm checks (SYS_STATUS PREARM_CHECK health): what :meth:`arm` requires, on the ground inside the fence."""
        return self.on_ground(self._x) and self.arm_refusal() is None

    @property
    def landed_state(self) -> int:
        if self._phase == "takeoff":
            return TAKING_OFF
        if self._landed_since is not None:  # land detected: on the ground, before the auto-disarm
            return ON_GROUND
        if self._phase in ("land", "land_approach"):
            return LANDING
        return ON_GROUND if self.on_ground(self._x) else IN_AIR

    def _level_attitude(self, t: float, yaw: float = math.nan) -> None:
        e_now = self.ref.attitude(t)[0]
        psi = e_now[2] if not math.isfinite(yaw) else nearest_angle(yaw, e_now[2])
        self.ref.attitude.set_target(t, (0.0, 0.0, psi), (0.0, 0.0, 0.0))

    def _goto(self, t: float, p: np.ndarray, yaw: float = math.nan) -> None:
        cur, v_now, a_now, _ = self.ref.position(t)
        target = np.where(np.isfinite(p), p, cur)
        self.ref.position.set_limits(self.leg_limits(cur, v_now, a_now, target))  # the leg's speeds (flight_legs)
        self.ref.position.set_target(t, target, np.zeros(3), np.zeros(3))
        self.apply_limits()  # the join is planned; set-points and braking use the MPC_*_VEL_MAX
        self._leg, self._slowing = np.array(self.ref.position.target()[0]), None  # a DO_CHANGE_SPEED re-plans it
        if math.isfinite(yaw):
            e_now = self.ref.attitude(t)[0]
            self.ref.attitude.set_target(t, (np.nan, np.nan, nearest_angle(yaw, e_now[2])), (np.nan, np.nan, 0.0))

    def _set_phase(self, t: float, phase: str) -> None:
        self._phase, self._phase_t = phase, t

    # ------------------------------------------------------------------ commands
    def heard_gcs(self, wall: float) -> None:
        self.last_gcs_wall = wall

    def fail_safe(self, t: float, reason: str) -> None:
        """Hold for TEDHR_FS_HOLD s, then land (on the ground: disarm). Once per failsafe."""
        if not self.armed or self.failsafe is not None:
            return
        if self._phase == "land" or self.mode == (MAIN_AUTO, SUB_LAND):
            return  # already landing: keep landing
        self.failsafe = reason
        if self.on_ground(self._x) and self._phase != "takeoff":
            self.say(2, f"Failsafe: {reason}, disarming on the ground")
            self.disarm(t)
            return
        self.say(2, f"Failsafe: {reason}; holding {self.params['TEDHR_FS_HOLD']:g} s, then landing")
        self.hold(t)
        self._fs_land_at = t + self.params["TEDHR_FS_HOLD"]

    def arm(self, t: float) -> tuple[bool, str]:
        if self.armed:
            return True, ""
        if not self.on_ground(self._x):
            return False, "Arming denied: not on the ground"
        refusal = self.arm_refusal()
        if refusal is not None:
            return False, refusal
        self.armed = True
        self.need_controller_reset = True
        self.failsafe = None
        self._landed_since = None
        self._rest(t, self._x)
        if self.mode not in (HOLD, (MAIN_OFFBOARD, 0), (MAIN_AUTO, SUB_TAKEOFF), (MAIN_AUTO, SUB_MISSION)):
            self.mode = HOLD
        self._set_phase(t, "")
        self.say(6, "Armed")
        if self.mode == (MAIN_AUTO, SUB_TAKEOFF):
            return self.takeoff(t, self.params["MIS_TAKEOFF_ALT"])
        if self.mode == (MAIN_AUTO, SUB_MISSION):
            return self.start_mission(t, self.mission_seq)
        return True, ""

    def disarm(self, t: float, force: bool = False) -> tuple[bool, str]:
        if not self.armed:
            return True, ""
        if not force and not self.on_ground(self._x):
            return False, "Disarming denied: in the air (force with param2 = 21196)"
        self.armed = False
        self._set_phase(t, "")
        self.reset_speed()
        self.say(6, "Disarmed" + (" (forced)" if force else ""))
        return True, ""

    def takeoff(self, t: float, alt: float, yaw: float = math.nan) -> tuple[bool, str]:
        if not self.armed:
            return False, "Takeoff denied: disarmed (arm first)"
        if not (math.isfinite(alt) and 0.2 <= alt <= self.params["GF_MAX_VER_DIST"]):
            return False, f"Takeoff denied: {alt:.3g} m not in [0.2, {self.params['GF_MAX_VER_DIST']:g}] m"
        cur = self.ref.position(t)[0]
        refusal = self.fence_refusal(np.array([cur[0], cur[1], alt]), "Takeoff denied")
        if refusal is not None:
            return False, refusal
        self.reset_speed()
        self._goto(t, np.array([cur[0], cur[1], alt]), yaw)
        self._level_attitude(t, yaw)
        self.mode = (MAIN_AUTO, SUB_TAKEOFF)
        self.failsafe = None
        self._takeoff_alt = alt
        self._set_phase(t, "takeoff")
        self.say(6, f"Takeoff to {alt:.2f} m")
        return True, ""

    def land(self, t: float, p_xy: np.ndarray | None = None) -> tuple[bool, str]:
        if not self.armed:
            return False, "Land denied: disarmed"
        if p_xy is not None and np.all(np.isfinite(p_xy)):
            refusal = self.fence_refusal(np.array([p_xy[0], p_xy[1], math.nan]), "Land denied")
            if refusal is not None:
                return False, refusal
        self.mode = (MAIN_AUTO, SUB_LAND)
        self._level_attitude(t)
        if p_xy is not None and np.all(np.isfinite(p_xy)):
            cur = self.ref.position(t)[0]
            self._goto(t, np.array([p_xy[0], p_xy[1], cur[2]]))
            self._set_phase(t, "land_approach")
        else:
            self._descend(t)
        self.say(6, "Landing")
        return True, ""

    def _descend(self, t: float) -> None:
        cur = self.ref.position(t)[0]
        p = self.params
        vxy, a = p["MPC_XY_VEL_MAX"], p["MPC_ACC_HOR"]
        self.ref.position.set_limits(ShapingLimits((vxy, vxy, p["MPC_LAND_SPEED"]), (a, a, a), (5 * a,) * 3))
        self.ref.position.set_target(t, np.array([cur[0], cur[1], -0.05]), np.zeros(3), np.zeros(3))
        self.apply_limits()  # the join is planned; later joins use the normal bounds
        self._set_phase(t, "land")

    def rtl(self, t: float) -> tuple[bool, str]:
        if not self.armed:
            return False, "RTL denied: disarmed"
        self.mode = (MAIN_AUTO, SUB_RTL)
        self._level_attitude(t)
        self._return(t)  # climb to RTL_RETURN_ALT, then to the destination (flight_legs)
        self.say(6, "Returning to launch")
        return True, ""

    def hold(self, t: float, mode: tuple[int, int] = HOLD) -> None:
        self.mode = mode
        self._set_phase(t, "")
        self.apply_limits()
        self.reset_speed()  # a commanded or a mission's speed ends here (PX4: entering Loiter)
        if self.armed:
            self.ref.position.hold(t)
            self._level_attitude(t)

    def goto(self, t: float, p: np.ndarray, yaw: float = math.nan, speed: float = math.nan) -> tuple[bool, str]:
        """DO_REPOSITION: to ``p`` (NaN: keep that axis); ``speed`` > 0 [m/s] the ground speed of this
        reposition only (PX4's navigator), capped by MPC_XY_VEL_MAX; otherwise the leg speed of flight_legs."""
        if not self.armed or self.on_ground(self._x):
            return False, "Reposition denied: not flying"
        refusal = self.fence_refusal(np.where(np.isfinite(p), p, self.ref.position(t)[0]),
                                     "Reposition is outside geofence")
        if refusal is not None:
            return False, refusal
        self.mode = HOLD
        self._set_phase(t, "")
        kept = self._cruise
        if math.isfinite(speed) and speed > 0:
            self._cruise = (float(speed), kept[1])
        try:
            self._goto(t, p, yaw)  # the leg is planned here, with its speed bound
        finally:
            self._cruise = kept
        return True, ""

    def set_mode(self, t: float, wall: float, mode: tuple[int, int]) -> tuple[bool, str]:
        main, sub = mode
        if main == MAIN_AUTO:
            if sub in (SUB_LOITER, SUB_READY):
                self.hold(t, (MAIN_AUTO, sub))
            elif sub == SUB_TAKEOFF:
                if not self.armed:
                    self.mode = (MAIN_AUTO, SUB_TAKEOFF)
                    return True, ""
                return self.takeoff(t, self.params["MIS_TAKEOFF_ALT"])
            elif sub == SUB_LAND:
                if not self.armed:
                    self.mode = (MAIN_AUTO, SUB_LAND)
                    return True, ""
                return self.land(t)
            elif sub == SUB_RTL:
                return self.rtl(t)
            elif sub == SUB_MISSION:
                if not self.mission:
                    return False, "Mission mode denied: no mission uploaded"
                if not self.armed:
                    self.mode = (MAIN_AUTO, SUB_MISSION)
                    return True, ""
                return self.start_mission(t, self.mission_seq)
            else:
                return False, f"Mode denied: unknown AUTO sub mode {sub}"
        elif main == MAIN_OFFBOARD:
            if self.last_setpoint_wall is None or wall - self.last_setpoint_wall > self.params["COM_OF_LOSS_T"]:
                return False, "Offboard denied: stream set-points first"
            self.mode = (MAIN_OFFBOARD, 0)
            self._set_phase(t, "")
            self.failsafe = None
            self._apply_offboard(t)
        elif main in (MAIN_POSCTL, MAIN_ALTCTL):
            self.hold(t, (main, 0))
        elif main in (MAIN_MANUAL, MAIN_STABILIZED, MAIN_ACRO):
            if self.armed:
                return False, f"Mode denied: {mode_name((main, 0))} needs RC sticks; none on this vehicle"
            self.mode = (main, 0)
        else:
            return False, f"Mode denied: unknown main mode {main}"
        self.failsafe = None
        return True, ""

    def offboard_setpoint(self, t: float, wall: float, p: np.ndarray, v: np.ndarray, a: np.ndarray,
                          yaw: float, yaw_rate: float) -> None:
        """ENU components, NaN = not given (type_mask)."""
        self.last_setpoint_wall = wall
        self._sp_pos = (p, v, a, yaw, yaw_rate)
        if self.mode == (MAIN_OFFBOARD, 0):
            self._apply_offboard(t, attitude=False)

    def attitude_setpoint(self, t: float, wall: float, euler: np.ndarray) -> None:
        self.last_setpoint_wall = wall
        self._sp_att = np.asarray(euler, dtype=float)
        if self.mode == (MAIN_OFFBOARD, 0):
            self._apply_offboard(t, position=False)

    def _apply_offboard(self, t: float, position: bool = True, attitude: bool = True) -> None:
        if not self.armed:
            return
        if position and self._sp_pos is not None:
            p, v, a, yaw, yaw_rate = self._sp_pos
            if np.any(np.isfinite(p)) or np.any(np.isfinite(v)) or np.any(np.isfinite(a)):
                self.ref.position.set_target(t, p, v, a)
            if math.isfinite(yaw) or math.isfinite(yaw_rate):
                e_now = self.ref.attitude(t)[0]
                psi = nearest_angle(yaw, e_now[2]) if math.isfinite(yaw) else np.nan
                rate = yaw_rate if math.isfinite(yaw_rate) else (0.0 if math.isfinite(yaw) else np.nan)
                self.ref.attitude.set_target(t, (np.nan, np.nan, psi), (np.nan, np.nan, rate))
        if attitude and self._sp_att is not None:
            e_now = self.ref.attitude(t)[0]
            e = self._sp_att.copy()
            e[2] = nearest_angle(e[2], e_now[2])
            self.ref.attitude.set_target(t, e, np.zeros(3))

    # ------------------------------------------------------------------ per step
    def update(self, t: float, wall: float, x: np.ndarray) -> None:
        """Advance phases (take-off done, landed, mission), failsafes; x the state the vehicle knows."""
        self._x = np.asarray(x, dtype=float)
        if not self.armed:
            self._rest(t, self._x)
            return
        p = self._x[X_P]
        self._fence_step(t)  # the breach and GF_ACTION
        if not self.armed:
            return
        # failsafes
        if self.failsafe is None:
            reason = None
            if (self.last_gcs_wall is not None and wall - self.last_gcs_wall > self.params["COM_DL_LOSS_T"]):
                reason = "GCS link lost"
            elif (self.mode == (MAIN_OFFBOARD, 0) and self.last_setpoint_wall is not None
                  and wall - self.last_setpoint_wall > self.params["COM_OF_LOSS_T"]):
                reason = "offboard set-points lost"
            if reason is not None:
                self.fail_safe(t, reason)
                if not self.armed:
                    return
        if self.failsafe is not None and self.mode == HOLD and t >= self._fs_land_at:
            self._fs_land_at = math.inf
            self.land(t)
        self._leg_step(t)  # a leg slowed by DO_CHANGE_SPEED (flight_legs)
        settled = self.ref.position.settled(t)
        if self._phase == "takeoff" and settled and abs(p[2] - self._takeoff_alt) < 0.1 \
                and self.ref.attitude.settled(t):  # a take-off's yaw turn ends before the hold
            self.say(6, "Takeoff complete")
            self.hold(t)
        elif self._return_step(t, settled):
            pass  # RTL's climb (flight_legs)
        elif self._phase in ("land_approach", "rtl") and settled and np.linalg.norm(
                p[:2] - self._mission_target()[:2]) < 0.3:
            self._descend(t)
        elif self._phase == "land":
            if self.on_ground(self._x) and settled:
                if self._landed_since is None:
                    self._landed_since = t
                    self.say(6, "Landing detected")
                if t - self._landed_since >= self.params["COM_DISARM_LAND"]:
                    self.disarm(t)
                    if self.mode == (MAIN_AUTO, SUB_MISSION):
                        self.reached.append(self.mission_seq)
                        self.mission_done = self.mission_seq == len(self.mission) - 1
                    self._landed_since = None
            else:
                self._landed_since = None
        elif self._phase in ("m_takeoff", "m_wp"):
            self._fly_item(t, p, settled)

    def reference(self, t: float):
        return self.ref.sample(t)


__all__ = ["FlightLogic", "MissionItem", "custom_mode", "decode_custom_mode", "mode_name", "HOLD",
           "MAIN_AUTO", "MAIN_OFFBOARD", "MAIN_POSCTL", "MAIN_ALTCTL", "MAIN_MANUAL", "MAIN_STABILIZED",
           "MAIN_ACRO", "SUB_READY", "SUB_TAKEOFF", "SUB_LOITER", "SUB_MISSION", "SUB_RTL", "SUB_LAND",
           "ON_GROUND", "IN_AIR", "TAKING_OFF", "LANDING", "FORCE_DISARM_MAGIC"]
