"""Every parameter of the project and its default, in one place (docs/design.md §3-§8).

Plain frozen dataclasses, validated on construction: a bad value raises
:class:`ParameterError` naming the parameter, the type given and the allowed values. FMUs,
scenario files and the MAVLink parameter protocol all read their defaults from here.

Validation is in one place: the type of every field comes from its annotation (a string or a
boolean is never a number, only ``True``/``False`` is a boolean), its accepted values and the
reason for them from :data:`BOUNDS` (listed in docs/parameters.md); rules that involve several
fields stay in each class's ``__post_init__``. :func:`validate_parameter_change` checks one
change (a MAVLink PARAM_SET, an override) against all of that.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, TypeVar

import numpy as np

from .bounds import BOUNDS, MAX_DURATION, MAX_SAMPLES, SEED_MAX, Bound, parameter_bound  # noqa: F401
from .signals import SERIES

G = 9.81
"""Gravitational acceleration [m/s^2] (docs/design.md §2)."""

FT = 0.3048
"""One foot in metres (MIL-F-8785C works in feet)."""

RECORD_COLUMNS = SERIES.size
"""Width of a flight's recorded series (:data:`tedhr_fmu.signals.SERIES`)."""


class ParameterError(ValueError):
    """A parameter is outside its allowed range; the message names it and the range."""


def _check_range(name: str, value: float, lo: float = -math.inf, hi: float = math.inf,
                 lo_open: bool = False, hi_open: bool = False) -> None:
    v = _number(name, value, f"a number in {Bound(lo, hi, lo_open=lo_open, hi_open=hi_open).text()}")
    if not Bound(lo, hi, lo_open=lo_open, hi_open=hi_open).contains(v):
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise ParameterError(f"{name} = {value!r} is out of range; allowed {lb}{lo}, {hi}{rb}")


def _kind(value: Any) -> str:
    """How a value is called in a message: 'a string', 'a boolean', ..."""
    if isinstance(value, (bool, np.bool_)):
        return "a boolean"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, (int, np.integer)):
        return "an integer"
    if isinstance(value, (float, np.floating)):
        return "a number"
    if value is None:
        return "nothing (None)"
    return f"a {type(value).__name__}"


def _number(name: str, value: Any, allowed: str) -> float:
    """``value`` as a float; a string, a boolean or anything else not a real number is refused
    (TOML's ``"1"`` or ``true`` must not become 1.0)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ParameterError(f"{name} = {value!r} is {_kind(value)}; allowed {allowed}")
    return float(value)


def _as_vec(name: str, value: Any, n: int | tuple[int, ...]) -> tuple[float, ...]:
    sizes = (n,) if isinstance(n, int) else n
    want = " or ".join(str(k) for k in sizes)
    if isinstance(value, (str, bytes, dict)) or not isinstance(value, (list, tuple, np.ndarray)):
        raise ParameterError(f"{name} = {value!r} is {_kind(value)}; allowed a vector of {want} numbers")
    arr = np.asarray(value, dtype=object).reshape(-1)
    vals = tuple(_number(f"{name}[{i}]", x, f"a vector of {want} numbers") for i, x in enumerate(arr))
    if len(vals) not in sizes:
        raise ParameterError(f"{name} must have {want} components, got {len(vals)}")
    if not all(math.isfinite(x) for x in vals):
        raise ParameterError(f"{name} = {list(vals)} has non-finite components")
    return vals


def _check_fields(obj: Any) -> None:
    """Type and bound of every field of a parameter dataclass, by its annotation and its entry
    in :data:`BOUNDS`; numbers become float, vectors tuples of float, seeds int. Cross-field
    rules stay in each class's ``__post_init__``."""
    bounds = BOUNDS.get(type(obj).__name__, {})
    for f in fields(obj):
        name, value, b = f.name, getattr(obj, f.name), bounds.get(f.name)
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        if kind == "bool":
            if not isinstance(value, (bool, np.bool_)):
                raise ParameterError(f"{name} = {value!r} is {_kind(value)}; allowed true or false (a boolean)")
            object.__setattr__(obj, name, bool(value))
            continue
        if kind == "str":
            if not isinstance(value, str):
                raise ParameterError(f"{name} = {value!r} is {_kind(value)}; allowed "
                                     + (b.text() if b and b.choices else "a string"))
            if b is not None and b.choices and value not in b.choices:
                raise ParameterError(f"{name} = {value!r}; allowed {b.text()}" + (f" ({b.why})" if b.why else ""))
            continue
        if b is None:
            continue
        if kind.startswith("tuple"):
            vec = _as_vec(name, value, b.size or (len(value),))
            bad = [x for x in vec if not b.contains(x)]
            if bad:
                raise ParameterError(f"{name} = {list(vec)} is out of range; allowed components in {b.text()}: "
                                     f"{b.why}")
            object.__setattr__(obj, name, vec)
            continue
        if kind == "int":
            ok = (not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, float, np.integer, np.floating))
                  and math.isfinite(value) and float(value).is_integer())
            if not ok:
                raise ParameterError(f"{name} = {value!r} is {_kind(value)}; allowed an integer in {b.text()}: {b.why}")
            value = int(value)
            if b.choices and value not in b.choices:
                raise ParameterError(f"{name} = {value!r}; allowed {b.text()}: {b.why}")
            if not b.choices and not b.contains(value):
                raise ParameterError(f"{name} = {value!r} is out of range; allowed an integer in {b.text()}: {b.why}")
            object.__setattr__(obj, name, value)
            continue
        v = _number(name, value, f"a number in {b.text()}")
        if not b.contains(v):
            raise ParameterError(f"{name} = {value!r} is out of range; allowed {b.text()}: {b.why}")
        object.__setattr__(obj, name, v)


