"""Every parameter of the project and its default, in one place (DESIGN.md sections 2-7).

Plain frozen dataclasses, validated on construction: a bad value raises
:class:`ParameterError` naming the parameter and the allowed range. FMUs, scenario files
and the MAVLink parameter protocol all read their defaults from here.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np

G = 9.81
"""Gravitational acceleration [m/s^2] (DESIGN.md section 1)."""

FT = 0.3048
"""One foot in metres (MIL-F-8785C works in feet)."""

SEED_MAX = 2 ** 31 - 1
"""Largest seed: seeds are FMU parameters, and an FMI 2.0 Integer is 32-bit."""


class ParameterError(ValueError):
    """A parameter is outside its allowed range; the message names it and the range."""


def _check_range(name: str, value: float, lo: float = -math.inf, hi: float = math.inf,
                 lo_open: bool = False, hi_open: bool = False) -> None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} = {value!r} is not a number") from None
    ok = math.isfinite(v)
    ok = ok and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise ParameterError(f"{name} = {value!r} is out of range; allowed {lb}{lo}, {hi}{rb}")


def _check_sign(name: str, value: Any) -> int:
    """+1 or -1 as an int; 1.0 and -1.0 (a TOML float, an FMI Real, a MAVLink REAL32) are accepted too."""
    try:
        ok = not isinstance(value, (bool, str)) and float(value) in (1.0, -1.0)
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ParameterError(f"{name} = {value!r}; allowed +1 or -1")
    return int(value)


def _as_vec(name: str, value: Any, n: int) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} = {value!r} is not a vector of {n} numbers") from None
    if arr.size != n:
        raise ParameterError(f"{name} must have {n} components, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} = {arr.tolist()} has non-finite components")
    return tuple(float(x) for x in arr)


class _Params:
    """Shared helpers: dict round trip and ``replace`` with validation."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)  # type: ignore[call-overload]

    @classmethod
    def from_dict(cls, data: dict[str, Any]):
        names = {f.name for f in fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(data) - names)
        if unknown:
            raise ParameterError(f"unknown {cls.__name__} parameter(s) {unknown}; known: {sorted(names)}")
        return cls(**data)

    def replace(self, **changes: Any):
        return replace(self, **changes)  # type: ignore[type-var]


@dataclass(frozen=True)
class VehicleParams(_Params):
    """Star-shaped tilted hexarotor (DESIGN.md section 2).

    Rotor i = 1..6 at azimuth psi_i = psi_0 + (i-1) pi/3 (psi_0 = ``rotor_azimuth_offset``),
    arm length ``arm_length``, spin axis Rz(psi_i) Rx((-1)^i alpha) Ry(beta) e3, thrust
    c_f u_i, drag torque sigma_i c_tau u_i along the spin axis with sigma_i = s (-1)^i,
    s = ``rotor1_spin`` (+1: rotor 1 turns counter-clockwise about its axis). The layout
    and spin conventions are spelled out in :mod:`tedhr_fmu.geometry`.
    """

    mass: float = 3.5                      # m [kg]
    tilt_alpha: float = math.radians(25.0)  # alpha [rad], tilt about the arm
    tilt_beta: float = math.radians(10.0)   # beta [rad], tilt normal to the arm
    arm_length: float = 0.28               # l [m]
    inertia: tuple[float, ...] = (0.06, 0.0, 0.0, 0.0, 0.06, 0.0, 0.0, 0.0, 0.11)  # J row-major [kg m^2]
    c_f: float = 3.9156e-3                 # thrust coefficient [N/Hz^2]
    c_tau_ratio: float = 0.015             # c_tau / c_f [m]
    rotor_azimuth_offset: float = 0.0      # psi_0 [rad], azimuth of rotor 1 from x_B (0: on x_B; pi/6: Hexa-X)
    rotor1_spin: int = 1                   # s: +1 rotor 1 counter-clockwise about z_P1 (drag -z_P1), -1 clockwise
    spin_min: float = 0.0                  # rotor spin-rate bounds [Hz]
    spin_max: float = 83.5
    area_lateral: float = 0.111            # A_l [m^2]
    area_upper: float = 0.885              # A_u [m^2]
    drag_law: str = "paper"                # "paper": rho A d_w ; "quadratic": 0.5 rho C_d A |d_w| d_w
    drag_coefficient: float = 1.0          # C_d of the quadratic law [-]
    gravity: float = G                     # g [m/s^2]

    def __post_init__(self) -> None:
        _check_range("mass", self.mass, 0.0, lo_open=True)
        for name in ("tilt_alpha", "tilt_beta"):
            _check_range(name, getattr(self, name), -math.pi / 2, math.pi / 2, True, True)
        _check_range("arm_length", self.arm_length, 0.0, lo_open=True)
        object.__setattr__(self, "inertia", _as_vec("inertia", self.inertia, 9)
                           if np.asarray(self.inertia).size == 9
                           else tuple(np.diag(_as_vec("inertia", self.inertia, 3)).reshape(-1)))
        J = np.asarray(self.inertia).reshape(3, 3)
        if not np.allclose(J, J.T, rtol=0, atol=1e-12 * max(1.0, np.abs(J).max())):
            raise ParameterError(f"inertia must be symmetric, got {J.tolist()}")
        if np.linalg.eigvalsh(J).min() <= 0:
            raise ParameterError(f"inertia must be positive definite, eigenvalues {np.linalg.eigvalsh(J).tolist()}")
        _check_range("c_f", self.c_f, 0.0, lo_open=True)
        _check_range("c_tau_ratio", self.c_tau_ratio, 0.0)
        _check_range("rotor_azimuth_offset", self.rotor_azimuth_offset, -math.pi, math.pi)
        object.__setattr__(self, "rotor1_spin", _check_sign("rotor1_spin", self.rotor1_spin))
        _check_range("spin_min", self.spin_min, 0.0)
        _check_range("spin_max", self.spin_max, self.spin_min, lo_open=True)
        _check_range("area_lateral", self.area_lateral, 0.0)
        _check_range("area_upper", self.area_upper, 0.0)
        if self.drag_law not in ("paper", "quadratic"):
            raise ParameterError(f"drag_law = {self.drag_law!r}; allowed 'paper' or 'quadratic'")
        _check_range("drag_coefficient", self.drag_coefficient, 0.0)
        _check_range("gravity", self.gravity, 0.0, lo_open=True)
        if self.tilt_alpha == 0.0 and self.tilt_beta == 0.0:
            raise ParameterError("tilt_alpha = tilt_beta = 0 gives a coplanar hexarotor: [F; M] is singular, "
                                 "the vehicle is not fully actuated; set a non-zero tilt")

    @property
    def J(self) -> np.ndarray:
        return np.asarray(self.inertia, dtype=float).reshape(3, 3)

    @property
    def u_min(self) -> float:
        """Lower bound of u_i = (spin rate)^2 [Hz^2]."""
        return self.spin_min ** 2

    @property
    def u_max(self) -> float:
        """Upper bound of u_i = (spin rate)^2 [Hz^2]; 83.5^2 = 6972.25 by default."""
        return self.spin_max ** 2


