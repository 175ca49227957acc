"""The MAVLink bridge: the TedHR controller as PX4-like flight software over MAVLink 2.

Modes
-----
``sitl``: the world (:mod:`tedhr_fmu.mavlink_bridge.backends`: the FMUs or the core) and the
controller run here, at ``rate`` Hz (100) in real time scaled by ``speed``, on the core's one
timeline (:mod:`tedhr_fmu.timeline`, without an end and without delay). Per step k (sim time
t_k = k / rate, wall deadline t0 + t_k / speed): serve incoming MAVLink until the deadline, then
one step of the timeline -- its control side (:class:`~.control_sides.SitlControl`) updates the
flight logic, takes the reference, measures and steps the controller (motors off while
disarmed), its plant side (the world backend) advances to t_k+1 with u held -- and send the
telemetry that is due.
A step more than one period late counts as missed (it still runs: sim time never skips);
after 0.5 s of lateness (a suspended process) the wall clock is re-anchored.

``hil``: only the controller runs, in lockstep: every HIL_STATE_QUATERNION received is one
controller step, answered at once on the same link by HIL_ACTUATOR_CONTROLS with the same
time_usec (wire format: :mod:`tedhr_fmu.mavlink_bridge.hil_service`).

Services
--------
The :class:`Bridge` holds the set-up, the loops, the dispatch of incoming messages and the
control step. Each MAVLink service is a module of its own, handed only the parts it uses
(:mod:`.ports`: the :class:`~tedhr_fmu.mavlink_bridge.outbox.Outbox` it answers through, the
vehicle's set-up and state or a clock, the flight logic, the parameter store, the telemetry);
no service imports this module:

- :mod:`.param_service`: PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET
  (the store itself: :mod:`.parameters`)
- :mod:`.command_service`: COMMAND_LONG / COMMAND_INT (arming, modes, take-off, land, RTL,
  reposition, mission start, message intervals, message requests)
- :mod:`.mission_service`: mission upload, download, clear, set-current, items reached
- :mod:`.offboard_service`: SET_POSITION_TARGET_LOCAL_NED, SET_ATTITUDE_TARGET
- :mod:`.telemetry_service`: the streamed messages and their intervals, HEARTBEAT, SYS_STATUS
  health, AUTOPILOT_VERSION
- :mod:`.hil_service`: HIL lockstep; :mod:`.ftp_service`: MAVFTP NAKs; :mod:`.timesync_service`
- :mod:`.validation`: Refused, the geofence check and altitude frames they share
- :mod:`.ports`: the parts handed to the services (Setup, VehicleState, LoopStats, the Protocols)
"""

from __future__ import annotations

import gc
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from tedhr_fmu.controllers import make_controller
from tedhr_fmu.params import FCGains, HCGains, ParameterError, SensorParams, VehicleParams
from tedhr_fmu.rotations import quat_to_euler
from tedhr_fmu.sensors import exact_measurement
from tedhr_fmu.signals import X_OMEGA, X_P, X_Q, X_V
from tedhr_fmu.timeline import Timeline
from tedhr_fmu.orchestrator.host.frames import Home
from tedhr_fmu.orchestrator.host.wire import LockstepWait, wait_readable

from . import flight as fl
from .backends import make_backends
from .command_service import CommandService
from .control_sides import SitlControl
from .ftp_service import FtpNak
from .hil_service import HilLockstep
from .inbox import DRAIN_BUDGET, Inbox
from .link import Link, ReplayGuard, mavlink
from .mission_service import MissionService
from .offboard_service import OffboardService
from .outbox import Outbox
from .param_service import ParamService
from .parameters import CONTROLLERS, ParamStore
from .ports import LoopStats, Setup, VehicleState
from .telemetry_service import Telemetry
from .timesync_service import Timesync
from .tlog import TlogWriter
from .validation import Refused

DEFAULT_ENDPOINTS = ("udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540")

