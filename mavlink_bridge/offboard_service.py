"""Offboard set-points (mavlink.io "Offboard Control", PX4's offboard mode).

- SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_LOCAL_NED only: position, velocity, acceleration,
  yaw and yaw rate, each used unless its ``type_mask`` bit says ignore (bits 0-2 position, 3-5
  velocity, 6-8 acceleration, 9 force, 10 yaw, 11 yaw rate); force set-points are refused.
- SET_ATTITUDE_TARGET: the attitude quaternion (FRD -> NED), held on its own while the position
  is held (a fully actuated vehicle needs no tilt to move); body rates and thrust are ignored,
  a body-rates-only target (bit 7 "ignore attitude") is refused.

Set-points are checked before the flight logic shapes them: finite fields, the geofence (the
flight logic's: GF_MAX_HOR_DIST, GF_MAX_VER_DIST and the uploaded areas, :mod:`.fence`), speeds
within MPC_XY_VEL_MAX / MPC_Z_VEL_MAX, accelerations within MPC_ACC_HOR, |yaw rate| <= 90 deg/s,
roll/pitch within TEDHR_TILT_MAX. MAVLink has no answer to a set-point: a refused one gets a
STATUSTEXT and a COMMAND_ACK whose ``command`` is the message id, result DENIED. In hil they
are ignored (the scenario flies the vehicle). PX4's OFFBOARD needs a set-point stream: the
flight logic times it out after COM_OF_LOSS_T.
"""

from __future__ import annotations

import math

import numpy as np

from tedhr_fmu.rotations import quat_to_euler

from tedhr_fmu.orchestrator.host.frames import ned_to_enu, quat_ned_to_enu, yaw_ned_to_enu
from . import flight as fl
from .link import mavlink as M
from .parameters import ParamStore
from .ports import Clock, Sender, Setup
from .validation import Refused, finite

# SET_POSITION_TARGET type_mask bits
POS_BITS, VEL_BITS, ACC_BITS = (1, 2, 4), (8, 16, 32), (64, 128, 256)
FORCE_BIT, YAW_BIT, YAW_RATE_BIT = 512, 1024, 2048
# SET_ATTITUDE_TARGET type_mask: ignore the attitude
ATT_IGNORE_BIT = 128
YAW_RATE_MAX = math.radians(90.0)  # [rad/s] the shaping's bound on yaw rate


class OffboardService:
    """SET_POSITION_TARGET_LOCAL_NED and SET_ATTITUDE_TARGET for the ``flight`` logic at the sim time
    of ``clock``, checked against the limits in ``params``; refusals answered on ``out``; ignored
    in hil (``setup.mode``)."""

    def __init__(self, out: Sender, setup: Setup, clock: Clock, flight: fl.FlightLogic, params: ParamStore) -> None:
        self.out, self.hil, self.clock, self.flight, self.params = out, setup.mode == "hil", clock, flight, params

    def refuse(self, link, m, text: str) -> None:
        """No ack exists for set-points: STATUSTEXT plus COMMAND_ACK(command = message id, DENIED)."""
        out = self.out
        out.statustext(M.MAV_SEVERITY_WARNING, text[:50], link)
        out.ack(link, m, m.get_msgId(), M.MAV_RESULT_DENIED)

    def on_position_target(self, link, m, wall) -> None:
        if self.hil:
            return
        tm = m.type_mask
        if m.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
            return self.refuse(link, m, f"set-point frame {m.coordinate_frame}: only LOCAL_NED (1)")
        if (tm & FORCE_BIT) and (tm & (64 | 128 | 256)) != (64 | 128 | 256):
            return self.refuse(link, m, "set-point: force set-points not supported")

        def pick(values, bits):
            return np.array([v if not (tm & bit) else np.nan for v, bit in zip(values, bits)], dtype=float)

        p_ned = pick((m.x, m.y, m.z), POS_BITS)
        v_ned = pick((m.vx, m.vy, m.vz), VEL_BITS)
        a_ned = pick((m.afx, m.afy, m.afz), ACC_BITS)
        for arr, bits, name in ((p_ned, POS_BITS, "position"), (v_ned, VEL_BITS, "velocity"),
                                (a_ned, ACC_BITS, "acceleration")):
            used = np.array([not (tm & bit) for bit in bits])
            if np.any(used & ~np.isfinite(arr)):
                return self.refuse(link, m, f"set-point: {name} not finite")
        yaw = m.yaw if not (tm & YAW_BIT) else math.nan
        yaw_rate = m.yaw_rate if not (tm & YAW_RATE_BIT) else math.nan
        if (not (tm & YAW_BIT) and not finite(m.yaw)) or (not (tm & YAW_RATE_BIT) and not finite(m.yaw_rate)):
            return self.refuse(link, m, "set-point: yaw/yaw rate not finite")
        p, v, a = ned_to_enu(p_ned), ned_to_enu(v_ned), ned_to_enu(a_ned)
        prm, t = self.params, self.clock()
        cur = self.flight.ref.position(t)[0]
        pc = np.where(np.isfinite(p), p, cur)
        try:
            if np.any(np.isfinite(p)):
                self.flight.fence.check(pc)
        except Refused as e:
            return self.refuse(link, m, str(e))
        if np.hypot(*np.nan_to_num(v[:2])) > prm["MPC_XY_VEL_MAX"] + 1e-6 or abs(np.nan_to_num(v[2])) > \
                prm["MPC_Z_VEL_MAX"] + 1e-6:
            return self.refuse(link, m, "set-point: speed above MPC_XY/Z_VEL_MAX")
        if np.max(np.abs(np.nan_to_num(a))) > prm["MPC_ACC_HOR"] + 1e-6:
            return self.refuse(link, m, "set-point: acceleration above MPC_ACC_HOR")
        if finite(yaw_rate) and abs(yaw_rate) > YAW_RATE_MAX:
            return self.refuse(link, m, "set-point: |yaw rate| above 90 deg/s")
        self.flight.offboard_setpoint(t, wall, p, v, a,
                                   yaw_ned_to_enu(yaw) if finite(yaw) else math.nan,
                                   -yaw_rate if finite(yaw_rate) else math.nan)

    def on_attitude_target(self, link, m, wall) -> None:
        if self.hil:
            return
        if m.type_mask & ATT_IGNORE_BIT:
            return self.refuse(link, m, "attitude set-point: body rates only not supported")
        q = np.asarray(m.q, dtype=float)
        n = float(np.linalg.norm(q)) if np.all(np.isfinite(q)) else math.nan
        if not (finite(n) and 0.9 <= n <= 1.1):
            return self.refuse(link, m, "attitude set-point: quaternion not unit")
        e = quat_to_euler(quat_ned_to_enu(q / n))
        tilt = math.radians(self.params["TEDHR_TILT_MAX"])
        if abs(e[0]) > tilt + 1e-6 or abs(e[1]) > tilt + 1e-6:
            return self.refuse(link, m, "attitude set-point: roll/pitch above TEDHR_TILT_MAX")
        self.flight.attitude_setpoint(self.clock(), wall, e)
