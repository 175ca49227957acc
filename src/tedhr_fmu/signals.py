"""Every signal of the closed loop, once: its name, size, unit and place in a vector.

The loop passes flat float64 vectors between its parts (docs/design.md §5, §9). Each vector is a
:class:`Layout`: an ordered tuple of :class:`Signal`. The FMU slaves declare their variables from
these layouts, the SSP connects them by these names, the master and the bridge read them by these
slices, and the recorded series takes its CSV columns from :data:`SERIES`. Nothing else writes a
signal's size or position by hand.

Frames (docs/design.md §2): world ENU, body FLU, quaternions ``[eta, eps1, eps2, eps3]`` body to
world, ZYX Euler angles ``[phi, theta, psi]``, rotor inputs as squared spin rates [Hz^2].
"""

from __future__ import annotations

from typing import NamedTuple


class Signal(NamedTuple):
    """One named signal: ``size`` scalars of ``unit`` ("1" when dimensionless)."""

    name: str
    size: int
    unit: str
    description: str


class Layout:
    """An ordered group of signals laid out back to back in one flat vector."""

    def __init__(self, *signals: Signal) -> None:
        self.signals = tuple(signals)
        self.slices: dict[str, slice] = {}
        at = 0
        for s in self.signals:
            if s.name in self.slices:
                raise ValueError(f"signal {s.name!r} twice in one layout")
            self.slices[s.name] = slice(at, at + s.size)
            at += s.size
        self.size = at

    def __iter__(self):
        return iter(self.signals)

    def __len__(self) -> int:
        return len(self.signals)

    def __getitem__(self, name: str) -> slice:
        return self.slices[name]

    def __add__(self, other: "Layout") -> "Layout":
        return Layout(*self.signals, *other.signals)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.signals)

    def pairs(self) -> list[tuple[str, int]]:
        """``[(name, size), ...]``."""
        return [(s.name, s.size) for s in self.signals]

    def scalars(self) -> list[str]:
        """The FMI structured scalar names in vector order: ``p[1], p[2], p[3], ..., rho``."""
        return [n for s in self.signals for n in scalar_names(s.name, s.size)]

    def renamed(self, mapping: dict[str, str]) -> "Layout":
        """The same layout with some signals under other names (e.g. a controller's inputs)."""
        return Layout(*(s._replace(name=mapping.get(s.name, s.name)) for s in self.signals))


def scalar_names(name: str, size: int) -> list[str]:
    """``name`` for a scalar, ``name[1]`` .. ``name[size]`` otherwise (FMI 2.0 structured naming)."""
    return [name] if size == 1 else [f"{name}[{i + 1}]" for i in range(size)]


STATE = Layout(
    Signal("p", 3, "m", "position, world ENU"),
    Signal("v", 3, "m/s", "velocity, world ENU"),
    Signal("q", 4, "1", "attitude quaternion body->world [eta, eps1, eps2, eps3]"),
    Signal("omega", 3, "rad/s", "angular velocity, body FLU"),
)
"""The plant's state x (eq:dyn): what the delayed sample carries to the sensors."""

X_P, X_V, X_Q, X_OMEGA = (STATE[n] for n in ("p", "v", "q", "omega"))
"""Slices of a state vector x (and of every vector that starts with it: the plant's outputs)."""

PLANT_OUTPUTS = STATE + Layout(
    Signal("euler", 3, "rad", "ZYX Euler angles [phi, theta, psi]"),
    Signal("f_aero", 3, "N", "aerodynamic force at the current state and wind, world ENU"),
    Signal("u_applied", 6, "Hz2", "saturated input acting on the vehicle"),
)
"""The plant FMU's outputs, in the order ``dynamics.plant_outputs`` writes them (25 values)."""

INPUT = Layout(Signal("u", 6, "Hz2", "squared rotor spin rates (unbounded; the plant saturates)"))

WIND = Layout(
    Signal("wind", 3, "m/s", "wind velocity, world ENU"),
    Signal("rho", 1, "kg/m3", "air density"),
)
"""The wind FMU's outputs: the wind at the vehicle and the air density."""