@dataclass(frozen=True)
class WindParams(_Params):
    """Wind environment (DESIGN.md section 3, MIL-F-8785C as in MATLAB's Aerospace Blockset).

    ``w20 = 0`` switches off shear and turbulence (sigma_w = 0.1 W20); a zero
    ``gust_amplitude`` switches off the gust.
    """

    w20: float = 0.0                         # wind speed at 20 ft [m/s]; scenario B: 10
    z0_ft: float = 0.15                      # surface roughness, flight phase C [ft]
    direction_deg: float = 0.0               # mean wind blows towards this heading, from x_W counter-clockwise [deg]
    turbulence: bool = True                  # Dryden on/off when w20 > 0
    h_min_ft: float = 10.0                   # floor of the altitude in the Dryden scales [ft]
    airspeed_min: float = 1.0                # floor of the airspeed in the Dryden filters [m/s]
    gust_start: float = 25.0                 # T_w [s]
    gust_length: float = 2.0                 # rise time of the 1 - cos gust [s]
    gust_amplitude: tuple[float, ...] = (0.0, 0.0, 0.0)  # world ENU [m/s]; scenario B: (2, 2, 1)
    altitude_home: float = 0.0               # geometric altitude of z = 0 above sea level [m], for the density
    seed: int = 0                            # turbulence seed

    def __post_init__(self) -> None:
        _check_range("w20", self.w20, 0.0, 100.0)
        _check_range("z0_ft", self.z0_ft, 0.0, 20.0, lo_open=True, hi_open=True)
        _check_range("direction_deg", self.direction_deg, -360.0, 360.0)
        _check_range("h_min_ft", self.h_min_ft, self.z0_ft, lo_open=True)
        _check_range("airspeed_min", self.airspeed_min, 0.0, lo_open=True)
        _check_range("gust_start", self.gust_start, 0.0)
        _check_range("gust_length", self.gust_length, 0.0, lo_open=True)
        object.__setattr__(self, "gust_amplitude", _as_vec("gust_amplitude", self.gust_amplitude, 3))
        _check_range("altitude_home", self.altitude_home, -5000.0, 80000.0)
        _check_seed("seed", self.seed)
        object.__setattr__(self, "seed", int(self.seed))
        object.__setattr__(self, "turbulence", bool(self.turbulence))


