"""What the bridge hands its services: the small objects they share and the interfaces they call.

Each MAVLink service (``*_service.py``) and the sitl control side receive, as constructor
arguments, only the parts they use -- the :class:`Sender` to answer on, the :class:`Setup` of the
vehicle, the :class:`VehicleState` or a :data:`Clock`, the flight logic, the parameter store,
a :data:`StatusText` sink -- and never the :class:`~tedhr_fmu.mavlink_bridge.bridge.Bridge`
itself: no service imports ``bridge.py``, so that the bridge depends on its services and not
the other way round, and a service can be built and exercised on its own (tests do).

The Protocols say which methods a service calls on a part; the bridge's objects
(:class:`~.outbox.Outbox`, :class:`~.telemetry_service.Telemetry`) satisfy them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from tedhr_fmu.orchestrator.host.frames import Home

Clock = Callable[[], float]
"""The vehicle's sim time [s] now (the clock every outgoing message is stamped with)."""

StatusText = Callable[[int, str], None]
"""``statustext(severity, text)``: a STATUSTEXT on every link (MAV_SEVERITY_*, cut to 50 characters)."""


class Sender(Protocol):
    """Where a service sends: one message to the link a request came in on (or to all, ``link``
    None), a STATUSTEXT, a COMMAND_ACK (:class:`~.outbox.Outbox`)."""

    def send(self, msg, link=None) -> None: ...

    def statustext(self, severity: int, text: str, link=None) -> None: ...

    def ack(self, link, m, command: int, result: int) -> None: ...


class TelemetryPort(Protocol):
    """What the other services ask of the telemetry (:class:`~.telemetry_service.Telemetry`)."""

    def build(self, mid: int, t: float):
        """Message ``mid`` from the current state at sim time ``t``; None if it is not built."""

    def set_interval(self, mid: int, us: float) -> None: ...

    def send_interval(self, mid: int, link) -> None: ...

    def base_mode(self) -> int: ...

    def send_due(self, t: float) -> None: ...


@dataclass(frozen=True)
class Setup:
    """What does not change while the bridge runs: its mode ('sitl' or 'hil'), home, system id,
    control period ``dt`` [s], the vehicle's ``u_max`` [Hz^2] (full rotor speed) and the standard
    deviation [m] of the position the controller is fed, horizontal and vertical (``pos_std``: 0
    without ``--noise``; GPS_RAW_INT's accuracies)."""

    mode: str
    home: Home
    sysid: int
    dt: float
    u_max: float
    pos_std: tuple[float, float] = (0.0, 0.0)


@dataclass
class VehicleState:
    """The vehicle as the bridge knows it: sim time ``t`` [s], state ``x`` (13, ENU/FLU) and the
    last command ``u`` (6, Hz^2). Written by the bridge's control step (sitl) or the hil lockstep,
    read by the telemetry."""

    t: float = 0.0
    x: np.ndarray = field(default_factory=lambda: np.array([0.0] * 6 + [1.0] + [0.0] * 6))
    u: np.ndarray = field(default_factory=lambda: np.zeros(6))

    def now(self) -> float:
        """The sim time: a :data:`Clock`."""
        return self.t


@dataclass
class LoopStats:
    """The loops' counters (the telemetry reports lateness and bad frames in SYS_STATUS)."""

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
