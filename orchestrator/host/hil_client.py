"""Drive a ``--mode hil`` bridge as if it were an in-process controller.

:class:`HilController` has the core controller interface (``rate``, ``reset()``,
``step(t, meas, ref) -> u``, ``get_state``/``set_state``), so
``tedhr_fmu.loop.simulate(HilController(...), reference, ...)`` or an orchestrator flies the
plant with the bridge's controller over MAVLink, in lockstep: each ``step`` sends the
measured state (LOCAL_POSITION_NED for float32 position/velocity, then
HIL_STATE_QUATERNION, both NED/FRD) and blocks until the bridge's HIL_ACTUATOR_CONTROLS with
the same time_usec comes back (decoding u = (controls[i] + controls[6 + i]) u_max). ``step`` is
``submit`` then ``collect``; the in-process loop submits each step as soon as its delayed sample
is known (at t_k - t_f) and collects u at t_k, so the bridge computes while the plant is
integrated (the plant still never passes t_k without u_k).

Consistency: the bridge flies the reference of its own scenario (parameter TEDHR_SCENARIO)
with its own controller (TEDHR_CTRL); on connecting, the client sets both to what it was
given and checks the echo, and ``step`` checks that the reference it is handed equals
``make_reference(scenario).sample(t)`` (``check_reference``), so the two sides cannot drift
apart silently. Time must be non-decreasing within a run; ``reset()`` makes the next
state start a new run on the bridge (its controller is reset when time_usec does not
increase; the client also remembers to restart the clock).
"""

from __future__ import annotations

import os
import sys
import time
from collections import deque

import numpy as np

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from tedhr_fmu._jit import jit  # noqa: E402
from tedhr_fmu.params import VehicleParams  # noqa: E402
from tedhr_fmu.references import REF_WORK, RefSample, make_reference, reference_sample_into  # noqa: E402
from tedhr_fmu.sensors import Measurement  # noqa: E402
from tedhr_fmu.signals import REFERENCE  # noqa: E402

from .frames import WIRE_STATE, Home, wire_state_into  # noqa: E402
from .wire import (CONTROLLERS, PARAM_TYPE_INT32, SCENARIOS, LockstepWait, decode_datagram, decode_value,  # noqa: E402
                   encode_value, parse_endpoint)
from .table_decoder import TableDecoder  # noqa: E402

M = mavutil.mavlink
_P_R0, _EULER_R0 = REFERENCE["p_r"].start, REFERENCE["euler_r"].start  # what check_reference compares


@jit
def _reference_gap(t: float, shape: np.ndarray, coef: np.ndarray, times: np.ndarray, angles: np.ndarray,
                   rates: np.ndarray, p_r: np.ndarray, euler_r: np.ndarray, mine: np.ndarray,
                   work: np.ndarray) -> bool:
    """Whether the reference handed to a step (p_r, euler_r) differs from this client's scenario's at t
    (``reference_sample_into`` of its arrays into ``mine``) by more than 1e-9 in any component, or is not
    a number: one compiled call per step."""
    reference_sample_into(t, shape, coef, times, angles, rates, mine, work)
    for i in range(3):
        if not (abs(mine[_P_R0 + i] - p_r[i]) <= 1e-9 and abs(mine[_EULER_R0 + i] - euler_r[i]) <= 1e-9):
            return True
    return False


def _vector(a) -> np.ndarray:
    """``a`` as float64 (the loop's views already are: no copy)."""
    return a if isinstance(a, np.ndarray) and a.dtype == np.float64 else np.asarray(a, dtype=float)


class _Collector:
    def __init__(self) -> None:
        self.buf = bytearray()

    def write(self, b) -> None:
        self.buf += b


class HilTimeout(RuntimeError):
    pass


class HilMismatch(RuntimeError):
    """The hil bridge flies another controller or scenario than this client set."""