_P = TypeVar("_P", bound="_Params")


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

    def __init_subclass__(cls, **kwargs: Any) -> None:
        # Every parameter class checks the type and bound of each field (from its annotation and
        # BOUNDS) before its own cross-field rules, so a new class or field needs no own check code.
        super().__init_subclass__(**kwargs)
        own = cls.__dict__.get("__post_init__")

        def __post_init__(self) -> None:
            _check_fields(self)
            if own is not None:
                own(self)

        cls.__post_init__ = __post_init__  # type: ignore[attr-defined]


@dataclass(frozen=True)
class VehicleParams(_Params):
    """Star-shaped tilted hexarotor (docs/design.md §3).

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
    inertia: tuple[float, ...] = (0.03, 0.0, 0.0, 0.0, 0.03, 0.0, 0.0, 0.0, 0.036)  # J row-major [kg m^2]
    c_f: float = 3.9156e-3                 # thrust coefficient [N/Hz^2]
    c_tau_ratio: float = 0.015             # c_tau / c_f [m]
    rotor_azimuth_offset: float = math.pi / 6  # psi_0 [rad], azimuth of rotor 1 from x_B (0: on x_B; pi/6: Hexa-X)
    rotor1_spin: int = -1                  # s: +1 rotor 1 counter-clockwise about z_P1 (drag -z_P1), -1 clockwise
    spin_min: float = 0.0                  # rotor spin-rate bounds [Hz]
    spin_max: float = 83.5
    area_lateral: float = 0.111            # A_l [m^2]
    area_upper: float = 0.885              # A_u [m^2]
    aerodynamic_force: bool = True         # f_w on the airframe (below); False: none at all (the paper's A, ideal)
    drag_law: str = "paper"                # "paper": rho A d_w ; "quadratic": 0.5 rho C_d A |d_w| d_w
    drag_coefficient: float = 1.0          # C_d of the quadratic law [-]
    gravity: float = G                     # g [m/s^2]

    def __post_init__(self) -> None:
        if len(self.inertia) == 3:  # diagonal shorthand
            object.__setattr__(self, "inertia", tuple(np.diag(self.inertia).reshape(-1).tolist()))
        J = np.asarray(self.inertia).reshape(3, 3)
        if not np.allclose(J, J.T, rtol=0, atol=1e-12 * max(1.0, np.abs(J).max())):
            raise ParameterError(f"inertia must be symmetric, got {J.tolist()}")
        if np.linalg.eigvalsh(J).min() <= 0:
            raise ParameterError(f"inertia must be positive definite, eigenvalues {np.linalg.eigvalsh(J).tolist()}")
        _check_range("spin_max", self.spin_max, self.spin_min, lo_open=True)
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
    """Wind environment (docs/design.md §4, MIL-F-8785C as in MATLAB's Aerospace Blockset).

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
        _check_range("h_min_ft", self.h_min_ft, self.z0_ft, lo_open=True)


@dataclass(frozen=True)
class SensorParams(_Params):
    """Additive Gaussian feedback noise, variances of the paper's Table sim_params."""

    var_p: tuple[float, ...] = (4.099e-7, 2.838e-7, 2.105e-8)      # [m^2]
    var_euler_deg: tuple[float, ...] = (0.0012, 0.0011, 0.0011)    # [deg^2]
    var_v: tuple[float, ...] = (2.050e-6, 1.419e-6, 1.050e-7)      # [(m/s)^2]
    var_omega_deg: tuple[float, ...] = (0.0024, 0.0022, 0.0022)    # [(deg/s)^2]
    enabled: bool = True
    seed: int = 0

    def std(self) -> np.ndarray:
        """Standard deviations in SI (rad, rad/s), stacked [p, euler, v, omega] (12,)."""
        d2r = math.pi / 180.0
        return np.sqrt(np.concatenate([
            self.var_p, np.asarray(self.var_euler_deg) * d2r ** 2,
            self.var_v, np.asarray(self.var_omega_deg) * d2r ** 2]))


@dataclass(frozen=True)
class TimingParams(_Params):
    """Sampling and feedback delay (docs/design.md §5)."""

    rate: float = 100.0        # controller rate [Hz], zero-order hold on u
    delay: float = 0.012       # feedback delay t_f [s], exact (not rounded to 1/rate)
    duration: float = 60.0     # flight duration [s]
    max_step: float = 0.005    # largest RK4 step of the plant [s]

    def __post_init__(self) -> None:
        n = self.duration * self.rate
        if round(n) < 1:
            raise ParameterError(f"duration = {self.duration!r} s at rate = {self.rate!r} Hz is {n:.3g} control "
                                 f"steps; allowed at least one step ({1 / self.rate:g} s): a flight without a "
                                 "step has no KPIs")
        if round(n) > MAX_SAMPLES:
            raise ParameterError(
                f"duration = {self.duration!r} s at rate = {self.rate!r} Hz is {n:.6g} control steps; allowed at "
                f"most {MAX_SAMPLES} (every step is recorded in memory: {MAX_SAMPLES} steps of the "
                f"{RECORD_COLUMNS} recorded columns take about {MAX_SAMPLES * RECORD_COLUMNS * 8 / 1e6:.0f} MB); "
                "shorten the flight or split it")

    @property
    def dt(self) -> float:
        return 1.0 / self.rate


@dataclass(frozen=True)
class KpiParams(_Params):
    """Divergence rule of docs/design.md §8: position, ground impact and a sustained attitude error."""

    diverge_distance: float = 5.0   # ||p - p_r|| beyond which a run has diverged [m]
    diverge_attitude_deg: float = 90.0  # attitude error 2 arccos|q . q_r| beyond which a run may diverge [deg]
    diverge_attitude_time: float = 0.5  # how long the attitude error must stay beyond it [s]
    ground_height: float = 0.05     # height at or below which the vehicle is back on the ground after take-off [m]


@dataclass(frozen=True)
class FCGains(_Params):
    """LQR weights of the flatness-based controller (docs/controllers.md).

    Q = diag(q_p I3, q_v I3, q_att I3, q_omega I3), R = diag(r_f I3, r_tau I3) on the
    flat model eqn:model:ss:full linearised at hover (W(delta) = I).
    """

    q_p: float = 42.0824
    q_v: float = 7.0308
    q_att: float = 1514.3182
    q_omega: float = 1.6025
    r_f: float = 0.05
    r_tau: float = 1.0


@dataclass(frozen=True)
class HCGains(_Params):
    """Gains of the hierarchical controller (eq:HC:f_r, eq:HC:omega_d_dot_f, eq:HC:nu) and
    of its inner attitude loop (docs/controllers.md). ``rate_feedforward`` turns HC into HC+."""

    k_pp: float = 71.8826      # position gain [N/m]
    k_pd: float = 68.6385      # velocity gain [N s/m]
    k_delta: float = 8.4688   # force-mismatch decay rate [1/s]
    k_q: float = 39.9867       # q_d -> q_r rate about d* [1/s]
    k_att: float = 999.8265    # inner loop: J^-1 tau per unit eps_Delta [1/s^2]
    k_rate: float = 40.9538    # inner loop: J^-1 tau per unit rate error [1/s]
    f_min_ratio: float = 0.1   # guard: f_c >= f_min_ratio m g
    rate_feedforward: bool = False  # HC+: reference body rate and its derivative as feed-forward


def validate_parameter_change(params: _P, name: str, value: Any) -> _P:
    """``params`` with one parameter set to ``value``, checked as a whole: type, bound and the
    class's cross-field rules. ``name`` is a field or one component of a vector field,
    ``gust_amplitude[0]``. The one check for a single change (a MAVLink PARAM_SET, a
    command-line override); raises :class:`ParameterError` naming the parameter, the type
    given and the allowed values, and leaves ``params`` as it was."""
    field_name, _, index = name.partition("[")
    known = {f.name for f in fields(params)}  # type: ignore[arg-type]
    if field_name not in known:
        raise ParameterError(f"unknown {type(params).__name__} parameter {name!r}; known: {sorted(known)}")
    if index:
        vec = list(getattr(params, field_name))
        try:
            i = int(index.rstrip("]"))
            vec[i] = value
        except (ValueError, IndexError):
            raise ParameterError(f"{name}: no such component; {field_name} has {len(vec)}") from None
        value = tuple(vec)
    try:
        return params.replace(**{field_name: value})
    except ParameterError as exc:
        named = name == field_name and str(exc).startswith(field_name)
        raise ParameterError(str(exc) if named else f"{name}: {exc}") from None


__all__ = [
    "G", "FT", "ParameterError", "VehicleParams", "WindParams", "SensorParams",
    "TimingParams", "KpiParams", "FCGains", "HCGains", "Bound", "BOUNDS", "MAX_DURATION", "MAX_SAMPLES",
    "parameter_bound", "validate_parameter_change",
]