PLANT_SIDE = PLANT_OUTPUTS + WIND
"""What a plant side returns after each interval: the plant outputs at its end and the wind and
density that were held over it (29 values)."""

MEASUREMENT = Layout(
    Signal("p_m", 3, "m", "measured position, world ENU"),
    Signal("v_m", 3, "m/s", "measured velocity, world ENU"),
    Signal("euler_m", 3, "rad", "measured ZYX Euler angles"),
    Signal("q_m", 4, "1", "measured quaternion (of euler_m)"),
    Signal("omega_m", 3, "rad/s", "measured body angular velocity"),
)
"""The sensors' outputs, in the order ``sensors.measurement_vector`` writes them (16 values)."""

REFERENCE = Layout(
    Signal("p_r", 3, "m", "reference position, world ENU"),
    Signal("v_r", 3, "m/s", "reference velocity"),
    Signal("a_r", 3, "m/s2", "reference acceleration"),
    Signal("j_r", 3, "m/s3", "reference jerk"),
    Signal("euler_r", 3, "rad", "reference ZYX Euler angles"),
    Signal("euler_r_dot", 3, "rad/s", "reference Euler angle rates"),
    Signal("euler_r_ddot", 3, "rad/s2", "reference Euler angle accelerations"),
    Signal("q_r", 4, "1", "reference quaternion"),
    Signal("omega_r", 3, "rad/s", "reference body rate W(euler_r) euler_r_dot"),
    Signal("omega_r_dot", 3, "rad/s2", "reference body angular acceleration"),
)
"""The reference's outputs, in the field order of ``references.RefSample`` (31 values)."""

CONTROLLER_INPUTS = MEASUREMENT.renamed(
    {"p_m": "p", "v_m": "v", "euler_m": "euler", "q_m": "q", "omega_m": "omega"}) + REFERENCE
"""A controller FMU's inputs: the measurement (under the plant's names) then the reference."""

TIME = Layout(Signal("t", 1, "s", "time of the control instant t_k"))

SERIES = Layout(
    *TIME,
    *(STATE.signals[:3]),
    PLANT_OUTPUTS.signals[4],            # euler
    STATE.signals[3],                    # omega
    REFERENCE.signals[0], REFERENCE.signals[4], REFERENCE.signals[7],   # p_r, euler_r, q_r
    *INPUT,
    PLANT_OUTPUTS.signals[6],            # u_applied
    *WIND,
    PLANT_OUTPUTS.signals[5],            # f_aero
    MEASUREMENT.signals[0], MEASUREMENT.signals[1], MEASUREMENT.signals[2], MEASUREMENT.signals[4],
)
"""The recorded columns of a flight at every control instant t_k: the true state and its Euler
angles, the reference, the commanded and applied input, the wind held over the last interval, the
aerodynamic force, and the measurement the controller saw (the CSV files' columns)."""

SERIES_SOURCES = ((PLANT_SIDE, ("p", "v", "q", "euler", "omega", "wind", "rho", "f_aero")),
                  (MEASUREMENT, ("p_m", "v_m", "euler_m", "omega_m")),
                  (REFERENCE, ("p_r", "euler_r", "q_r")))
"""Where the columns of :data:`SERIES` come from at t_k, besides t, u and u_applied: the plant side's
outputs, the measurement and the reference (the one table both drivers record from)."""


def units() -> dict[str, str]:
    """Signal name -> unit, over every layout above (dimensionless signals included as "1")."""
    out: dict[str, str] = {}
    for layout in (PLANT_SIDE, INPUT, MEASUREMENT, REFERENCE, TIME):
        for s in layout:
            out[s.name] = s.unit
    return out


__all__ = ["Signal", "Layout", "scalar_names", "STATE", "X_P", "X_V", "X_Q", "X_OMEGA", "PLANT_OUTPUTS", "INPUT", "WIND", "PLANT_SIDE",
           "MEASUREMENT", "REFERENCE", "CONTROLLER_INPUTS", "TIME", "SERIES", "SERIES_SOURCES", "units"]
