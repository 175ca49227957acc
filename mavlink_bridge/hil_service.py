"""HIL lockstep (``--mode hil``): one controller step per HIL_STATE_QUATERNION, answered at once.

As in PX4's lockstep simulation, the simulator owns time: every
HIL_STATE_QUATERNION received is one controller step, answered on the same link by
HIL_ACTUATOR_CONTROLS with the same time_usec. The reference is the scenario's
(``TEDHR_SCENARIO``, core ``make_reference``). A state whose time_usec is not after the
previous one starts a new run (controller reset).

Wire format (both directions NED/FRD, converted here):

- in: HIL_STATE_QUATERNION (attitude_quaternion FRD->NED, body rates FRD, lat/lon degE7,
  alt mm AMSL, velocity cm/s NED). Its integer position (1e-7 deg ~ 1.1 cm) and velocity
  (1 cm/s) are coarse, so a client may send, just before it, a LOCAL_POSITION_NED with
  time_boot_ms = time_usec // 1000 (float32 NED position and velocity about home); when
  present it replaces the integer fields.
- out: HIL_ACTUATOR_CONTROLS.controls[i] = float32(u_i / u_max) for rotor i = 0..5 (u the
  unbounded squared spin rate [Hz^2], u_max = spin_max^2 = 6972.25 Hz^2 by default: 1.0 is
  full speed; values outside [0, 1] are sent as they are, the plant saturates), and
  controls[6 + i] = float32(u_i / u_max - controls[i]) the rounding residual, so
  u_i = (controls[i] + controls[6 + i]) u_max to ~1e-14 relative (lossless for practical
  purposes); controls[12..15] = 0. ``mode`` carries the MAV_MODE flags, ``flags`` = 1 (lockstep).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from tedhr_fmu._checks import all_finite
from tedhr_fmu.references import make_reference

from .control_sides import HilControl
from tedhr_fmu.orchestrator.host.frames import state_from_wire_into
from .link import mavlink as M
from .parameters import ParamStore
from .ports import LoopStats, Sender, Setup, TelemetryPort, VehicleState

if TYPE_CHECKING:  # annotations only
    from .backends import ControllerBackend


class HilLockstep:
    """Steps the ``controller`` backend on each received state (hil mode, ``setup.mode``; in sitl the
    messages are ignored), on the reference of the scenario in ``params``. Each step writes the
    vehicle ``state`` (t, x, u) and counts in ``stats.hil_steps``; the answer's MAV_MODE flags and
    the telemetry then due come from the ``telemetry``; refusals are said on ``out``."""

    def __init__(self, out: Sender, setup: Setup, state: VehicleState, stats: LoopStats, params: ParamStore,
                 controller: ControllerBackend, telemetry: TelemetryPort) -> None:
        self.out, self.setup, self.state, self.stats = out, setup, state, stats
        self.params, self.telemetry = params, telemetry
        self.hil = setup.mode == "hil"
        self.lpos = None                   # the LOCAL_POSITION_NED that may refine the next state
        self.peer_link = None              # the link of the simulator, once it has sent a state
        self.scenario = params.scenario()
        # the control side it steps, on the scenario's reference
        self.control = HilControl(controller, make_reference(self.scenario))
        # the answer, one message object re-packed every step (pymavlink packs from its attributes)
        self._answer = M.MAVLink_hil_actuator_controls_message(0, [0.0] * 16, 0, 1)
        self._zeros = [0.0] * 4
        self._work = np.empty(8)

    def follow_scenario(self) -> None:
        """A changed TEDHR_SCENARIO: the reference of the new one (0.4 ms: only when it changed)."""
        if self.params.scenario() != self.scenario:
            self.scenario = self.params.scenario()
            self.control.reference = make_reference(self.scenario)

    def on_local_position(self, link, m, wall) -> None:
        if self.hil:
            self.lpos = m

    def on_state(self, link, m, wall) -> None:
        if not self.hil:
            return
        # this link's peer is a simulator now (link.py: a stray source cannot keep its place from it), and
        # parameters that change the controller are refused from every other link (ParamService)
        if self.peer_link is not link or not link.lockstep_peer:  # once per session, not per step
            link.lockstep_peer = True
            self.peer_link = link
        t_us = int(m.time_usec)
        # scalars, not small arrays: this runs once per lockstep step
        q0, q1, q2, q3 = m.attitude_quaternion
        nq = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)  # np.linalg.norm's value (lockstep series bit-identical)
        if not 0.5 < nq < 1.5:  # also refuses NaN and inf
            self.out.statustext(M.MAV_SEVERITY_WARNING, "HIL state refused: bad quaternion", link)
            return
        lp = self.lpos
        if lp is not None and lp.time_boot_ms == (t_us // 1000) & 0xFFFFFFFF:
            n, e, d, vn, ve, vd = lp.x, lp.y, lp.z, lp.vx, lp.vy, lp.vz
        else:
            e, n, up = self.setup.home.geodetic_to_enu(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3).tolist()
            d = -up  # state_from_wire_into negates it back, exactly
            vn, ve, vd = m.vx * 0.01, m.vy * 0.01, m.vz * 0.01
        x = np.empty(13)  # a new vector each step: the vehicle state keeps it
        state_from_wire_into(n, e, d, vn, ve, vd, q0, q1, q2, q3, nq, m.rollspeed, m.pitchspeed, m.yawspeed, x,
                             self._work)
        if not all_finite(x):
            self.out.statustext(M.MAV_SEVERITY_WARNING, "HIL state refused: not finite", link)
            return
        t = t_us * 1e-6
        u, _, _ = self.control.step(t, x)  # a state not after the last one starts a new run
        c = u / self.setup.u_max
        hi = c.astype(np.float32)
        lo = (c - hi).astype(np.float32)  # the residual in float64 (hi is converted exactly)
        a = self._answer
        a.time_usec = t_us
        a.controls = hi.tolist() + lo.tolist() + self._zeros
        a.mode = self.telemetry.base_mode()
        link.send(a)
        st = self.state
        st.u = u
        st.x = x
        st.t = t
        self.stats.hil_steps += 1
        self.telemetry.send_due(wall)  # hil: telemetry on the wall clock, whatever the lockstep pace
