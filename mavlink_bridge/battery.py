"""A synthetic flight battery for the telemetry (SYS_STATUS, BATTERY_STATUS): no such battery is simulated.

The plant has no electrical model; ground stations and SDKs still expect a pack that drains. This
is a plausible one, not a measured one: a 4S LiPo of :data:`CAPACITY_AH` whose current is the
rotors' (shaft power goes with the cube of the spin rate, i.e. ``u^1.5`` of the squared spin rate
``u``): ``I = I_AVIONICS + I_ROTOR * sum((u_i / u_max)^1.5)`` while armed (about 30 A in hover
for the paper's 3.5 kg hexarotor, some 20 minutes of hover), nothing while disarmed (so a
vehicle on the ground keeps a full pack). The charge is integrated on the telemetry's clock (sim
time in sitl); the voltage is the open-circuit voltage of the remaining charge (a LiPo cell's
curve, 4.2 V full, 3.3 V empty) less the internal resistance's drop. There is no low-battery
failsafe.
"""

from __future__ import annotations

import math

import numpy as np

CELLS = 4
CAPACITY_AH = 10.0
I_AVIONICS = 0.5          # [A] while armed
I_ROTOR = 45.0            # [A] per rotor at full speed
R_INTERNAL = 0.015        # [ohm] the pack's
_SOC = (0.0, 0.05, 0.1, 0.2, 0.5, 0.8, 0.95, 1.0)
_CELL_V = (3.3, 3.55, 3.65, 3.72, 3.8, 3.95, 4.1, 4.2)  # open-circuit voltage per cell [V]


class Battery:
    """The pack's state: ``consumed_ah``, the last ``current`` [A]; ``step(t, u, u_max, armed)`` per control step."""

    def __init__(self) -> None:
        self.consumed_ah = 0.0
        self.current = 0.0
        self._t: float | None = None

    def step(self, t: float, u: np.ndarray, u_max: float, armed: bool) -> None:
        """Integrate the current since the last step (held) and take the current of the command ``u``
        [Hz^2], each rotor's saturated to [0, u_max] (plain floats: this runs every control step)."""
        if self._t is not None and t > self._t:
            self.consumed_ah = min(CAPACITY_AH, self.consumed_ah + self.current * (t - self._t) / 3600.0)
        self._t = t
        if armed:
            s = 0.0
            for ui in u.tolist():
                r = min(ui / u_max, 1.0)
                if r > 0.0:
                    s += r * math.sqrt(r)
            self.current = I_AVIONICS + I_ROTOR * s
        else:
            self.current = 0.0

    @property
    def remaining(self) -> float:
        """State of charge, 0..1."""
        return max(0.0, 1.0 - self.consumed_ah / CAPACITY_AH)

    @property
    def cell_voltage(self) -> float:
        """[V] per cell, under the present load."""
        return float(np.interp(self.remaining, _SOC, _CELL_V)) - self.current * R_INTERNAL / CELLS

    @property
    def voltage(self) -> float:
        """[V] of the pack, under the present load."""
        return CELLS * self.cell_voltage

    def time_remaining(self) -> int:
        """[s] at the present current; 0 (unknown) while it draws nothing."""
        if self.current <= 0.0:
            return 0
        return int((CAPACITY_AH - self.consumed_ah) / self.current * 3600.0)


__all__ = ["Battery", "CELLS", "CAPACITY_AH"]