class HilController:
    """A controller whose steps run on a hil bridge at ``url`` (e.g. ``udpout:127.0.0.1:14560``)."""

    def __init__(self, url: str, controller: str = "hc", scenario: str = "steps", rate: float = 100.0,
                 vehicle: VehicleParams | None = None, home: Home | None = None, timeout: float = 2.0,
                 sysid: int = 255, compid: int = 190, target_system: int = 1, check_reference: bool = True,
                 signing_key: bytes | None = None, connect_timeout: float = 15.0) -> None:
        if controller not in CONTROLLERS or scenario not in SCENARIOS:
            raise ValueError(f"controller in {CONTROLLERS}, scenario in {SCENARIOS}")
        parse_endpoint(url)  # a malformed URL: ValueError naming it
        self.url = url
        self.connect_timeout = float(connect_timeout)
        self.rate = float(rate)
        self.u_max = (vehicle or VehicleParams()).u_max
        self.home = home or Home()
        self.timeout = float(timeout)
        self.target = target_system
        self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid)
        self.conn.mav.robust_parsing = True
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        self.mav = self.conn.mav
        self._decoder = TableDecoder(self.mav)
        self._wait = LockstepWait()  # polls for the answer while that pays, else sleeps in select
        self.scenario, self.controller = scenario, controller
        self._ref = make_reference(scenario) if check_reference else None
        if self._ref is not None:  # the check's own buffers: one compiled call per step, no allocation
            self._ref_args = self._ref.kernel_args()
            self._mine, self._work = np.empty(REFERENCE.size), np.empty(REF_WORK)
        self._wire = np.empty(WIRE_STATE)  # the state in NED/FRD, one compiled conversion per step
        self.round_trips = 0
        self._pending: list = []
        self._collector = _Collector()
        self._lpos = M.MAVLink_local_position_ned_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._state = M.MAVLink_hil_state_quaternion_message(0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0, 0, 0, 0, 0, 0,
                                                             0, 0, 0, 0, 0)
        self._runs = 0
        self._connect()
        self.reset()

    # -- set-up --
    def _recv(self, types, deadline: float, cond=None):
        while time.monotonic() < deadline:
            m = self.conn.recv_match(type=types, blocking=True, timeout=min(0.05, max(deadline - time.monotonic(), 0)))
            if m is not None and m.get_srcSystem() == self.target and (cond is None or cond(m)):
                return m
        return None

    def _connect(self) -> None:
        deadline = time.monotonic() + self.connect_timeout
        hb = None
        said = False
        while hb is None and time.monotonic() < deadline:
            self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = self._recv("HEARTBEAT", time.monotonic() + 0.5)
            if hb is None and not said:
                said = True
                print(f"hil client: waiting up to {self.connect_timeout:g} s for a hil bridge at {self.url} ...",
                      file=sys.stderr, flush=True)
        if hb is None:
            raise HilTimeout(f"no hil bridge answered at {self.url} within {self.connect_timeout:g} s: start "
                             f"`tedhr bridge --mode hil --endpoint udpin:HOST:PORT` first (the URL here is "
                             f"udpout:HOST:PORT of that endpoint)")
        for name, value in self._settings():
            pv = self._param(name, lambda: self.mav.param_set_send(  # INT32, byte-wise (as PX4 and the bridge)
                self.target, 1, name.encode(), encode_value(value, PARAM_TYPE_INT32), PARAM_TYPE_INT32),
                tries=5, ok=lambda pv: decode_value(pv.param_value, pv.param_type) == value)
            if pv is None:
                raise HilTimeout(f"the hil bridge did not confirm {name} = {value}")

    def _settings(self) -> tuple[tuple[str, int], ...]:
        """The bridge parameters this client sets at connection and checks before every later run."""
        return (("TEDHR_CTRL", CONTROLLERS.index(self.controller)), ("TEDHR_SCENARIO", SCENARIOS.index(self.scenario)))

    def _param(self, name: str, send, tries: int, ok=lambda pv: True):
        """``send()`` until a PARAM_VALUE of ``name`` that is ``ok`` comes back (each try waits ``timeout``)."""
        for _ in range(tries):
            send()
            pv = self._recv("PARAM_VALUE", time.monotonic() + self.timeout, lambda m: m.param_id.rstrip("\x00") == name)
            if pv is not None and ok(pv):
                return pv
        return None

    def _verify(self) -> None:
        """Before a run: the bridge still flies this client's controller and scenario. The bridge refuses
        such changes from other links while a client is attached; this catches the rest (a change on the
        client's own endpoint during a pause, a bridge restarted with other settings) loudly, instead of a
        run reported as HC that flew FC."""
        for name, want in self._settings():
            pv = self._param(name, lambda: self.mav.param_request_read_send(self.target, 1, name.encode(), -1), tries=3)
            if pv is None:
                raise HilTimeout(f"the hil bridge did not answer a read of {name}")
            got = decode_value(pv.param_value, pv.param_type)
            if got != want:
                raise HilMismatch(f"the hil bridge's {name} is {got:g}, this client set {want} "
                                  f"({self.controller}, scenario {self.scenario}): someone changed it between runs; "
                                  "not flying a run that would be reported under the wrong controller")

    # -- the controller interface --
    def reset(self) -> None:
        if self._runs:  # the first run follows the connection, which has just set them
            self._verify()
        self._runs += 1
        self._last_us: int | None = None
        self._submitted: deque[int] = deque()  # time_usec of the steps submitted, not collected yet

    def get_state(self) -> tuple:
        return ()

    def set_state(self, state: tuple) -> None:
        raise NotImplementedError("the controller state lives in the bridge")

    def step(self, t: float, meas: Measurement, ref: RefSample) -> np.ndarray:
        """One lockstep step: :meth:`submit`, then :meth:`collect`."""
        self.submit(t, meas, ref)
        return self.collect(t)

    def submit(self, t: float, meas: Measurement, ref: RefSample) -> None:
        """Send the step at t (the bridge steps its controller when the state arrives); its u is
        :meth:`collect`'s. Steps may be submitted ahead (in time order) and collected in the same order:
        the bridge answers each state in the order it gets them."""
        if self._ref is not None and _reference_gap(float(t), *self._ref_args, _vector(ref.p), _vector(ref.euler),
                                                    self._mine, self._work):
            raise ValueError(f"reference mismatch at t = {t}: the hil bridge flies scenario {self.scenario!r}")
        t_us = int(round(t * 1e6))
        if self._last_us is not None and t_us <= self._last_us:
            raise ValueError("HilController.step: time must increase within a run (call reset())")
        self._last_us = t_us
        wire = self._wire
        wire_state_into(_vector(meas.p), _vector(meas.v), _vector(meas.q), _vector(meas.omega), wire)
        x = wire.tolist()
        p, v, q, w = x[0:3], x[3:6], x[6:10], x[10:13]
        lat, lon, alt = self.home.enu_to_geodetic((x[1], x[0], -x[2]))  # ENU again, exactly
        # the two messages of a step, re-packed from their attributes (no new message objects)
        lpos, state = self._lpos, self._state
        lpos.time_boot_ms = (t_us // 1000) & 0xFFFFFFFF
        lpos.x, lpos.y, lpos.z = p
        lpos.vx, lpos.vy, lpos.vz = v
        state.time_usec = t_us
        state.attitude_quaternion = q
        state.rollspeed, state.pitchspeed, state.yawspeed = w
        state.lat, state.lon, state.alt = round(lat * 1e7), round(lon * 1e7), round(alt * 1e3)
        state.vx, state.vy, state.vz = (max(-32768, min(32767, round(c * 100))) for c in v)
        # both in one datagram (one wake-up of the bridge per step); mav.send keeps the stream's seq
        mav, col = self.mav, self._collector
        col.buf = bytearray()
        real_file, mav.file = mav.file, col
        try:
            mav.send(lpos)
            mav.send(state)
        finally:
            mav.file = real_file
        self.conn.write(col.buf)
        self._submitted.append(t_us)

    def collect(self, t: float) -> np.ndarray:
        """u of the step at t, the oldest submitted and not collected yet (blocks until the bridge's
        HIL_ACTUATOR_CONTROLS for it arrives)."""
        t_us = int(round(t * 1e6))
        if not self._submitted or self._submitted[0] != t_us:
            raise ValueError(f"HilController.collect: the step at t = {t} s is not the oldest submitted "
                             f"({[s / 1e6 for s in self._submitted]})")
        self._submitted.popleft()
        m = self._await_controls(t_us, time.monotonic() + self.timeout)
        if m is None:
            raise HilTimeout(f"no HIL_ACTUATOR_CONTROLS for t = {t} s within {self.timeout} s")
        self.round_trips += 1
        c = m.controls
        return (np.array(c[0:6]) + np.array(c[6:12])) * self.u_max

    def _await_controls(self, t_us: int, deadline: float):
        """Lean receive path (no recv_match bookkeeping): the answer for ``t_us`` or None."""
        sock = self.conn.port
        fds = [sock]
        target = self.target
        while True:
            for m in self._pending:
                if m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == t_us \
                        and m.get_srcSystem() == target:
                    self._pending = []
                    return m
            self._pending = []
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            r = self._wait.wait(fds, remaining)
            if not r:
                continue
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                continue
            if self.conn.udp_server:
                self.conn.clients.add(addr)
                self.conn.clients_last_alive[addr] = time.time()
            self._pending = decode_datagram(self._decoder, data)

    def close(self) -> None:
        self.conn.close()


__all__ = ["HilController", "HilMismatch", "HilTimeout"]
