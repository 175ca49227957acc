"""Units of the FMU variables and the FMI 2.0 UnitDefinitions that declare them.

One table, :data:`UNITS`, maps every unit string used by the FMUs to its SI base-unit
exponents (FMI 2.0 ``BaseUnit``: kg, m, s, A, K, mol, cd, rad, factor, offset) and its
optional display units. :data:`VARIABLE_UNITS` maps a variable's base name (the name
without ``[i]``) to its unit; names missing there (quaternions, gains, flags) are
dimensionless and get no ``unit`` attribute.
"""

from __future__ import annotations

import math
import re

from tedhr_fmu import signals

D2R = math.pi / 180.0

# unit -> (BaseUnit attributes, {display unit: factor}); display value = factor * value
UNITS: dict[str, tuple[dict[str, float], dict[str, float]]] = {
    "s": ({"s": 1}, {}),
    "m": ({"m": 1}, {}),
    "m2": ({"m": 2}, {}),
    "m/s": ({"m": 1, "s": -1}, {}),
    "m/s2": ({"m": 1, "s": -2}, {}),
    "m/s3": ({"m": 1, "s": -3}, {}),
    "rad": ({"rad": 1}, {"deg": 1.0 / D2R}),
    "rad/s": ({"rad": 1, "s": -1}, {"deg/s": 1.0 / D2R}),
    "rad/s2": ({"rad": 1, "s": -2}, {"deg/s2": 1.0 / D2R}),
    "deg": ({"rad": 1, "factor": D2R}, {}),
    "deg2": ({"rad": 2, "factor": D2R ** 2}, {}),
    "deg2/s2": ({"rad": 2, "s": -2, "factor": D2R ** 2}, {}),
    "m2/s2": ({"m": 2, "s": -2}, {}),
    "ft": ({"m": 1, "factor": 0.3048}, {}),
    "Hz": ({"s": -1}, {}),
    "Hz2": ({"s": -2}, {}),
    "N": ({"kg": 1, "m": 1, "s": -2}, {}),
    "N/Hz2": ({"kg": 1, "m": 1}, {}),
    "N/m": ({"kg": 1, "s": -2}, {}),
    "N.s/m": ({"kg": 1, "s": -1}, {}),
    "1/s": ({"s": -1}, {}),
    "1/s2": ({"s": -2}, {}),
    "kg": ({"kg": 1}, {}),
    "kg.m2": ({"kg": 1, "m": 2}, {}),
    "kg/m3": ({"kg": 1, "m": -3}, {}),
}

VARIABLE_UNITS: dict[str, str] = {
    # signals: their units are defined with them (tedhr_fmu.signals); quaternions are dimensionless
    **{name: unit for name, unit in signals.units().items() if unit != "1"},
    "p_start": "m", "v_start": "m/s", "omega_start": "rad/s",
    # VehicleParams
    "mass": "kg", "tilt_alpha": "rad", "tilt_beta": "rad", "arm_length": "m", "inertia": "kg.m2",
    "c_f": "N/Hz2", "c_tau_ratio": "m", "rotor_azimuth_offset": "rad", "spin_min": "Hz", "spin_max": "Hz",
    "area_lateral": "m2", "area_upper": "m2", "gravity": "m/s2",
    # TimingParams
    "max_step": "s", "rate": "Hz",
    # WindParams
    "w20": "m/s", "z0_ft": "ft", "direction_deg": "deg", "h_min_ft": "ft", "airspeed_min": "m/s",
    "gust_start": "s", "gust_length": "s", "gust_amplitude": "m/s", "altitude_home": "m",
    # SensorParams
    "var_p": "m2", "var_euler_deg": "deg2", "var_v": "m2/s2", "var_omega_deg": "deg2/s2",
    # reference (CircleWithTakeoff)
    "radius": "m", "height": "m", "period": "s", "t_takeoff": "s",
    # HCGains
    "k_pp": "N/m", "k_pd": "N.s/m", "k_delta": "1/s", "k_q": "1/s", "k_att": "1/s2", "k_rate": "1/s",
}

_INDEX = re.compile(r"\[\d+\]$")


def base_name(name: str) -> str:
    """``p[2]`` -> ``p``."""
    return _INDEX.sub("", name)


def unit_of(name: str) -> str | None:
    """The unit of an FMU variable, or None when it is dimensionless."""
    return VARIABLE_UNITS.get(base_name(name))


def indexed(name: str, n: int) -> list[str]:
    """Structured scalar names ``name[1]`` .. ``name[n]`` (FMI 2.0 structured naming)."""
    return [f"{name}[{i + 1}]" for i in range(n)]
