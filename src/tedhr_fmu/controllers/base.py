"""The uniform controller interface.

A controller is built from vehicle parameters and gains, has ``reset()``, and one step
``step(t, meas, ref) -> u``: at time t [s], from the measured state ``meas``
(:class:`~tedhr_fmu.sensors.Measurement`) and the reference ``ref``
(:class:`~tedhr_fmu.references.RefSample`), the unbounded squared spin rates u [Hz^2]
(the plant saturates). It is called at ``rate`` Hz; internal states advance by 1/rate
inside each step.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from .._jit import jit
from ..references import RefSample
from ..sensors import Measurement
from ..signals import CONTROLLER_INPUTS, MEASUREMENT


class Controller(Protocol):
    rate: float

    def reset(self) -> None: ...

    def step(self, t: float, meas: Measurement, ref: RefSample) -> np.ndarray: ...

    def get_state(self) -> tuple: ...

    def set_state(self, state: tuple) -> None: ...


# The controller FMU's input/output vector: signals.CONTROLLER_INPUTS (the measurement, then the
# reference), then u (6). The *_io_step kernels of hc and fc step on it in one compiled call.
IO_OK, IO_HOLD, IO_NOT_FINITE = 0, 1, 2
"""Return codes of the controllers' ``*_io_step``: u written; the q or q_r input is no unit quaternion
(nothing stepped, u unchanged); u computed into the scratch but not finite (io unchanged)."""
IO_MEAS, IO_REF, IO_U = 0, MEASUREMENT.size, CONTROLLER_INPUTS.size
_IO_Q, _IO_QR = CONTROLLER_INPUTS["q"].start, CONTROLLER_INPUTS["q_r"].start


@jit
def _norm4(q: np.ndarray, at: int) -> float:
    return math.sqrt(q[at] * q[at] + q[at + 1] * q[at + 1] + q[at + 2] * q[at + 2] + q[at + 3] * q[at + 3])


@jit
def io_attitudes(io: np.ndarray, tol: float) -> bool:
    """The measured q and the reference q_r in ``io`` are both of norm 1 within ``tol``."""
    return abs(_norm4(io, _IO_Q) - 1.0) <= tol and abs(_norm4(io, _IO_QR) - 1.0) <= tol


@jit
def io_put_u(io: np.ndarray, u: np.ndarray) -> int:
    """Copy u (6,) into ``io``'s output when every value is finite (IO_OK), else leave it (IO_NOT_FINITE)."""
    for i in range(6):
        if not math.isfinite(u[i]):
            return IO_NOT_FINITE
    for i in range(6):
        io[IO_U + i] = u[i]
    return IO_OK