M = mavlink
U_PROBE_MAX = 10.0
"""A controller change in flight is refused when the new controller, stepped once at the current
state, commands more than this many times u_max (or a non-finite value)."""


def _in_state(name: str, doc: str) -> property:
    """A Bridge attribute that is the field ``name`` of its :class:`~.ports.VehicleState`."""
    return property(lambda self: getattr(self.state, name), lambda self, v: setattr(self.state, name, v), doc=doc)


@dataclass
class BridgeConfig:
    mode: str = "sitl"                       # 'sitl' or 'hil'
    controller: str | None = None            # overrides TEDHR_CTRL when given
    endpoints: tuple[str, ...] = DEFAULT_ENDPOINTS
    speed: float = 1.0                       # sim seconds per wall second
    signing_key: bytes | None = None
    params_file: str | None = None
    home: Home = field(default_factory=Home)
    sysid: int = 1
    compid: int = M.MAV_COMP_ID_AUTOPILOT1
    failsafe_timeout: float | None = None    # overrides COM_DL_LOSS_T
    noise: bool = False                      # sitl: the paper's sensor noise on the feedback
    rate: float = 100.0
    backend: str = "inprocess"
    param_overrides: dict[str, float] = field(default_factory=dict)
    listen_any: bool = False                 # hear every source (docs/security.md); default: the peer only
    tlog: str | None = None                  # every frame in and out to this file (tlog.py)

    def __post_init__(self) -> None:
        if self.mode not in ("sitl", "hil"):
            raise ValueError(f"mode {self.mode!r}; choose sitl or hil")
        if self.controller is not None and self.controller not in CONTROLLERS:
            raise ValueError(f"controller {self.controller!r}; choose one of {', '.join(CONTROLLERS)}")
        if not (math.isfinite(self.speed) and 0.01 <= self.speed <= 1000.0):
            raise ValueError(f"speed {self.speed!r}; allowed [0.01, 1000]")
        if not (1 <= self.sysid <= 255 and 0 <= self.compid <= 255):
            raise ValueError("sysid must be in [1, 255] and compid in [0, 255]")
        if not self.endpoints:
            raise ValueError("at least one endpoint is needed")


