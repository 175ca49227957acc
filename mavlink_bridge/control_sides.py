"""The bridge's flight software as control sides of the core timeline (:mod:`tedhr_fmu.timeline`).

``sitl``: the bridge's world backend is the plant side; :class:`SitlControl` is the control side:
per control instant t_k it updates the flight logic (arming, modes, missions, fail-safes) with the
true state, takes the flight logic's reference, measures the state through the world's sensors
and steps the controller backend (motors off while disarmed). A failing controller step fails
safe (:meth:`SitlControl.failed`). ``hil``: the simulator outside owns the timeline; every
HIL_STATE_QUATERNION is one step of :class:`HilControl` on the state it carries, with the
scenario's reference.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from tedhr_fmu.references import REF_WORK, ref_sample_of
from tedhr_fmu.sensors import measurement_of
from tedhr_fmu.sides import measure_and_reference_into
from tedhr_fmu.signals import MEASUREMENT, REFERENCE

from .link import mavlink as M
from .ports import StatusText

if TYPE_CHECKING:  # annotations only
    from .backends import ControllerBackend, WorldBackend
    from .flight import FlightLogic
    from .parameters import ParamStore

_NO_NOISE_BLOCK, _NO_K = np.zeros((1, 12)), np.zeros(1, dtype=np.int64)  # hil: the exact state, no noise drawn

CTRL_FAILURES_MAX = 3
"""Consecutive failed controller steps (after recovery attempts) before the motors are stopped."""


class SitlControl:
    """The control side in sitl mode: the ``flight`` logic, the ``world`` backend (state and sensors),
    the ``controller`` backend, re-configured from ``params`` after a failure, and ``statustext``
    to say so. ``wall``, set by the bridge before each step, is the wall time of the step (the
    flight logic's link-loss clock)."""

    def __init__(self, flight: FlightLogic, world: WorldBackend, controller: ControllerBackend,
                 params: ParamStore, statustext: StatusText) -> None:
        self.flight, self.world, self.controller, self.params = flight, world, controller, params
        self.statustext = statustext
        self.wall = 0.0
        self.failures = 0
        self.u = np.zeros(6)

    def start(self) -> None:
        self.failures = 0
        self.u = np.zeros(6)

    def step(self, t: float, sample: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        flight, world, controller = self.flight, self.world, self.controller
        flight.update(t, self.wall, world.x)
        if flight.armed and flight.need_controller_reset:
            controller.reset()
            flight.need_controller_reset = False
        ref = flight.reference(t)
        meas = None
        if flight.armed:
            meas = world.measure(t, sample)
            try:
                u = np.asarray(controller.step(t, meas, ref), dtype=float)
                error = None if np.all(np.isfinite(u)) else "output not finite"
            except Exception as e:  # noqa: BLE001 - an FMU error status, a singular matrix, ...
                u, error = None, f"{type(e).__name__}: {e}"
            if error is None:
                self.failures = 0
            else:
                u = self.failed(t, error)
        else:
            u = np.zeros(6)
        self.u = u
        m = (np.concatenate(meas) if meas is not None
             else np.full(MEASUREMENT.size, np.nan))  # disarmed: nothing measured (no noise drawn)
        return u, m, np.concatenate(ref)

    def failed(self, t: float, error: str) -> np.ndarray:
        """A failed controller step in flight: re-configure the controller from the stored (last
        accepted) parameters and fail safe -- hold, then land, as on link loss -- holding the last
        command for this step; after CTRL_FAILURES_MAX failures in a row, stop the motors."""
        prm, ctrl = self.params, self.controller
        self.failures += 1
        if self.failures >= CTRL_FAILURES_MAX:
            self.flight.disarm(t, force=True)
            self.statustext(M.MAV_SEVERITY_EMERGENCY, f"controller failed {self.failures}x: motors stopped")
            self.failures = 0
            return np.zeros(6)
        self.statustext(M.MAV_SEVERITY_CRITICAL, f"controller failed: {error}"[:50])
        try:  # fresh internal states too: the failed ones may be non-finite
            ctrl.configure(prm.controller(), prm.fc_gains(), prm.hc_gains())
            ctrl.reset()
        except Exception:  # noqa: BLE001 - counted: the next failure stops the motors
            pass
        self.flight.fail_safe(t, "controller failure")
        u = np.asarray(self.u, dtype=float)
        return u if np.all(np.isfinite(u)) else np.zeros(6)


class HilControl:
    """The control side in hil mode: the exact measurement of the state received, the scenario's
    reference (``reference``, a core :class:`~tedhr_fmu.references.Reference`), the controller backend.
    The measurement and reference vectors it returns are its own, rewritten in place every step."""

    def __init__(self, controller, reference) -> None:
        self.controller = controller
        # a backend that takes the two vectors as they are (the FMU's: no joining), looked up once, not per step
        self._step_vectors = getattr(controller, "step_vectors", None)
        self.reference = reference
        self.t_last: float | None = None
        self.m = np.empty(MEASUREMENT.size)
        self.r = np.empty(REFERENCE.size)
        self._work = np.empty(REF_WORK)
        self._meas, self._ref = measurement_of(self.m), ref_sample_of(self.r)  # views of m and r

    def start(self) -> None:
        self.controller.reset()

    def step(self, t: float, sample: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.t_last is None or t <= self.t_last:  # a time that does not move on starts a new run
            self.start()
        self.t_last = t
        # the exact measurement and the reference in one compiled call (the loop's, without its noise)
        measure_and_reference_into(t, sample, _NO_NOISE_BLOCK, _NO_K, False, *self.reference.kernel_args(), self.m,
                                   self.r, self._work)
        vectors = self._step_vectors
        u = vectors(t, self.m, self.r) if vectors is not None else self.controller.step(t, self._meas, self._ref)
        return np.asarray(u, dtype=float), self.m, self.r
