"""The accepted values of every parameter, by class and field, each with its reason (docs/parameters.md
lists them): :data:`BOUNDS`. :mod:`tedhr_fmu.params` checks every field against it; the type of a field
comes from its annotation there."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

SEED_MAX = 2 ** 31 - 1
"""Largest seed: seeds are FMU parameters, and an FMI 2.0 Integer is 32-bit."""

MAX_DURATION = 3600.0
"""Longest flight [s]: every control step of a flight is recorded in memory and in its CSV."""

MAX_SAMPLES = 360_000
"""Most control steps of one flight (an hour at 100 Hz): the recorded series of
:data:`tedhr_fmu.params.RECORD_COLUMNS` float64 columns then take about 170 MB."""


@dataclass(frozen=True)
class Bound:
    """The accepted values of one parameter: an interval (per component for a vector), or a set
    of ``choices`` for a string, and why. :data:`BOUNDS` holds one for every parameter."""

    lo: float = -math.inf
    hi: float = math.inf
    why: str = ""
    lo_open: bool = False
    hi_open: bool = False
    unit: str = ""
    size: tuple[int, ...] = ()           # allowed lengths of a vector parameter
    choices: tuple[Any, ...] = ()        # the allowed values of a string (or integer) parameter

    def text(self) -> str:
        """The allowed values, e.g. ``(0, 100] kg``."""
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        lb, rb = ("(" if self.lo_open else "["), (")" if self.hi_open else "]")
        return f"{lb}{self.lo:g}, {self.hi:g}{rb}" + (f" {self.unit}" if self.unit else "")

    def contains(self, v: float) -> bool:
        return (math.isfinite(v) and (v > self.lo if self.lo_open else v >= self.lo)
                and (v < self.hi if self.hi_open else v <= self.hi))


_PI2 = math.pi / 2
_SEED = Bound(0, SEED_MAX, "seeds are FMU parameters, and an FMI 2.0 Integer is 32-bit")
_GAIN = ("stable in scenario A at either end of the range, the others at the values of a built-in profile "
         "(legacy-design, or paper where noted)")
_VAR = "a noise standard deviation above 10 (m, deg, m/s, deg/s) swamps any feedback; a variance is >= 0"

BOUNDS: dict[str, dict[str, Bound]] = {
    "VehicleParams": {
        "mass": Bound(0.0, 100.0, "a positive mass up to a heavy-lift multirotor's; a rigid frame with "
                      "quasi-static rotor thrust is no model of anything heavier", lo_open=True, unit="kg"),
        "tilt_alpha": Bound(-_PI2, _PI2, "beyond +-90 deg the spin axis points down", True, True, "rad"),
        "tilt_beta": Bound(-_PI2, _PI2, "beyond +-90 deg the spin axis points down", True, True, "rad"),
        "arm_length": Bound(0.0, 5.0, "a positive arm, at most a 10 m wide vehicle", lo_open=True, unit="m"),
        "inertia": Bound(-100.0, 100.0, "row-major J (or its diagonal), symmetric positive definite; "
                         "100 kg m^2 is a 100 kg point mass 1 m out", unit="kg m^2", size=(3, 9)),
        "c_f": Bound(0.0, 1.0, "positive; 1 N/Hz^2 is 7 kN per rotor at 83.5 Hz, far beyond any propeller",
                     lo_open=True, unit="N/Hz^2"),
        "c_tau_ratio": Bound(0.0, 1.0, "drag torque per thrust; propellers have 0.01 to 0.05 m", unit="m"),
        "spin_min": Bound(0.0, 1000.0, "a spin rate >= 0; 1000 Hz (60000 rpm) is beyond any propeller", unit="Hz"),
        "spin_max": Bound(0.0, 1000.0, "above spin_min; 1000 Hz (60000 rpm) is beyond any propeller",
                          lo_open=True, unit="Hz"),
        "area_lateral": Bound(0.0, 10.0, "a frontal area >= 0 of a vehicle at most 10 m wide", unit="m^2"),
        "area_upper": Bound(0.0, 10.0, "a frontal area >= 0 of a vehicle at most 10 m wide", unit="m^2"),
        "rotor_azimuth_offset": Bound(-math.pi, math.pi, "an angle about z_B; +-pi covers every layout",
                                      unit="rad"),
        "rotor1_spin": Bound(why="the sign s of rotor 1's drag torque: +1 counter-clockwise, -1 clockwise",
                             choices=(1, -1)),
        "drag_law": Bound(why="the two aerodynamic laws of the plant", choices=("paper", "quadratic")),
        "drag_coefficient": Bound(0.0, 5.0, "bluff bodies have C_d <= 2"),
        "gravity": Bound(0.0, 30.0, "positive, at most Jupiter's 24.8 m/s^2", lo_open=True, unit="m/s^2"),
    },
    "WindParams": {
        "w20": Bound(0.0, 30.0, "MIL-F-8785C's severe turbulence is W20 = 45 kt (23 m/s); no multirotor "
                     "holds station beyond 30 m/s", unit="m/s"),
        "z0_ft": Bound(0.0, 20.0, "the log-law roughness length is positive and below the 20 ft reference "
                       "height", True, True, "ft"),
        "direction_deg": Bound(-360.0, 360.0, "one turn either way", unit="deg"),
        "h_min_ft": Bound(0.0, 1000.0, "above z0_ft, within MIL-F-8785C's low-altitude model (< 1000 ft)",
                          lo_open=True, unit="ft"),
        "airspeed_min": Bound(0.0, 50.0, "positive (the Dryden filters divide by the airspeed), at most the "
                              "fastest wind", lo_open=True, unit="m/s"),
        "gust_start": Bound(0.0, MAX_DURATION, "within the longest flight", unit="s"),
        "gust_length": Bound(0.0, MAX_DURATION, "a positive rise time within the longest flight",
                             lo_open=True, unit="s"),
        "gust_amplitude": Bound(-30.0, 30.0, "a gust no stronger than the strongest mean wind (w20)",
                                unit="m/s", size=(3,)),
        "altitude_home": Bound(-5000.0, 80000.0, "within the COESA 1976 standard atmosphere's tables", unit="m"),
        "seed": _SEED,
    },
    "SensorParams": {
        "var_p": Bound(0.0, 100.0, _VAR, unit="m^2", size=(3,)),
        "var_euler_deg": Bound(0.0, 100.0, _VAR, unit="deg^2", size=(3,)),
        "var_v": Bound(0.0, 100.0, _VAR, unit="(m/s)^2", size=(3,)),
        "var_omega_deg": Bound(0.0, 100.0, _VAR, unit="(deg/s)^2", size=(3,)),
        "seed": _SEED,
    },
    "TimingParams": {
        "rate": Bound(0.0, 10000.0, "positive, and the plant's RK4 steps stay below 1/rate", lo_open=True, unit="Hz"),
        "delay": Bound(0.0, 10.0, "a delay >= 0; every sample in flight is buffered", unit="s"),
        "duration": Bound(0.0, MAX_DURATION, f"every control step is recorded in memory (at most {MAX_SAMPLES}"
                          " steps, an hour at 100 Hz); split longer flights", lo_open=True, unit="s"),
        "max_step": Bound(1e-4, 1.0, "RK4's error (order h^4) at 0.1 ms is far below the sensor noise; smaller "
                          "steps only cost time (an hour at 0.1 ms is 36 million steps)", unit="s"),
    },
    # Gains: LQR weights (only their ratios matter) and HC gains. The upper ends are where the 100 Hz
    # sampling and the 12 ms delay start to eat the loops' phase margin, the lower ends where the loops
    # get too slow to follow scenario A's attitude steps. In scenario A (delay, noise) with the other
    # gains at their defaults, flights at either end stay within a few degrees (tests/test_params.py);
    # the defaults are the paper's tuning.
    "FCGains": {
        "q_p": Bound(1.0, 1e5, _GAIN, unit="1/m^2"),
        "q_v": Bound(0.1, 2000.0, _GAIN, unit="s^2/m^2"),
        "q_att": Bound(6.0, 3000.0, _GAIN + " (paper: the upper end)", unit="1/rad^2"),
        "q_omega": Bound(0.01, 30.0, _GAIN, unit="s^2/rad^2"),
        "r_f": Bound(1e-4, 10.0, _GAIN + "; R must stay invertible", unit="1/N^2"),
        "r_tau": Bound(0.3, 1000.0, _GAIN + "; R must stay invertible", unit="1/(N m)^2"),
    },
    "HCGains": {
        "k_pp": Bound(0.3, 300.0, _GAIN, unit="N/m"),
        "k_pd": Bound(0.2, 200.0, _GAIN, unit="N s/m"),
        "k_delta": Bound(0.1, 100.0, _GAIN, unit="1/s"),
        "k_q": Bound(1.5, 40.0, _GAIN, unit="1/s"),
        "k_att": Bound(4.0, 1000.0, _GAIN, unit="1/s^2"),
        "k_rate": Bound(10.0, 80.0, _GAIN, unit="1/s"),
        "f_min_ratio": Bound(0.01, 0.3, "the collective-thrust floor as a fraction of the weight: positive, "
                             "and low enough to let the vehicle descend"),
    },
    "ReferenceSpec": {  # tedhr_fmu.scenarios: the take-off + circle reference
        "radius": Bound(0.0, 100.0, "a circle radius >= 0 (0 hovers) within a geofence's 100 m", unit="m"),
        "height": Bound(0.0, 100.0, "above the ground z = 0, within a test flight's ceiling", unit="m"),
        "period": Bound(1.0, MAX_DURATION, "one lap of the circle takes at least a second, at most the longest "
                        "flight", unit="s"),
        "t_takeoff": Bound(0.5, MAX_DURATION, "the take-off polynomial's peak acceleration is 7.5 h / t^2: "
                           "below 0.5 s a 1 m take-off needs 3 g", unit="s"),
    },
    "InitialState": {  # tedhr_fmu.scenarios: the start state
        "p": Bound(-1000.0, 1000.0, "a start within 1 km of the origin", unit="m", size=(3,)),
        "v": Bound(-50.0, 50.0, "a start at most as fast as the strongest wind", unit="m/s", size=(3,)),
        "q": Bound(-1.0, 1.0, "components of a unit quaternion [eta, eps1, eps2, eps3] (normalised)", size=(4,)),
        "omega": Bound(-50.0, 50.0, "a body rate at most 8 turns a second", unit="rad/s", size=(3,)),
    },
    "KpiParams": {
        "diverge_distance": Bound(0.0, 1e6, "a positive distance; 1e6 m switches the rule off in practice",
                                  lo_open=True, unit="m"),
        "diverge_attitude_deg": Bound(0.0, 180.0, "an angle between two attitudes is at most 180 deg (which "
                                      "switches the rule off); scenario A's attitude steps themselves give 90 deg "
                                      "at their instant, hence the duration", lo_open=True, unit="deg"),
        "diverge_attitude_time": Bound(0.0, MAX_DURATION, "a duration within the longest flight; 0 judges one "
                                       "sample; flips beyond 90 deg that end last at most 0.44 s in scenario A's "
                                       "delay sweep (docs/design.md §8)",
                                       unit="s"),
        "ground_height": Bound(-1000.0, 100.0, "the plant's ground is z = 0 (docs/design.md §3.7), the highest "
                               "reference 100 m; -1000 m (the lowest start) switches the rule off in practice",
                               unit="m"),
    },
}
"""The accepted values of every parameter, by class and field, each with its reason; the
type comes from the field's annotation. docs/parameters.md lists them."""


def parameter_bound(cls: type | str, name: str) -> Bound | None:
    """The :class:`Bound` of ``cls.name`` (for a GCS's min/max, a help text), None if it has none."""
    return BOUNDS.get(cls if isinstance(cls, str) else cls.__name__, {}).get(name)
