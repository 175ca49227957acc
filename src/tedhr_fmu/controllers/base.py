"""The uniform controller interface.

A controller is built from vehicle parameters and gains, has ``reset()``, and one step
``step(t, meas, ref) -> u``: at time t [s], from the measured state ``meas``
(:class:`~tedhr_fmu.sensors.Measurement`) and the reference ``ref``
(:class:`~tedhr_fmu.references.RefSample`), the unbounded squared spin rates u [Hz^2]
(the plant saturates). It is called at ``rate`` Hz; internal states advance by 1/rate
inside each step.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ..references import RefSample
from ..sensors import Measurement


class Controller(Protocol):
    rate: float

    def reset(self) -> None: ...

    def step(self, t: float, meas: Measurement, ref: RefSample) -> np.ndarray: ...

    def get_state(self) -> tuple: ...

    def set_state(self, state: tuple) -> None: ...