class Bridge:
    """One vehicle on one or more MAVLink endpoints. :meth:`run` in the calling thread."""

    def __init__(self, config: BridgeConfig | None = None, vehicle: VehicleParams | None = None,
                 fc_gains: FCGains | None = None, hc_gains: HCGains | None = None) -> None:
        """``vehicle``, ``fc_gains``, ``hc_gains`` (a profile's): the vehicle flown and the defaults of the
        TEDHR_ROT*, FC_* and HC_* parameters (the parameter file and overrides still apply on top)."""
        self.cfg = cfg = config or BridgeConfig()
        self.sysid, self.compid = cfg.sysid, cfg.compid
        overrides = dict(cfg.param_overrides)
        if cfg.controller is not None:
            overrides["TEDHR_CTRL"] = CONTROLLERS.index(cfg.controller)
        if cfg.failsafe_timeout is not None:
            overrides["COM_DL_LOSS_T"] = cfg.failsafe_timeout
        base = vehicle or VehicleParams()
        self.params = ParamStore(cfg.params_file, None, None, fc=fc_gains, hc=hc_gains, vehicle=base)
        for k, v in overrides.items():
            self.params.set(k, v, persist=False)
        self.vehicle = self.params.vehicle(base)  # the layout parameters apply from the start on
        self.dt = 1.0 / cfg.rate
        self.flight = None
        try:  # the core decides first whether the stored gains make a controller at all
            self._probe_controller(self.params.controller(), self.params.fc_gains(), self.params.hc_gains())
        except ParameterError as e:
            where = f"in {cfg.params_file}" if cfg.params_file else "given"
            raise ParameterError(f"the parameters {where} do not make a working controller: {e}; "
                                 f"fix or remove the value") from None
        self.world, self.controller = make_backends(
            cfg.backend, vehicle=self.vehicle, wind=self.params.wind(altitude_home=cfg.home.alt),
            sensors=SensorParams(enabled=cfg.noise), controller=self.params.controller(),
            fc_gains=self.params.fc_gains(), hc_gains=self.params.hc_gains(), rate=cfg.rate)
        self.params.apply = self._apply_params
        self.params.on_change = self._params_changed
        self.u_max = self.vehicle.u_max
        self.flight = fl.FlightLogic(self.params, 0.0, self.world.x.copy())
        self.links: list[Link] = []
        self.tlog = None
        try:
            if cfg.tlog:  # stamped with sim time in sitl (tlog.py)
                self.tlog = TlogWriter(cfg.tlog, (lambda: self.state.t) if cfg.mode == "sitl" else time.monotonic)
            replay = ReplayGuard()  # one replay state for the vehicle, whatever link a frame arrives on
            for i, url in enumerate(cfg.endpoints):
                self.links.append(Link(url, cfg.sysid, cfg.compid, cfg.signing_key, link_id=i,
                                       listen_any=cfg.listen_any, tap=self.tlog and self.tlog.frame, replay=replay))
        except (ValueError, OSError):
            self.close()
            raise
        self._last_step_error = 0.0
        self._hil_wait = LockstepWait()
        self.inbox = Inbox()
        self.stats = LoopStats()
        self.k = 0
        self.state = st = VehicleState(0.0, self.world.x.copy(), np.zeros(6))  # t, x, u: properties below
        self._lock = threading.RLock()
        # the MAVLink services, one module each (see the module docstring), each given its parts
        self.out = out = Outbox(self.links)
        std = SensorParams().std()[:3] if cfg.noise else np.zeros(3)  # the feedback's position noise
        setup = Setup(cfg.mode, cfg.home, cfg.sysid, self.dt, self.u_max, (float(np.hypot(*std[:2])), float(std[2])))
        flight, params, clock = self.flight, self.params, st.now
        self.telemetry = tm = Telemetry(out, setup, st, flight, self.stats, self.links, self.world.applied)
        self.param_service = ParamService(params, out, lambda: self.hil_lockstep.peer_link)
        self.commands = CommandService(out, setup, clock, flight, params, tm, self.param_service.value)
        self.missions = MissionService(out, setup, clock, flight, params, tm)
        self.offboard = OffboardService(out, setup, clock, flight, params)
        self.hil_lockstep = HilLockstep(out, setup, st, self.stats, params, self.controller, tm)
        ftp, timesync = FtpNak(out), Timesync(out, clock)
        # the flight software on the core timeline: sitl, the world backend is its plant side and
        # SitlControl its control side; hil, the simulator outside owns the timeline and each state
        # received is one step of the hil lockstep's control side
        self.sitl = SitlControl(flight, self.world, self.controller, params, out.statustext)
        self.timeline = Timeline(self.world, self.sitl, cfg.rate, 0.0)
        self._handlers: dict[str, Callable] = {
            "HEARTBEAT": _ignore, "PARAM_REQUEST_LIST": self.param_service.on_request_list,
            "PARAM_REQUEST_READ": self.param_service.on_request_read, "PARAM_SET": self.param_service.on_set,
            "COMMAND_LONG": self.commands.on_command_long, "COMMAND_INT": self.commands.on_command_int,
            "SET_POSITION_TARGET_LOCAL_NED": self.offboard.on_position_target,
            "SET_ATTITUDE_TARGET": self.offboard.on_attitude_target,
            "MISSION_COUNT": self.missions.on_count, "MISSION_ITEM_INT": self.missions.on_item,
            "MISSION_ITEM": self.missions.on_item, "MISSION_REQUEST_LIST": self.missions.on_request_list,
            "MISSION_REQUEST_INT": self.missions.on_request, "MISSION_REQUEST": self.missions.on_request,
            "MISSION_CLEAR_ALL": self.missions.on_clear, "MISSION_SET_CURRENT": self.missions.on_set_current,
            "MISSION_ACK": _ignore,
            "TIMESYNC": timesync.on_timesync, "HIL_STATE_QUATERNION": self.hil_lockstep.on_state,
            "LOCAL_POSITION_NED": self.hil_lockstep.on_local_position,
            "FILE_TRANSFER_PROTOCOL": ftp.on_request,
        }
        self._warm_up()
        self._warm_up_controllers()

    # the vehicle state, kept in the VehicleState the telemetry reads and the hil lockstep writes
    t = _in_state("t", "sim time [s]")
    x = _in_state("x", "the state (13: p, v, q, omega; ENU/FLU)")
    u = _in_state("u", "the last command (6) [Hz^2]")

    # ================================================================ set-up
    def _warm_up(self) -> None:
        """Compile the JIT kernels and touch every code path once before real time starts."""
        ref = self.flight.reference(0.0)
        meas = exact_measurement(self.x[X_P], self.x[X_V], self.x[X_Q], self.x[X_OMEGA])
        self.controller.step(0.0, meas, ref)
        self.controller.reset()
        self.flight.ref.position.set_target(0.0, self.x[X_P])
        self.flight.ref.reset(0.0, self.x[X_P], quat_to_euler(self.x[X_Q]) * np.array([0, 0, 1.0]))
        if self.cfg.mode == "sitl":
            self.world.advance(0.0, 0.0, np.zeros(6))  # an empty interval: compiles, changes nothing
            self.world.measure(0.0, self.world.x.copy())
        self.timeline.start()  # the world at its start state, the first control instant next
        for mid in list(self.intervals) + [M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION]:
            msg = self._build(mid, 0.0)
            if msg is not None:
                msg.pack(self.links[0].mav)

    def _warm_up_controllers(self) -> None:
        """Build every other controller once before real time starts. The first FC build imports
        scipy.linalg's Riccati solver and computes the LQR gain: a TEDHR_CTRL change in flight would
        otherwise spend that inside the 100 Hz loop."""
        for name in CONTROLLERS:
            if name != self.controller.name:
                try:
                    self._probe_controller(name, self.params.fc_gains(), self.params.hc_gains())
                except (ParameterError, ImportError):
                    pass  # no such controller here (these gains, no scipy): refused when selected

    def _probe_controller(self, name: str, fc: FCGains, hc: HCGains) -> None:
        """ParameterError unless the core builds this controller and, in flight, its first step at
        the current state is finite and within U_PROBE_MAX u_max (a gain that would destabilise)."""
        gains = fc if name == "fc" else hc
        try:
            ctrl = make_controller(name, self.vehicle, gains, self.cfg.rate)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as e:
            raise ParameterError(f"controller {name} cannot be built: {e}") from None
        f = self.flight
        if f is None or not f.armed or self.cfg.mode != "sitl":
            return
        impl = getattr(self.controller, "impl", None)
        if impl is not None and (name == "fc") == (self.controller.name == "fc"):
            ctrl.set_state(impl.get_state())  # in process: start from the live controller's state
        x = self.x
        u = np.asarray(ctrl.step(self.t, exact_measurement(x[X_P], x[X_V], x[X_Q], x[X_OMEGA]),
                                 f.reference(self.t)), dtype=float)
        if not np.all(np.isfinite(u)) or np.abs(u).max() > U_PROBE_MAX * self.vehicle.u_max:
            raise ParameterError(f"in flight, {name} with these gains would command u = "
                                 f"{np.abs(u).max():.3g} Hz^2 (> {U_PROBE_MAX:g} u_max) now")

    def _apply_params(self, groups: set[str], trial: dict[str, float]) -> None:
        """ParamStore's apply hook: re-configure with the trial values before they are stored; a
        failure restores the running configuration and refuses the value (ParameterError)."""
        if groups & {"fc", "hc", "ctrl"}:
            name, fc, hc = self.params.controller(trial), self.params.fc_gains(trial), self.params.hc_gains(trial)
            self._probe_controller(name, fc, hc)
            try:
                self.controller.configure(name, fc, hc)
            except Exception as e:  # noqa: BLE001 - an FMU failure, whatever its type
                try:
                    self.controller.configure(self.params.controller(), self.params.fc_gains(),
                                              self.params.hc_gains())
                except Exception:  # noqa: BLE001 - the control step's guard fails safe from here
                    pass
                raise ParameterError(f"controller re-configuration failed: {e}") from None
        if "wind" in groups and hasattr(self.world, "set_wind"):
            self.world.set_wind(self.params.wind(trial, altitude_home=self.cfg.home.alt))

    def _params_changed(self, groups: set[str]) -> None:
        if "bridge" in groups:
            self.flight.apply_limits()
            self.hil_lockstep.follow_scenario()

    # ================================================================ loops
    def run(self, duration: float | None = None, stop: threading.Event | None = None,
            wall_limit: float | None = None) -> LoopStats:
        """Run until ``duration`` sim seconds more, ``stop`` is set or ``wall_limit`` wall seconds pass."""
        stop = stop or threading.Event()
        wall_end = time.monotonic() + wall_limit if wall_limit is not None else math.inf
        try:
            if self.cfg.mode == "sitl":
                self._sitl_loop(duration, stop, wall_end)
            else:
                self._hil_loop(duration, stop, wall_end)
        finally:
            self.stats.bad_frames = sum(link.bad for link in self.links)
        return self.stats

    def close(self) -> None:
        for link in getattr(self, "links", ()):
            link.close()
        for keeper in (getattr(self, "tlog", None), self.params, getattr(self, "missions", None)):
            if keeper is not None:  # pending writes (the tlog, the parameter file, the kept lists) reach the disk
                keeper.close()
        for backend in (getattr(self, "world", None), getattr(self, "controller", None)):
            close = getattr(backend, "close", None)
            if close is not None:  # FMU backends: terminate and free the instances now, not at exit
                close()

    def _sitl_loop(self, duration: float | None, stop: threading.Event, wall_end: float) -> None:
        period = self.dt / self.cfg.speed
        gc.collect()
        gc.freeze()  # start-up objects leave the collector's generations: shorter pauses in real time
        k_end = self.k + int(round(duration * self.cfg.rate)) if duration is not None else None
        k0 = self.k
        anchor = time.perf_counter()
        while not stop.is_set() and (k_end is None or self.k < k_end) and time.monotonic() < wall_end:
            deadline = anchor + (self.k - k0) * period
            self._serve_until(deadline)
            late = time.perf_counter() - deadline
            if late > 0.5:
                anchor += late
            self.stats.lateness.append(max(late, 0.0))
            if late > period:
                self.stats.missed += 1
            self._control_step()

    def _hil_loop(self, duration: float | None, stop: threading.Event, wall_end: float) -> None:
        n_end = self.stats.hil_steps + int(round(duration * self.cfg.rate)) if duration is not None else None
        while not stop.is_set() and (n_end is None or self.stats.hil_steps < n_end) \
                and time.monotonic() < wall_end:
            self._serve_until(time.perf_counter() + 0.05, hil=True)
            self._periodic(time.monotonic())

    def _serve_until(self, deadline: float, hil: bool = False) -> None:
        try:
            self._serve(deadline, hil)
        finally:  # the requests held in this window, coalesced: once per step, in a bounded time (inbox.py)
            if self.inbox.held:  # most steps hold none
                wall = time.monotonic()
                self.inbox.drain(lambda link, m: self._dispatch(link, m, wall), time.perf_counter() + DRAIN_BUDGET)

    def _serve(self, deadline: float, hil: bool) -> None:
        by_fd = {link.fileno(): link for link in self.links}
        fds = list(by_fd)
        first = True
        while True:
            remaining = deadline - time.perf_counter()
            if remaining <= 0 and not first:
                return
            first = False
            try:  # hil: poll while the next lockstep state follows within microseconds (LockstepWait)
                ready = (self._hil_wait.wait if hil else wait_readable)(fds, max(remaining, 0.0))
            except (OSError, ValueError):
                return
            wall = time.monotonic()
            for fd in ready:
                link = by_fd[fd]
                for m in link.read(16):
                    if not self.inbox.hold(link, m):  # requests wait, coalesced (inbox.py)
                        self.inbox.drain_sender(link, m, lambda lk, mm: self._dispatch(lk, mm, wall))
                        self._dispatch(link, m, wall)
            if not ready:
                if remaining <= 0:
                    return
                continue
            if hil:
                self._periodic(wall)

    def _dispatch(self, link: Link, m, wall: float) -> None:
        try:
            src_sys, src_comp = m.get_srcSystem(), m.get_srcComponent()
            if src_sys == self.sysid and src_comp == self.compid:
                return  # our own frames coming back
            tgt = getattr(m, "target_system", None)
            if tgt is not None and tgt not in (0, self.sysid):
                return  # addressed to another system
            tc = getattr(m, "target_component", None)
            if tc is not None and tc not in (0, self.compid):
                return
            handler = self._handlers.get(m.get_type())
            if handler is None:
                return
            if tgt == self.sysid or (m.get_type() == "HEARTBEAT" and m.type in (M.MAV_TYPE_GCS,
                                                                               M.MAV_TYPE_ONBOARD_CONTROLLER)):
                self.flight.heard_gcs(wall)
            self.stats.handled += 1
            with self._lock:
                handler(link, m, wall)
        except Exception as e:  # noqa: BLE001 - nothing a peer sends may stop the loop
            self.stats.bad_frames += 1
            self.out.statustext(M.MAV_SEVERITY_WARNING, f"ignored {m.get_type()}: {type(e).__name__}", link)

    def _control_step(self) -> None:
        """One control step on the timeline (the flight software at t_k, then the world to t_k+1)."""
        wall = time.monotonic()
        with self._lock:
            self.sitl.wall = wall
            tl = self.timeline
            try:
                _, _, self.u, _, _ = tl.control()
                tl.advance()
            except Exception as e:  # noqa: BLE001 - the loop never exits on a failing backend
                if wall - self._last_step_error > 1.0:
                    self._last_step_error = wall
                    self.out.statustext(M.MAV_SEVERITY_CRITICAL, f"step failed: {type(e).__name__}: {e}"[:50])
            self.k += 1  # the loop's pace; a failed step leaves the world where it is
            self.stats.steps += 1
            self.t = tl.t
            self.x = np.asarray(self.world.x, dtype=float).copy()
            self.telemetry.send_due(self.t)
            self._periodic(wall)

    # ================================================================ outgoing
    # (the loop's own STATUSTEXTs and telemetry; the services send through self.out)
    def _build(self, mid: int, t: float):
        """Telemetry message ``mid`` from the current state at time ``t`` (None if not built here)."""
        return self.telemetry.build(mid, t)

    @property
    def intervals(self) -> dict[int, float]:
        """The telemetry intervals [s] by message id (0: off)."""
        return self.telemetry.intervals

    def _periodic(self, wall: float) -> None:
        """After each step (hil: each read): HEARTBEAT when due, the parameter writer's error, the
        flight logic's messages, MISSION_ITEM_REACHED, queued PARAM_VALUEs, mission upload retries."""
        self.telemetry.send_heartbeat(wall)
        self.param_service.report_save_error()
        for sev, text in self.flight.messages:
            self.out.statustext(sev, text)
        self.flight.messages.clear()
        self.missions.report_reached()
        self.param_service.send_queued()
        self.missions.retry_upload(wall)


def _ignore(link: Link, m, wall: float) -> None:
    """HEARTBEAT (heard, counted as the GCS's by the dispatch) and MISSION_ACK: nothing to answer."""


__all__ = ["Bridge", "BridgeConfig", "LoopStats", "DEFAULT_ENDPOINTS", "Refused"]
