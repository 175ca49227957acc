"""The MAVLink bridge: the TedHR controller as PX4-like flight software over MAVLink 2.

Modes
-----
``sitl``: the world (core Plant + WindField, :mod:`tedhr_fmu.mavlink_bridge.backends`) and the
controller run here, at ``rate`` Hz (100) in real time scaled by ``speed``. Per step k
(sim time t_k = k / rate, wall deadline t0 + t_k / speed): serve incoming MAVLink until the
deadline, then update the flight logic, take the reference, step the controller (motors off
while disarmed), advance the world by 1/rate with u held, and send the telemetry that is due.
A step more than one period late counts as missed (it still runs: sim time never skips);
after 0.5 s of lateness (a suspended process) the wall clock is re-anchored.

``hil``: only the controller runs, in lockstep: every HIL_STATE_QUATERNION received is one
controller step, answered at once on the same link by HIL_ACTUATOR_CONTROLS with the same
time_usec. The reference is the scenario's (``TEDHR_SCENARIO``, core ``make_reference``).
A state whose time_usec is not after the previous one starts a new run (controller reset).

HIL wire format (both directions NED/FRD, converted here):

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

import gc
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from tedhr_fmu import __version__
from tedhr_fmu.controllers import make_controller
from tedhr_fmu.params import FCGains, HCGains, ParameterError, SensorParams, VehicleParams
from tedhr_fmu.references import make_reference
from tedhr_fmu.rotations import quat_to_euler
from tedhr_fmu.sensors import exact_measurement

from . import flight as fl
from .backends import make_backends
from .frames import Home, enu_to_ned, euler_ned, flu_to_frd, ned_to_enu, quat_enu_to_ned, quat_ned_to_enu, \
    frd_to_flu, yaw_enu_to_ned, yaw_ned_to_enu
from .link import Link, mavlink, wait_readable
from .parameters import CONTROLLERS, PARAM_TYPE_REAL32, ParamStore, decode_value

DEFAULT_ENDPOINTS = ("udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540")

M = mavlink
# default telemetry intervals [s of sim time] (HEARTBEAT: 1 s of wall time)
DEFAULT_INTERVALS = {
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 0.02,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0.02,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.03,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    M.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.5,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 0.1,
    M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: 0.1,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
}

SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
           | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
           | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | M.MAV_SYS_STATUS_GEOFENCE | M.MAV_SYS_STATUS_PREARM_CHECK)
# health bits that depend on the state: pre-arm checks pass / geofence not breached (as PX4)
STATE_HEALTH = M.MAV_SYS_STATUS_GEOFENCE | M.MAV_SYS_STATUS_PREARM_CHECK
U_PROBE_MAX = 10.0
"""A controller change in flight is refused when the new controller, stepped once at the current
state, commands more than this many times u_max (or a non-finite value)."""
CTRL_FAILURES_MAX = 3
"""Consecutive failed controller steps (after recovery attempts) before the motors are stopped."""

CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)

# SET_POSITION_TARGET type_mask bits
POS_BITS, VEL_BITS, ACC_BITS = (1, 2, 4), (8, 16, 32), (64, 128, 256)
FORCE_BIT, YAW_BIT, YAW_RATE_BIT = 512, 1024, 2048
ATT_IGNORE_BIT = 128
RELATIVE_FRAMES = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
AMSL_FRAMES = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)


# MAVFTP (mavlink.io "File Transfer Protocol"): opcodes and error codes used by the NAK answers
FTP_TERMINATE_SESSION, FTP_RESET_SESSIONS, FTP_ACK, FTP_NAK = 1, 2, 128, 129
FTP_PATH_OPS = (3, 4, 6, 8, 9, 10, 11, 12, 13, 14)   # list, open RO, create, remove, mkdir, rmdir, open WO, ...
FTP_SESSION_OPS = (5, 7, 15)                         # read, write, burst read: need an open session
FTP_ERR_INVALID_SESSION, FTP_ERR_UNKNOWN_COMMAND, FTP_ERR_FILE_NOT_FOUND = 4, 7, 10


class Refused(Exception):
    """A command or set-point refused; the text goes out as STATUSTEXT."""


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


@dataclass
class LoopStats:
    lateness: list[float] = field(default_factory=list)   # [s] per step (sitl)
    missed: int = 0
    steps: int = 0
    hil_steps: int = 0
    bad_frames: int = 0
    handled: int = 0

    def summary(self) -> dict[str, float]:
        lat = np.asarray(self.lateness) if self.lateness else np.zeros(1)
        return {"steps": self.steps, "missed": self.missed, "median_ms": float(np.median(lat) * 1e3),
                "p99_ms": float(np.percentile(lat, 99) * 1e3), "max_ms": float(lat.max() * 1e3),
                "hil_steps": self.hil_steps, "bad_frames": self.bad_frames, "handled": self.handled}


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
        try:
            for i, url in enumerate(cfg.endpoints):
                self.links.append(Link(url, cfg.sysid, cfg.compid, cfg.signing_key, link_id=i,
                                       listen_any=cfg.listen_any))
        except ValueError:
            self.close()
            raise
        self._ctrl_failures = 0
        self._last_step_error = 0.0
        self.stats = LoopStats()
        self.k = 0
        self.t = 0.0
        self.u = np.zeros(6)
        self.x = self.world.x.copy()
        self.intervals = dict(DEFAULT_INTERVALS)
        self._next_due = {mid: 0.0 for mid in self.intervals}
        self._next_heartbeat = 0.0
        self._param_queue: list[tuple[Link, int]] = []
        self._upload: dict[str, Any] | None = None
        self._mission_raw: list = []
        self._lock = threading.RLock()
        self._last_reject_note = 0.0
        self._last_rejects = 0
        self._hil_last_t: float | None = None
        self._hil_lpos = None
        self._hil_scenario = self.params.scenario()
        self._hil_ref = make_reference(self._hil_scenario)
        self._uid = int.from_bytes(b"TEDHR" + bytes([cfg.sysid, 0, 0]), "little")
        self._handlers: dict[str, Callable] = {
            "HEARTBEAT": self._on_heartbeat, "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read, "PARAM_SET": self._on_param_set,
            "COMMAND_LONG": self._on_command_long, "COMMAND_INT": self._on_command_int,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target,
            "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
            "MISSION_COUNT": self._on_mission_count, "MISSION_ITEM_INT": self._on_mission_item,
            "MISSION_ITEM": self._on_mission_item, "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_REQUEST_INT": self._on_mission_request, "MISSION_REQUEST": self._on_mission_request,
            "MISSION_CLEAR_ALL": self._on_mission_clear, "MISSION_SET_CURRENT": self._on_mission_set_current,
            "MISSION_ACK": lambda link, m, wall: None,
            "TIMESYNC": self._on_timesync, "HIL_STATE_QUATERNION": self._on_hil_state,
            "LOCAL_POSITION_NED": self._on_hil_lpos,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
        }
        self._warm_up()

    # ================================================================ set-up
    def _warm_up(self) -> None:
        """Compile the JIT kernels and touch every code path once before real time starts."""
        ref = self.flight.reference(0.0)
        meas = exact_measurement(self.x[0:3], self.x[3:6], self.x[6:10], self.x[10:13])
        self.controller.step(0.0, meas, ref)
        self.controller.reset()
        self.flight.ref.position.set_target(0.0, self.x[0:3])
        self.flight.ref.reset(0.0, self.x[0:3], quat_to_euler(self.x[6:10]) * np.array([0, 0, 1.0]))
        if self.cfg.mode == "sitl":
            self.world.advance(0.0, 0.0, np.zeros(6))  # dt = 0: compiles, changes nothing
            self.world.measure()
        for mid in list(self.intervals) + [M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION]:
            msg = self._build(mid, 0.0)
            if msg is not None:
                msg.pack(self.links[0].mav)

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
        u = np.asarray(ctrl.step(self.t, exact_measurement(x[0:3], x[3:6], x[6:10], x[10:13]),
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
            if self.params.scenario() != self._hil_scenario:  # 0.4 ms: only when it changed
                self._hil_scenario = self.params.scenario()
                self._hil_ref = make_reference(self._hil_scenario)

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
        self.params.close()  # pending parameter file writes reach the disk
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

    def _fds(self):
        return [link.fileno() for link in self.links]

    def _serve_until(self, deadline: float, hil: bool = False) -> None:
        fds = self._fds()
        by_fd = {link.fileno(): link for link in self.links}
        first = True
        while True:
            remaining = deadline - time.perf_counter()
            if remaining <= 0 and not first:
                return
            first = False
            try:  # hil: spin briefly, the next lockstep state follows within microseconds
                ready = wait_readable(fds, max(remaining, 0.0), spin=0.002 if hil else 0.0)
            except (OSError, ValueError):
                return
            if not ready:
                if remaining <= 0:
                    return
                continue
            wall = time.monotonic()
            for fd in ready:
                link = by_fd[fd]
                for m in link.read(16):
                    self._dispatch(link, m, wall)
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
            self._statustext(M.MAV_SEVERITY_WARNING, f"ignored {m.get_type()}: {type(e).__name__}", link)

    def _control_step(self) -> None:
        wall = time.monotonic()
        with self._lock:
            t = self.k * self.dt
            try:
                self._step_world(t, wall)
            except Exception as e:  # noqa: BLE001 - the loop never exits on a failing backend
                if wall - self._last_step_error > 1.0:
                    self._last_step_error = wall
                    self._statustext(M.MAV_SEVERITY_CRITICAL, f"step failed: {type(e).__name__}: {e}"[:50])
            self.k += 1
            self.stats.steps += 1
            self.t = self.k * self.dt
            self.x = np.asarray(self.world.x, dtype=float).copy()
            self._telemetry(self.t)
            self._periodic(wall)

    def _step_world(self, t: float, wall: float) -> None:
        self.flight.update(t, wall, self.world.x)
        if self.flight.armed and self.flight.need_controller_reset:
            self.controller.reset()
            self.flight.need_controller_reset = False
        ref = self.flight.reference(t)
        if self.flight.armed:
            meas = self.world.measure()
            try:
                u = np.asarray(self.controller.step(t, meas, ref), dtype=float)
                error = None if np.all(np.isfinite(u)) else "output not finite"
            except Exception as e:  # noqa: BLE001 - an FMU error status, a singular matrix, ...
                u, error = None, f"{type(e).__name__}: {e}"
            if error is None:
                self._ctrl_failures = 0
            else:
                u = self._controller_failed(t, error)
        else:
            u = np.zeros(6)
        self.u = u
        self.world.advance(t, self.dt, u)

    def _controller_failed(self, t: float, error: str) -> np.ndarray:
        """A failed controller step in flight: re-configure the controller from the stored (last
        accepted) parameters and fail safe -- hold, then land, as on link loss -- holding the last
        command for this step; after CTRL_FAILURES_MAX failures in a row, stop the motors."""
        self._ctrl_failures += 1
        if self._ctrl_failures >= CTRL_FAILURES_MAX:
            self.flight.disarm(t, force=True)
            self._statustext(M.MAV_SEVERITY_EMERGENCY, f"controller failed {self._ctrl_failures}x: motors stopped")
            self._ctrl_failures = 0
            return np.zeros(6)
        self._statustext(M.MAV_SEVERITY_CRITICAL, f"controller failed: {error}"[:50])
        try:  # fresh internal states too: the failed ones may be non-finite
            self.controller.configure(self.params.controller(), self.params.fc_gains(), self.params.hc_gains())
            self.controller.reset()
        except Exception:  # noqa: BLE001 - counted: the next failure stops the motors
            pass
        self.flight.fail_safe(t, "controller failure")
        u = np.asarray(self.u, dtype=float)
        return u if np.all(np.isfinite(u)) else np.zeros(6)

    # ================================================================ outgoing
    def _send(self, msg, link: Link | None = None) -> None:
        for lk in ([link] if link is not None else self.links):
            lk.send(msg)

    def _statustext(self, severity: int, text: str, link: Link | None = None) -> None:
        self._send(M.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:50]), link)

    def _ack(self, link: Link, m, command: int, result: int) -> None:
        self._send(M.MAVLink_command_ack_message(command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()),
                   link)

    def _boot_ms(self, t: float) -> int:
        return int(round(t * 1000.0)) & 0xFFFFFFFF

    def base_mode(self) -> int:
        bm = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        main = self.flight.mode[0]
        if main in (fl.MAIN_AUTO, fl.MAIN_OFFBOARD):
            bm |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if main == fl.MAIN_AUTO:
            bm |= M.MAV_MODE_FLAG_AUTO_ENABLED
        if self.flight.armed or self.cfg.mode == "hil":
            bm |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if self.cfg.mode == "hil":
            bm |= M.MAV_MODE_FLAG_HIL_ENABLED
        return bm

    def heartbeat(self):
        f = self.flight
        status = M.MAV_STATE_CRITICAL if f.failsafe else (M.MAV_STATE_ACTIVE if f.armed else M.MAV_STATE_STANDBY)
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_HEXAROTOR, M.MAV_AUTOPILOT_PX4, self.base_mode(),
                                           fl.custom_mode(*f.mode), status, 3)

    def _build(self, mid: int, t: float):
        x = self.x
        ms = self._boot_ms(t)
        if mid == M.MAVLINK_MSG_ID_ATTITUDE:
            e = euler_ned(x[6:10])
            w = flu_to_frd(x[10:13])
            return M.MAVLink_attitude_message(ms, e[0], e[1], e[2], w[0], w[1], w[2])
        if mid == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q = quat_enu_to_ned(x[6:10])
            w = flu_to_frd(x[10:13])
            return M.MAVLink_attitude_quaternion_message(ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2], [0.0] * 4)
        if mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            p, v = enu_to_ned(x[0:3]), enu_to_ned(x[3:6])
            return M.MAVLink_local_position_ned_message(ms, p[0], p[1], p[2], v[0], v[1], v[2])
        if mid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = self.cfg.home.enu_to_geodetic(x[0:3])
            v = enu_to_ned(x[3:6])
            hdg = math.degrees(yaw_enu_to_ned(quat_to_euler(x[6:10])[2])) % 360.0
            return M.MAVLink_global_position_int_message(
                ms, _r(lat * 1e7), _r(lon * 1e7), _r(alt * 1e3), _r(x[2] * 1e3),
                _r(v[0] * 100), _r(v[1] * 100), _r(v[2] * 100), _r(hdg * 100) % 36000)
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            h = self.cfg.home
            return M.MAVLink_home_position_message(int(round(h.lat * 1e7)), int(round(h.lon * 1e7)),
                                                   int(round(h.alt * 1e3)), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                                   0.0, 0.0, 0.0, int(t * 1e6))
        if mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, self.flight.landed_state)
        if mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            lat = self.stats.lateness[-100:]
            load = int(min(1000, 1000 * (np.mean(lat) if lat else 0.0) / self.dt))
            f = self.flight
            health = SENSORS & ~STATE_HEALTH
            if f.armed or f.can_arm():        # PX4: the pre-arm bit is healthy when arming would pass
                health |= M.MAV_SYS_STATUS_PREARM_CHECK
            if not f.fence_breached:
                health |= M.MAV_SYS_STATUS_GEOFENCE
            # no battery model: a full pack (16.8 V, 4S) that does not drain
            return M.MAVLink_sys_status_message(SENSORS, SENSORS, health, load, 16800, -1, 100, 0,
                                                min(65535, self.stats.bad_frames + sum(lk.bad for lk in self.links)),
                                                0, 0, 0, 0)
        if mid == M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
            ua = self.world.applied(self.u) if self.cfg.mode == "sitl" else np.clip(self.u, 0, self.u_max)
            pwm = [int(round(1000 + 1000 * math.sqrt(max(ui, 0.0) / self.u_max))) if self.flight.armed or
                   self.cfg.mode == "hil" else 900 for ui in ua]
            return M.MAVLink_servo_output_raw_message(int(t * 1e6) & 0xFFFFFFFF, 0, *pwm, 0, 0)
        if mid == M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS:
            ua = self.world.applied(self.u) if self.cfg.mode == "sitl" else self.u
            return M.MAVLink_actuator_output_status_message(int(t * 1e6), 6, list(map(float, ua)) + [0.0] * 26)
        if mid == M.MAVLINK_MSG_ID_MISSION_CURRENT:
            f = self.flight
            state = (M.MISSION_STATE_NO_MISSION if not f.mission else
                     M.MISSION_STATE_COMPLETE if f.mission_done else  # PX4: after the last item
                     M.MISSION_STATE_ACTIVE if f.mode == (fl.MAIN_AUTO, fl.SUB_MISSION) else M.MISSION_STATE_NOT_STARTED)
            return M.MAVLink_mission_current_message(f.mission_seq, len(f.mission), state, 0)
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            major, minor, patch = (int(s) for s in (__version__.split(".") + ["0", "0"])[:3])
            sw = (major << 24) | (minor << 16) | (patch << 8) | 0xFF
            return M.MAVLink_autopilot_version_message(CAPABILITIES, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                       0, 0, self._uid)
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return self.heartbeat()
        return None

    def _telemetry(self, t: float) -> None:
        for mid, interval in self.intervals.items():
            if interval > 0 and t + 1e-9 >= self._next_due.get(mid, 0.0):
                msg = self._build(mid, t)
                if msg is not None:
                    self._send(msg)
                self._next_due[mid] = max(self._next_due.get(mid, 0.0) + interval, t)

    def _periodic(self, wall: float) -> None:
        if wall >= self._next_heartbeat:
            self._next_heartbeat = wall + 1.0
            self._send(self.heartbeat())
            rejects = sum(lk.signing.reject_count + lk.signing.badsig_count for lk in self.links)
            if rejects > self._last_rejects:
                self._statustext(M.MAV_SEVERITY_WARNING,
                                 f"signing: refused {rejects - self._last_rejects} frame(s)")
                self._last_rejects = rejects
        if self.params.save_error is not None:  # the writer thread failed: say so, the values stay applied
            self._statustext(M.MAV_SEVERITY_WARNING, f"params file: {self.params.save_error}"[:50])
            self.params.save_error = None
        for sev, text in self.flight.messages:
            self._statustext(sev, text)
        self.flight.messages.clear()
        for seq in self.flight.reached:
            self._send(M.MAVLink_mission_item_reached_message(seq))
        self.flight.reached.clear()
        for _ in range(min(len(self._param_queue), 12)):
            link, i = self._param_queue.pop(0)
            self._send(self._param_value(i), link)
        up = self._upload
        if up is not None and wall - up["wall"] > 1.0:
            if up["retries"] >= 5:
                self._statustext(M.MAV_SEVERITY_WARNING, "mission upload timed out", up["link"])
                self._send(M.MAVLink_mission_ack_message(up["sys"], up["comp"], M.MAV_MISSION_OPERATION_CANCELLED),
                           up["link"])
                self._upload = None
            else:
                up["retries"] += 1
                up["wall"] = wall
                self._request_item(up)

    # ================================================================ parameters
    def _param_value(self, i: int):
        d = self.params.defs[i]
        return M.MAVLink_param_value_message(d.name.encode(), self.params.wire_value(d.name), d.mav_type,
                                             len(self.params.defs), i)

    def _on_param_request_list(self, link, m, wall) -> None:
        self._param_queue = [e for e in self._param_queue if e[0] is not link]
        self._param_queue += [(link, i) for i in range(len(self.params.defs))]

    def _param_name(self, raw) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "replace")
        return raw.split("\x00", 1)[0].strip()

    def _on_param_request_read(self, link, m, wall) -> None:
        name = self._param_name(m.param_id)
        if 0 <= m.param_index < len(self.params.defs):
            self._send(self._param_value(m.param_index), link)
        elif name in self.params.index:
            self._send(self._param_value(self.params.index[name]), link)
        else:
            self._statustext(M.MAV_SEVERITY_WARNING, f"unknown parameter {name}"[:50], link)

    def _on_param_set(self, link, m, wall) -> None:
        name = self._param_name(m.param_id)
        if name not in self.params.index:
            self._statustext(M.MAV_SEVERITY_WARNING, f"PARAM_SET: unknown parameter {name}"[:50], link)
            return
        d = self.params.by_name[name]
        ptype = int(m.param_type)
        value = decode_value(m.param_value, ptype)  # byte-wise integers (PX4); REAL32 as is
        try:
            if not d.integer and ptype != PARAM_TYPE_REAL32:
                raise ParameterError(f"{name} is a REAL32 parameter, sent as type {ptype}")
            self.params.set(name, value)
        except ParameterError as e:  # refused: nothing stored, nothing applied
            self._statustext(M.MAV_SEVERITY_WARNING, f"{name} refused: {e}"[:50], link)
            if len(str(e)) > 40:
                self._statustext(M.MAV_SEVERITY_INFO, str(e)[-50:], link)
        self._send(self._param_value(self.params.index[name]))

    # ================================================================ commands
    def _on_command_long(self, link, m, wall) -> None:
        p = [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7]
        self._command(link, m, m.command, p, None, wall)

    def _on_command_int(self, link, m, wall) -> None:
        p = [m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z]
        self._command(link, m, m.command, p, m.frame, wall)

    def _command(self, link, m, cmd: int, p: list, frame: int | None, wall: float) -> None:
        try:
            result = self._execute(link, m, cmd, p, frame, wall)
        except Refused as e:
            self._statustext(M.MAV_SEVERITY_WARNING, str(e)[:50], link)
            result = M.MAV_RESULT_DENIED
        except (ValueError, OverflowError) as e:  # a NaN or huge param where an integer is needed
            self._statustext(M.MAV_SEVERITY_WARNING, f"command {cmd}: bad parameter ({e})"[:50], link)
            result = M.MAV_RESULT_DENIED
        except _AlreadyAcked:
            return
        self._ack(link, m, cmd, result)

    def _check(self, ok_reason: tuple[bool, str]) -> int:
        ok, reason = ok_reason
        if not ok:
            raise Refused(reason)
        return M.MAV_RESULT_ACCEPTED

    def _execute(self, link, m, cmd: int, p: list, frame: int | None, wall: float) -> int:
        f, t = self.flight, self.t
        if self.cfg.mode == "hil" and cmd in (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF,
                                              M.MAV_CMD_NAV_LAND, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_MISSION_START,
                                              M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_DO_REPOSITION):
            raise Refused("hil mode: the scenario flies the vehicle")
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                return self._check(f.arm(t))
            if p[0] == 0.0:
                return self._check(f.disarm(t, force=(p[1] == fl.FORCE_DISARM_MAGIC)))
            raise Refused(f"arm/disarm: param1 {p[0]!r} is neither 1 nor 0")
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            alt = self._altitude(p[6], frame)
            if alt is None:
                alt = self.params["MIS_TAKEOFF_ALT"]
            yaw = yaw_ned_to_enu(math.radians(p[3])) if _finite(p[3]) else math.nan
            return self._check(f.takeoff(t, alt, yaw))
        if cmd == M.MAV_CMD_NAV_LAND:
            xy = None
            if frame is not None and (p[4] != 0 or p[5] != 0):
                xy = self.cfg.home.geodetic_to_enu(p[4] * 1e-7, p[5] * 1e-7, self.cfg.home.alt)[:2]
            elif frame is None and _finite(p[4]) and _finite(p[5]) and (p[4] != 0 or p[5] != 0):
                xy = self.cfg.home.geodetic_to_enu(p[4], p[5], self.cfg.home.alt)[:2]
            if xy is not None:
                self._check_geofence(np.array([xy[0], xy[1], 1.0]))
            return self._check(f.land(t, xy))
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._check(f.rtl(t))
        if cmd == M.MAV_CMD_DO_SET_MODE:
            if not (int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                raise Refused("set mode: only PX4 custom modes (base mode bit 1)")
            if not (_finite(p[1]) and _finite(p[2])):
                raise Refused("set mode: main/sub mode not finite")
            return self._check(f.set_mode(t, wall, (int(p[1]), int(p[2]) if int(p[1]) == fl.MAIN_AUTO else 0)))
        if cmd == M.MAV_CMD_MISSION_START:
            seq = int(p[0]) if _finite(p[0]) and 0 <= p[0] < max(len(f.mission), 1) else f.mission_seq
            return self._check(f.start_mission(t, seq))
        if cmd == M.MAV_CMD_DO_REPOSITION:
            if frame is not None:
                lat, lon = p[4] * 1e-7, p[5] * 1e-7
                valid_xy = p[4] != 0 or p[5] != 0
            else:
                lat, lon = p[4], p[5]
                valid_xy = _finite(lat) and _finite(lon)
            cur = f.ref.position(t)[0]
            target = cur.copy()
            if valid_xy:
                target[:2] = self.cfg.home.geodetic_to_enu(lat, lon, self.cfg.home.alt)[:2]
            alt = self._altitude(p[6], frame)
            if alt is not None:
                target[2] = alt
            self._check_geofence(target)
            yaw = yaw_ned_to_enu(math.radians(p[3])) if _finite(p[3]) else math.nan
            return self._check(f.goto(t, target, yaw))
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid, us = int(p[0]), p[1]
            if not _finite(us) or mid not in DEFAULT_INTERVALS:
                raise Refused(f"message interval: message {mid} not streamed here")
            self.intervals[mid] = (DEFAULT_INTERVALS[mid] if us == 0 else (0.0 if us < 0 else us * 1e-6))
            if 0 < self.intervals[mid] < self.dt:
                self.intervals[mid] = self.dt
            self._next_due[mid] = self.t
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0])
            iv = self.intervals.get(mid)
            us = -1 if iv == 0 else (0 if iv is None else int(iv * 1e6))
            self._send(M.MAVLink_message_interval_message(mid, us), link)
            return M.MAV_RESULT_ACCEPTED
        if cmd in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            mid = M.MAVLINK_MSG_ID_AUTOPILOT_VERSION if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES else int(p[0])
            if mid == M.MAVLINK_MSG_ID_PARAM_VALUE and _finite(p[1]) and 0 <= p[1] < len(self.params.defs):
                self._send(self._param_value(int(p[1])), link)
                return M.MAV_RESULT_ACCEPTED
            msg = self._build(mid, self.t)
            if msg is None:
                raise Refused(f"request message: {mid} not available")
            self._ack(link, m, cmd, M.MAV_RESULT_ACCEPTED)  # ack first, then the message (as PX4)
            self._send(msg, link)
            raise _AlreadyAcked()
        return M.MAV_RESULT_UNSUPPORTED

    def _altitude(self, value: float, frame: int | None) -> float | None:
        """Altitude above home [m] of a command's altitude field; None when not given (NaN)."""
        if not _finite(value):
            return None
        if frame is None or frame in AMSL_FRAMES:
            return float(value) - self.cfg.home.alt
        if frame in RELATIVE_FRAMES:
            return float(value)
        raise Refused(f"frame {frame} not supported for altitudes")

    def _check_geofence(self, p_enu: np.ndarray) -> None:
        if np.hypot(p_enu[0], p_enu[1]) > self.params["GF_MAX_HOR_DIST"]:
            raise Refused(f"set-point {np.hypot(p_enu[0], p_enu[1]):.0f} m from home > GF_MAX_HOR_DIST")
        if not (0.0 <= p_enu[2] <= self.params["GF_MAX_VER_DIST"]):
            raise Refused(f"set-point altitude {p_enu[2]:.1f} m outside [0, GF_MAX_VER_DIST]")

    # ================================================================ offboard
    def _refuse_setpoint(self, link, m, text: str) -> None:
        """No ack exists for set-points: STATUSTEXT plus COMMAND_ACK(command = message id, DENIED)."""
        self._statustext(M.MAV_SEVERITY_WARNING, text[:50], link)
        self._ack(link, m, m.get_msgId(), M.MAV_RESULT_DENIED)

    def _on_set_position_target(self, link, m, wall) -> None:
        if self.cfg.mode == "hil":
            return
        tm = m.type_mask
        if m.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
            return self._refuse_setpoint(link, m, f"set-point frame {m.coordinate_frame}: only LOCAL_NED (1)")
        if (tm & FORCE_BIT) and (tm & (64 | 128 | 256)) != (64 | 128 | 256):
            return self._refuse_setpoint(link, m, "set-point: force set-points not supported")

        def pick(values, bits):
            return np.array([v if not (tm & b) else np.nan for v, b in zip(values, bits)], dtype=float)

        p_ned = pick((m.x, m.y, m.z), POS_BITS)
        v_ned = pick((m.vx, m.vy, m.vz), VEL_BITS)
        a_ned = pick((m.afx, m.afy, m.afz), ACC_BITS)
        for arr, bits, name in ((p_ned, POS_BITS, "position"), (v_ned, VEL_BITS, "velocity"),
                                (a_ned, ACC_BITS, "acceleration")):
            used = np.array([not (tm & b) for b in bits])
            if np.any(used & ~np.isfinite(arr)):
                return self._refuse_setpoint(link, m, f"set-point: {name} not finite")
        yaw = m.yaw if not (tm & YAW_BIT) else math.nan
        yaw_rate = m.yaw_rate if not (tm & YAW_RATE_BIT) else math.nan
        if (not (tm & YAW_BIT) and not _finite(m.yaw)) or (not (tm & YAW_RATE_BIT) and not _finite(m.yaw_rate)):
            return self._refuse_setpoint(link, m, "set-point: yaw/yaw rate not finite")
        p, v, a = ned_to_enu(p_ned), ned_to_enu(v_ned), ned_to_enu(a_ned)
        prm = self.params
        cur = self.flight.ref.position(self.t)[0]
        pc = np.where(np.isfinite(p), p, cur)
        try:
            if np.any(np.isfinite(p)):
                self._check_geofence(pc)
        except Refused as e:
            return self._refuse_setpoint(link, m, str(e))
        if np.hypot(*np.nan_to_num(v[:2])) > prm["MPC_XY_VEL_MAX"] + 1e-6 or abs(np.nan_to_num(v[2])) > \
                prm["MPC_Z_VEL_MAX"] + 1e-6:
            return self._refuse_setpoint(link, m, "set-point: speed above MPC_XY/Z_VEL_MAX")
        if np.max(np.abs(np.nan_to_num(a))) > prm["MPC_ACC_HOR"] + 1e-6:
            return self._refuse_setpoint(link, m, "set-point: acceleration above MPC_ACC_HOR")
        if _finite(yaw_rate) and abs(yaw_rate) > math.radians(90.0):
            return self._refuse_setpoint(link, m, "set-point: |yaw rate| above 90 deg/s")
        self.flight.offboard_setpoint(self.t, wall, p, v, a,
                                      yaw_ned_to_enu(yaw) if _finite(yaw) else math.nan,
                                      -yaw_rate if _finite(yaw_rate) else math.nan)

    def _on_set_attitude_target(self, link, m, wall) -> None:
        if self.cfg.mode == "hil":
            return
        if m.type_mask & ATT_IGNORE_BIT:
            return self._refuse_setpoint(link, m, "attitude set-point: body rates only not supported")
        q = np.asarray(m.q, dtype=float)
        n = float(np.linalg.norm(q)) if np.all(np.isfinite(q)) else math.nan
        if not (_finite(n) and 0.9 <= n <= 1.1):
            return self._refuse_setpoint(link, m, "attitude set-point: quaternion not unit")
        e = quat_to_euler(quat_ned_to_enu(q / n))
        tilt = math.radians(self.params["TEDHR_TILT_MAX"])
        if abs(e[0]) > tilt + 1e-6 or abs(e[1]) > tilt + 1e-6:
            return self._refuse_setpoint(link, m, "attitude set-point: roll/pitch above TEDHR_TILT_MAX")
        self.flight.attitude_setpoint(self.t, wall, e)

    # ================================================================ missions
    def _on_mission_count(self, link, m, wall) -> None:
        if getattr(m, "mission_type", 0) != M.MAV_MISSION_TYPE_MISSION:
            self._send(M.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(),
                                                     M.MAV_MISSION_UNSUPPORTED, m.mission_type), link)
            return
        if m.count == 0:
            self.flight.set_mission([])
            self._mission_raw = []
            self._send(M.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(),
                                                     M.MAV_MISSION_ACCEPTED), link)
            return
        if m.count > 500:
            self._send(M.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(),
                                                     M.MAV_MISSION_NO_SPACE), link)
            return
        self._upload = {"link": link, "sys": m.get_srcSystem(), "comp": m.get_srcComponent(), "count": m.count,
                        "items": [], "raw": [], "wall": wall, "retries": 0, "int": True}
        self._request_item(self._upload)

    def _request_item(self, up) -> None:
        seq = len(up["items"])
        if up["int"]:
            msg = M.MAVLink_mission_request_int_message(up["sys"], up["comp"], seq)
        else:
            msg = M.MAVLink_mission_request_message(up["sys"], up["comp"], seq)
        self._send(msg, up["link"])

    def _on_mission_item(self, link, m, wall) -> None:
        up = self._upload
        if up is None or link is not up["link"] or m.get_srcSystem() != up["sys"]:
            return
        if m.seq != len(up["items"]):
            self._request_item(up)
            return
        is_int = m.get_type() == "MISSION_ITEM_INT"
        lat = m.x * 1e-7 if is_int else m.x
        lon = m.y * 1e-7 if is_int else m.y
        try:
            if not (_finite(lat) and _finite(lon)):
                raise Refused("latitude/longitude not finite")
            item = self._mission_item(m.command, m.frame, m.param1, m.param2, m.param4, lat, lon, m.z,
                                      has_xy=(m.x != 0 or m.y != 0), seq=m.seq)
        except Refused as e:
            self._statustext(M.MAV_SEVERITY_WARNING, f"mission item {m.seq}: {e}"[:50], link)
            code = M.MAV_MISSION_UNSUPPORTED if "command" in str(e) else M.MAV_MISSION_INVALID
            self._send(M.MAVLink_mission_ack_message(up["sys"], up["comp"], code), link)
            self._upload = None
            return
        up["items"].append(item)
        up["raw"].append((m.frame, m.command, m.param1, m.param2, m.param3, m.param4,
                          int(round(lat * 1e7)), int(round(lon * 1e7)), m.z))
        up["wall"], up["retries"] = wall, 0
        if len(up["items"]) < up["count"]:
            self._request_item(up)
            return
        self.flight.set_mission(up["items"])
        self._mission_raw = up["raw"]
        self._upload = None
        self._send(M.MAVLink_mission_ack_message(up["sys"], up["comp"], M.MAV_MISSION_ACCEPTED), link)
        self._statustext(M.MAV_SEVERITY_INFO, f"mission accepted: {len(up['items'])} items", link)

    def _mission_item(self, cmd, frame, p1, p2, p4, lat, lon, z, has_xy: bool, seq: int = 1) -> fl.MissionItem:
        h = self.cfg.home
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:  # no position: any frame (QGC and MAVSDK send MAV_FRAME_MISSION)
            if not _finite(p1) or int(p1) not in (0, 1, 2, 3):
                raise Refused(f"change speed: speed type {p1!r}; 0-1 horizontal, 2-3 vertical")
            if not _finite(p2):
                raise Refused("change speed: speed not finite")
            # PX4: -1 (any negative) is "no change"; a speed above the parameter is capped by it
            return fl.MissionItem("speed", speed=float(p2) if p2 > 0 else math.nan, vertical=int(p1) >= 2)
        if cmd in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LOITER_TIME,
                   M.MAV_CMD_NAV_LOITER_UNLIM) and not _finite(z):
            raise Refused("altitude not finite")
        if frame in RELATIVE_FRAMES:
            alt = z
        elif frame in AMSL_FRAMES:
            alt = z - h.alt
        elif frame == M.MAV_FRAME_MISSION and cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            alt = math.nan
        else:
            raise Refused(f"frame {frame} not supported")
        p = np.full(3, np.nan)
        if has_xy and _finite(lat) and _finite(lon):
            p[:2] = h.geodetic_to_enu(lat, lon, h.alt)[:2]
        if _finite(alt):
            p[2] = alt
        yaw = yaw_ned_to_enu(math.radians(p4)) if _finite(p4) else math.nan
        if seq == 0 and cmd == M.MAV_CMD_NAV_WAYPOINT and np.all(np.isfinite(p)) \
                and np.hypot(p[0], p[1]) <= 1.0 and p[2] < 0.2:
            # QGC WPL 110 files (MAVProxy's `wp save`, Mission Planner) carry home as row 0, and
            # MAVProxy uploads it as item 0. PX4 keeps no special home item: it is a waypoint where
            # the vehicle stands, reached at once. Here too: kept (download returns it), not flown.
            return fl.MissionItem("home", p, yaw)
        if cmd == M.MAV_CMD_NAV_WAYPOINT:
            item = fl.MissionItem("waypoint", p, yaw, max(float(p1), 0.0) if _finite(p1) else 0.0,
                                  float(p2) if _finite(p2) and p2 > 0 else 0.3)
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            if not (_finite(alt) and alt >= 0.2):
                raise Refused("takeoff altitude below 0.2 m")
            item = fl.MissionItem("takeoff", np.array([np.nan, np.nan, alt]), yaw)
        elif cmd == M.MAV_CMD_NAV_LAND:
            item = fl.MissionItem("land", np.array([p[0], p[1], np.nan]))
            if np.all(np.isfinite(p[:2])):
                self._check_geofence(np.array([p[0], p[1], 1.0]))
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            item = fl.MissionItem("rtl")
        elif cmd == M.MAV_CMD_NAV_LOITER_TIME:
            item = fl.MissionItem("loiter", p, yaw, max(float(p1), 0.0) if _finite(p1) else 0.0)
        elif cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
            item = fl.MissionItem("loiter", p, yaw, math.inf)
        else:
            raise Refused(f"command {cmd} not supported")
        if cmd in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_LOITER_UNLIM):
            chk = np.where(np.isfinite(p), p, [0.0, 0.0, 1.0])
            self._check_geofence(chk)
            if np.isfinite(p[2]) and p[2] < 0.2:
                raise Refused("waypoint below 0.2 m")
        return item

    def _on_mission_request_list(self, link, m, wall) -> None:
        if getattr(m, "mission_type", 0) != M.MAV_MISSION_TYPE_MISSION:
            self._send(M.MAVLink_mission_count_message(m.get_srcSystem(), m.get_srcComponent(), 0, m.mission_type),
                       link)
            return
        self._send(M.MAVLink_mission_count_message(m.get_srcSystem(), m.get_srcComponent(), len(self._mission_raw)),
                   link)

    def _on_mission_request(self, link, m, wall) -> None:
        if not (0 <= m.seq < len(self._mission_raw)):
            self._send(M.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(),
                                                     M.MAV_MISSION_INVALID_SEQUENCE), link)
            return
        fr, cmd, p1, p2, p3, p4, x, y, z = self._mission_raw[m.seq]
        cur = 1 if m.seq == self.flight.mission_seq else 0
        if m.get_type() == "MISSION_REQUEST_INT":
            msg = M.MAVLink_mission_item_int_message(m.get_srcSystem(), m.get_srcComponent(), m.seq, fr, cmd, cur, 1,
                                                     p1, p2, p3, p4, x, y, z)
        else:
            msg = M.MAVLink_mission_item_message(m.get_srcSystem(), m.get_srcComponent(), m.seq, fr, cmd, cur, 1,
                                                 p1, p2, p3, p4, x * 1e-7, y * 1e-7, z)
        self._send(msg, link)

    def _on_mission_clear(self, link, m, wall) -> None:
        self.flight.set_mission([])
        self._mission_raw = []
        self._send(M.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(), M.MAV_MISSION_ACCEPTED),
                   link)

    def _on_mission_set_current(self, link, m, wall) -> None:
        if 0 <= m.seq < len(self.flight.mission):
            self.flight.mission_seq = m.seq
            if self.flight.mode == (fl.MAIN_AUTO, fl.SUB_MISSION) and self.flight.armed:
                self.flight.start_mission(self.t, m.seq)
        self._send(self._build(M.MAVLINK_MSG_ID_MISSION_CURRENT, self.t), link)

    # ================================================================ misc
    def _on_heartbeat(self, link, m, wall) -> None:
        pass

    def _on_ftp(self, link, m, wall) -> None:
        """MAVFTP is not served (no file system): every request gets the NAK a server without the
        file would send, at once, so that clients (MAVProxy's parameter fetch tries
        @PARAM/param.pck first) fall back to the message protocols instead of timing out."""
        pl = bytes(m.payload)
        seq, session, opcode = int.from_bytes(pl[0:2], "little"), pl[2], pl[3]
        if opcode in (FTP_TERMINATE_SESSION, FTP_RESET_SESSIONS):
            reply, size, error = FTP_ACK, 0, 0
        else:
            reply, size = FTP_NAK, 1
            error = (FTP_ERR_FILE_NOT_FOUND if opcode in FTP_PATH_OPS else
                     FTP_ERR_INVALID_SESSION if opcode in FTP_SESSION_OPS else FTP_ERR_UNKNOWN_COMMAND)
        out = bytearray(251)
        out[0:2] = ((seq + 1) & 0xFFFF).to_bytes(2, "little")
        out[2], out[3], out[4], out[5] = session, reply, size, opcode
        out[12] = error
        self._send(M.MAVLink_file_transfer_protocol_message(0, m.get_srcSystem(), m.get_srcComponent(), list(out)),
                   link)

    def _on_timesync(self, link, m, wall) -> None:
        if m.tc1 == 0:
            self._send(M.MAVLink_timesync_message(int(self.t * 1e9), m.ts1), link)

    # ================================================================ HIL
    def _on_hil_lpos(self, link, m, wall) -> None:
        if self.cfg.mode == "hil":
            self._hil_lpos = m

    def _on_hil_state(self, link, m, wall) -> None:
        if self.cfg.mode != "hil":
            return
        t_us = int(m.time_usec)
        q_ned = np.asarray(m.attitude_quaternion, dtype=float)
        nq = float(np.linalg.norm(q_ned))
        if not (np.all(np.isfinite(q_ned)) and 0.5 < nq < 1.5):
            self._statustext(M.MAV_SEVERITY_WARNING, "HIL state refused: bad quaternion", link)
            return
        lp = self._hil_lpos
        if lp is not None and lp.time_boot_ms == (t_us // 1000) & 0xFFFFFFFF:
            p = ned_to_enu((lp.x, lp.y, lp.z))
            v = ned_to_enu((lp.vx, lp.vy, lp.vz))
        else:
            p = self.cfg.home.geodetic_to_enu(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)
            v = ned_to_enu((m.vx * 0.01, m.vy * 0.01, m.vz * 0.01))
        q = quat_ned_to_enu(q_ned / nq)
        w = frd_to_flu((m.rollspeed, m.pitchspeed, m.yawspeed))
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(w))):
            self._statustext(M.MAV_SEVERITY_WARNING, "HIL state refused: not finite", link)
            return
        t = t_us * 1e-6
        if self._hil_last_t is None or t <= self._hil_last_t:
            self.controller.reset()
        self._hil_last_t = t
        meas = exact_measurement(p, v, q, w)
        ref = self._hil_ref.sample(t)
        u = self.controller.step(t, meas, ref)
        c = u / self.u_max
        hi = c.astype(np.float32)
        lo = (c - hi.astype(np.float64)).astype(np.float32)
        controls = [float(x) for x in hi] + [float(x) for x in lo] + [0.0] * 4
        self._send(M.MAVLink_hil_actuator_controls_message(t_us, controls, self.base_mode(), 1), link)
        self.u = u
        self.x = np.concatenate([p, v, q, w])
        self.t = t
        self.stats.hil_steps += 1
        self._telemetry(wall)  # hil: telemetry on the wall clock, whatever the lockstep pace


class _AlreadyAcked(Exception):
    pass


def _finite(x) -> bool:
    try:
        return math.isfinite(float(x))
    except (TypeError, ValueError):
        return False


def _r(v: float) -> int | float:
    """Rounded to an int (NaN and inf stay floats); Link.send clamps to the wire type's range
    (inf saturates, NaN becomes 0) when a value does not pack."""
    v = float(v)
    return int(round(v)) if math.isfinite(v) else v


__all__ = ["Bridge", "BridgeConfig", "LoopStats", "DEFAULT_ENDPOINTS", "Refused"]