def _check_seed(name: str, seed: Any) -> None:
    try:
        ok = not isinstance(seed, bool) and float(seed).is_integer() and 0 <= int(seed) <= SEED_MAX
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ParameterError(f"{name} = {seed!r}; allowed an integer in [0, {SEED_MAX}] (an FMI Integer)")


@dataclass(frozen=True)
class SensorParams(_Params):
    """Additive Gaussian feedback noise, variances of the paper's Table sim_params."""

    var_p: tuple[float, ...] = (4.099e-7, 2.838e-7, 2.105e-8)      # [m^2]
    var_euler_deg: tuple[float, ...] = (0.0012, 0.0011, 0.0011)    # [deg^2]
    var_v: tuple[float, ...] = (2.050e-6, 1.419e-6, 1.050e-7)      # [(m/s)^2]
    var_omega_deg: tuple[float, ...] = (0.0024, 0.0022, 0.0022)    # [(deg/s)^2]
    enabled: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("var_p", "var_euler_deg", "var_v", "var_omega_deg"):
            vec = _as_vec(name, getattr(self, name), 3)
            if min(vec) < 0:
                raise ParameterError(f"{name} = {list(vec)}; variances must be >= 0")
            object.__setattr__(self, name, vec)
        _check_seed("seed", self.seed)
        object.__setattr__(self, "seed", int(self.seed))
        object.__setattr__(self, "enabled", bool(self.enabled))

    def std(self) -> np.ndarray:
        """Standard deviations in SI (rad, rad/s), stacked [p, euler, v, omega] (12,)."""
        d2r = math.pi / 180.0
        return np.sqrt(np.concatenate([
            self.var_p, np.asarray(self.var_euler_deg) * d2r ** 2,
            self.var_v, np.asarray(self.var_omega_deg) * d2r ** 2]))


@dataclass(frozen=True)
class TimingParams(_Params):
    """Sampling and feedback delay (DESIGN.md section 4)."""

    rate: float = 100.0        # controller rate [Hz], zero-order hold on u
    delay: float = 0.012       # feedback delay t_f [s], exact (not rounded to 1/rate)
    duration: float = 60.0     # flight duration [s]
    max_step: float = 0.005    # largest RK4 step of the plant [s]

    def __post_init__(self) -> None:
        _check_range("rate", self.rate, 0.0, 10000.0, lo_open=True)
        _check_range("delay", self.delay, 0.0, 10.0)
        _check_range("duration", self.duration, 0.0, 1e6, lo_open=True)
        _check_range("max_step", self.max_step, 0.0, 1.0, lo_open=True)

    @property
    def dt(self) -> float:
        return 1.0 / self.rate


@dataclass(frozen=True)
class KpiParams(_Params):
    """Divergence rule of DESIGN.md section 7."""

    diverge_distance: float = 5.0   # ||p - p_r|| beyond which a run has diverged [m]

    def __post_init__(self) -> None:
        _check_range("diverge_distance", self.diverge_distance, 0.0, lo_open=True)


@dataclass(frozen=True)
class FCGains(_Params):
    """LQR weights of the flatness-based controller (docs/controllers.md).

    Q = diag(q_p I3, q_v I3, q_att I3, q_omega I3), R = diag(r_f I3, r_tau I3) on the
    flat model eqn:model:ss:full linearised at hover (W(delta) = I).
    """

    q_p: float = 400.0
    q_v: float = 20.0
    q_att: float = 60.0
    q_omega: float = 10.0
    r_f: float = 0.05
    r_tau: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            _check_range(f.name, getattr(self, f.name), 0.0, lo_open=True)


@dataclass(frozen=True)
class HCGains(_Params):
    """Gains of the hierarchical controller (eq:HC:f_r, eq:HC:omega_d_dot_f, eq:HC:nu) and
    of its inner attitude loop (docs/controllers.md). ``rate_feedforward`` turns HC into HC+."""

    k_pp: float = 31.5         # position gain [N/m]
    k_pd: float = 21.0         # velocity gain [N s/m]
    k_delta: float = 10.0      # force-mismatch decay rate [1/s]
    k_q: float = 4.0           # q_d -> q_r rate about d* [1/s]
    k_att: float = 400.0       # inner loop: J^-1 tau per unit eps_Delta [1/s^2]
    k_rate: float = 30.0       # inner loop: J^-1 tau per unit rate error [1/s]
    f_min_ratio: float = 0.1   # guard: f_c >= f_min_ratio m g
    rate_feedforward: bool = False  # HC+: reference body rate and its derivative as feed-forward

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name != "rate_feedforward":
                _check_range(f.name, getattr(self, f.name), 0.0, lo_open=True)
        object.__setattr__(self, "rate_feedforward", bool(self.rate_feedforward))


__all__ = [
    "G", "FT", "ParameterError", "VehicleParams", "WindParams", "SensorParams",
    "TimingParams", "KpiParams", "FCGains", "HCGains",
]
