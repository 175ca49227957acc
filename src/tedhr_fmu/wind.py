"""Wind environment: MIL-F-8785C shear, Dryden turbulence, 1 - cos gust (docs/design.md §4).

All speeds are world-frame ENU [m/s]; the mean wind blows along ``direction_deg``
(0 = x_W, the paper's direction). Altitudes enter the MIL-F-8785C formulas in feet.

Shear (log law):      u_w(h) = W20 ln(h / z0) / ln(20 ft / z0),  0 for h <= z0
Dryden, low altitude: L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2 [ft],
                      sigma_w = 0.1 W20, sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4
    H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + L_u s / V)
    H_v(s) = sigma_v sqrt(L_v / (pi V)) (1 + sqrt(3) L_v s / V) / (1 + L_v s / V)^2   (same for w)
  driven by unit white noise. The MIL-F-8785C spectra are one-sided in rad/s,
  sigma^2 = int_0^inf Phi(omega) d omega; this needs white noise of two-sided intensity pi,
  and the filters are discretised exactly (zero-order-hold-free: state transition
  e^{A dt} and the Van Loan covariance in closed form), so any step dt gives the same
  statistics. Floors: h >= ``h_min_ft`` (10 ft; the scales vanish at h -> 0) and
  V >= ``airspeed_min`` (1 m/s; a hovering vehicle has V ~ 0). Above 1000 ft the
  low-altitude scales are held at their 1000 ft values (this project flies at 1 m).
  Turbulence axes: u along the mean wind, v to its left, w up (Taylor's frozen field
  advected past the vehicle at its airspeed V relative to the mean wind).
Gust (1 - cos): g(t) = A/2 (1 - cos(pi (t - T_w) / d)) for T_w <= t < T_w + d, A after.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import jit
from .atmosphere import density, density_kernel
from .normals import standard_normals
from .params import FT, WindParams
from .small_linalg import dot

SQRT3 = math.sqrt(3.0)


@jit
def _dryden_advance(state: np.ndarray, L_u: float, L_w: float, sigma_u: float, sigma_w: float,
                    V: float, dt: float, xi: np.ndarray, out: np.ndarray) -> None:
    """:func:`dryden_step` into ``out`` (3,), without allocating (the one implementation)."""
    a = V / L_u
    phi = math.exp(-a * dt)
    state[0] = phi * state[0] + math.sqrt(max(0.0, 1.0 - phi * phi)) * xi[0]
    out[0] = sigma_u * state[0]
    for j in range(2):
        L = L_u if j == 0 else L_w
        sigma = sigma_u if j == 0 else sigma_w
        a = V / L
        e = math.exp(-a * dt)
        e2 = e * e
        x = 2.0 * a * dt
        i0 = -math.expm1(-x) / (2.0 * a)
        if x < 1e-3:  # series of 1 - e^{-x}(1 + x) and 2 - e^{-x}(2 + 2x + x^2): no cancellation
            i1 = (x * x / 2.0 - x ** 3 / 3.0 + x ** 4 / 8.0 - x ** 5 / 30.0) / (4.0 * a * a)
            i2 = (x ** 3 / 3.0 - x ** 4 / 4.0 + x ** 5 / 10.0) / (8.0 * a ** 3)
        else:
            i1 = (1.0 - e2 * (1.0 + x)) / (4.0 * a * a)
            i2 = (2.0 - e2 * (2.0 + 2.0 * x + x * x)) / (8.0 * a ** 3)
        q11, q12, q22 = math.pi * i2, math.pi * i1, math.pi * i0
        l11 = math.sqrt(max(q11, 0.0))
        l21 = q12 / l11 if l11 > 0.0 else 0.0
        l22 = math.sqrt(max(q22 - l21 * l21, 0.0))
        k = 1 + 2 * j
        x1, x2 = state[k], state[k + 1]
        n1, n2 = xi[k], xi[k + 1]
        state[k] = e * (x1 + dt * x2) + l11 * n1
        state[k + 1] = e * x2 + l21 * n1 + l22 * n2
        K = sigma * math.sqrt(L / (math.pi * V))
        out[1 + j] = K * a * (a * (1.0 - SQRT3) * state[k] + SQRT3 * state[k + 1])


@jit
def dryden_step(state: np.ndarray, L_u: float, L_w: float, sigma_u: float, sigma_w: float,
                V: float, dt: float, xi: np.ndarray) -> np.ndarray:
    """Advance the three forming filters by dt with 5 unit normals ``xi``; returns [u, v, w].

    ``state`` = [x_u, x_v1, x_v2, x_w1, x_w2] in unit-noise coordinates, updated in place.
    First order: x_u is the output, x <- e^{-a dt} x + sigma_u sqrt(1 - e^{-2 a dt}) xi.
    Second order (a = V/L): x2' = -a x2 + n, x1' = -a x1 + x2, y = K a (a (1 - sqrt3) x1 + sqrt3 x2),
    K = sigma sqrt(L / (pi V)), n of intensity pi.
    """
    out = np.empty(3)
    _dryden_advance(state, L_u, L_w, sigma_u, sigma_w, V, dt, xi, out)
    return out


@jit
def _shear(h: float, w20: float, z0_ft: float) -> float:
    h_ft = h / FT
    if h_ft <= z0_ft:
        return 0.0
    return w20 * math.log(h_ft / z0_ft) / math.log(20.0 / z0_ft)


@jit
def _scales(h: float, w20: float, h_min_ft: float) -> tuple[float, float, float, float]:
    h_ft = min(max(h / FT, h_min_ft), 1000.0)
    k = 0.177 + 0.000823 * h_ft
    L_u = h_ft / k ** 1.2 * FT
    L_w = h_ft * FT
    sigma_w = 0.1 * w20
    return L_u, L_w, sigma_w / k ** 0.4, sigma_w


def shear_speed(h: float, w20: float, z0_ft: float = 0.15) -> float:
    """MIL-F-8785C log-law mean wind speed at height h [m] above ground [m/s]."""
    return _shear(float(h), float(w20), float(z0_ft))


@jit
def _gust_into(t: float, a: np.ndarray, start: float, length: float, out: np.ndarray) -> None:
    if t < start:
        for i in range(3):
            out[i] = 0.0
    elif t >= start + length:
        for i in range(3):
            out[i] = a[i]
    else:
        g = 1.0 - math.cos(math.pi * (t - start) / length)
        for i in range(3):
            out[i] = 0.5 * a[i] * g


def gust(t: float, amplitude: np.ndarray, start: float = 25.0, length: float = 2.0) -> np.ndarray:
    """Discrete 1 - cos gust velocity at time t [m/s] (world)."""
    out = np.empty(3)
    _gust_into(float(t), np.asarray(amplitude, dtype=float), float(start), float(length), out)
    return out


def dryden_scales(h: float, w20: float, h_min_ft: float = 10.0) -> tuple[float, float, float, float]:
    """(L_u, L_w [m], sigma_u, sigma_w [m/s]) of the low-altitude Dryden model at height h [m]."""
    return _scales(float(h), float(w20), float(h_min_ft))


def dryden_psd(omega: np.ndarray, sigma: float, L: float, V: float, component: str) -> np.ndarray:
    """One-sided MIL-F-8785C Dryden PSD [(m/s)^2 / (rad/s)] at temporal frequency omega [rad/s]."""
    w = np.asarray(omega, dtype=float) * L / V
    if component == "u":
        return sigma ** 2 * 2.0 * L / (math.pi * V) / (1.0 + w ** 2)
    return sigma ** 2 * L / (math.pi * V) * (1.0 + 3.0 * w ** 2) / (1.0 + w ** 2) ** 2


# Flat layouts of the compiled wind sample (wind_sample_into).
WP_W20, WP_Z0, WP_GUST_START, WP_GUST_LENGTH, WP_GUST, WP_DIR, WP_LAT = 0, 1, 2, 3, 4, 7, 10
WP_TURB, WP_H_MIN, WP_V_MIN, WP_HOME = 13, 14, 15, 16
WP_SIZE = 17
"""``params`` (17,): [w20, z0_ft, gust_start, gust_length, gust_amplitude (3), mean-wind direction (3),
its left normal (3), turbulence on (1/0; w20 > 0 and ``turbulence``), h_min_ft, airspeed_min, altitude_home]."""
WS_STARTED, WS_T, WS_LAST = 0, 1, 2
WS_SIZE = 5
"""``state`` (5,): [sampled before (1/0), time of the last sample, turbulence [u, v, w] of that sample]."""
TS_FILTER, TS_K = 0, 5
TS_SIZE = 6
"""``turb`` (6,): the Dryden filter states [x_u, x_v1, x_v2, x_w1, x_w2] and the index of the next
row of the normal block (a float holding an integer)."""
WIND_OK, WIND_NEED_NOISE, WIND_BACKWARDS, WIND_ALTITUDE = 0, 1, 2, 3
"""Return codes of :func:`wind_sample_into`."""


def pack_wind_params(wp: WindParams) -> np.ndarray:
    """The (17,) ``params`` array of :func:`wind_sample_into` for ``wp``."""
    d = math.radians(wp.direction_deg)
    c = np.zeros(WP_SIZE)
    c[WP_W20], c[WP_Z0], c[WP_GUST_START], c[WP_GUST_LENGTH] = wp.w20, wp.z0_ft, wp.gust_start, wp.gust_length
    c[WP_GUST:WP_GUST + 3] = np.asarray(wp.gust_amplitude, dtype=float)
    c[WP_DIR:WP_DIR + 3] = (math.cos(d), math.sin(d), 0.0)
    c[WP_LAT:WP_LAT + 3] = (-math.sin(d), math.cos(d), 0.0)
    c[WP_TURB] = 1.0 if (wp.w20 > 0.0 and wp.turbulence) else 0.0
    c[WP_H_MIN], c[WP_V_MIN], c[WP_HOME] = wp.h_min_ft, wp.airspeed_min, wp.altitude_home
    return c


@jit
def wind_sample_into(state: np.ndarray, turb: np.ndarray, noise: np.ndarray, params: np.ndarray, t: float,
                     p: np.ndarray, v: np.ndarray, out: np.ndarray) -> int:
    """Wind and density at (t, p, v) into ``out`` (4,) = [wind (3) world ENU, rho], in one compiled call.

    The scenario's wind (paper, sec:scenario; module docstring): log-law shear along the mean-wind
    direction, the 1 - cos gust, and the Dryden turbulence advanced exactly over t - t_last with
    the next row of the pre-drawn unit normals ``noise`` (n, 5) (axes u along the mean wind, v to
    its left, w up); the 1976 density at altitude_home + z (atmosphere.density_kernel). ``state``,
    ``turb`` and ``params``: layouts WS_*, TS_*, WP_* of this module. Returns WIND_OK, or, with
    nothing changed, WIND_NEED_NOISE (the block is used up: draw the next block, set turb[TS_K] = 0,
    call again) or WIND_BACKWARDS (t before the last sample); WIND_ALTITUDE: the altitude is outside
    the standard atmosphere (wind and state updated, rho not written)."""
    h = max(p[2], 0.0)
    s = _shear(h, params[WP_W20], params[WP_Z0])
    started = state[WS_STARTED] != 0.0
    step = False
    dt = 0.0
    if params[WP_TURB] != 0.0:
        dt = t - state[WS_T] if started else 0.0
        if dt < 0:
            return WIND_BACKWARDS
        step = dt > 0 or not started
        if step and int(turb[TS_K]) >= noise.shape[0]:
            return WIND_NEED_NOISE
    V = 0.0
    if step:  # airspeed relative to the mean wind; out[0:3] as scratch
        for i in range(3):
            out[i] = s * params[WP_DIR + i] - v[i]
        V = math.sqrt(dot(out[0:3], out[0:3]))
    _gust_into(t, params[WP_GUST:WP_GUST + 3], params[WP_GUST_START], params[WP_GUST_LENGTH], out)
    for i in range(3):  # mean + gust(t), as the arrays of shear_speed and gust add
        out[i] = s * params[WP_DIR + i] + out[i]
    if params[WP_TURB] != 0.0:
        if step:
            L_u, L_w, s_u, s_w = _scales(h, params[WP_W20], params[WP_H_MIN])
            k = int(turb[TS_K])
            _dryden_advance(turb[TS_FILTER:TS_FILTER + 5], L_u, L_w, s_u, s_w, max(V, params[WP_V_MIN]), dt,
                            noise[k], state[WS_LAST:WS_LAST + 3])
            turb[TS_K] = k + 1
        tu0, tu1, tu2 = state[WS_LAST], state[WS_LAST + 1], state[WS_LAST + 2]
        for i in range(3):
            out[i] = out[i] + tu0 * params[WP_DIR + i] + tu1 * params[WP_LAT + i] + (tu2 if i == 2 else 0.0)
    state[WS_STARTED] = 1.0
    state[WS_T] = t
    rho = density_kernel(params[WP_HOME] + p[2])
    if rho < 0.0:
        return WIND_ALTITUDE
    out[3] = rho
    return WIND_OK


WIND_NOT_FINITE = -1
"""Return code of :func:`wind_io_step`: sampled and written, but a value is not finite."""


@jit
def wind_io_step(state: np.ndarray, turb: np.ndarray, noise: np.ndarray, params: np.ndarray, t: float,
                 io: np.ndarray, scratch: np.ndarray) -> int:
    """The wind FMU's sample in one compiled call: :func:`wind_sample_into` at (t, p = io[0:3], v = io[3:6])
    into ``scratch`` (4,), copied to ``io[6:10]`` = [wind, rho] only when it succeeds (WIND_OK, or
    WIND_NOT_FINITE when a copied value is not finite); any other code of :func:`wind_sample_into` is
    returned with ``io`` unchanged, as :meth:`WindField.sample` leaves its caller's values."""
    code = wind_sample_into(state, turb, noise, params, t, io[0:3], io[3:6], scratch)
    if code != WIND_OK:
        return code
    finite = True
    for i in range(4):
        io[6 + i] = scratch[i]
        finite = finite and math.isfinite(scratch[i])
    return WIND_OK if finite else WIND_NOT_FINITE


_UNIT5 = np.ones(5)  # the turbulence's white noise is unit normals: x * 1.0 is x, exactly


class DrydenTurbulence:
    """Seeded Dryden turbulence, advanced by arbitrary intervals; reproducible from the seed.

    Its filter states and the position in the block of pre-drawn normals live in one array
    ``turb`` (the TS_* layout of :func:`wind_sample_into`), the block in ``noise``."""

    _BLOCK = 1024

    def __init__(self, seed: int = 0) -> None:
        self.seed = int(seed)
        self.turb = np.zeros(TS_SIZE)
        self.reset()

    @property
    def state(self) -> np.ndarray:
        """The filter states [x_u, x_v1, x_v2, x_w1, x_w2] (a view)."""
        return self.turb[TS_FILTER:TS_FILTER + 5]

    @state.setter
    def state(self, value: np.ndarray) -> None:
        self.turb[TS_FILTER:TS_FILTER + 5] = value

    @property
    def _k(self) -> int:
        return int(self.turb[TS_K])

    def reset(self) -> None:
        self._rng = np.random.Generator(np.random.PCG64(self.seed))
        self.turb[:] = 0.0  # filters start at rest, as MATLAB's blocks do
        self.noise = np.empty((0, 5))

    def refill(self, rows: int | None = None) -> None:
        """The next block of unit normals (the one PCG64 stream, in order, drawn in compiled code:
        :mod:`tedhr_fmu.normals`): ``rows`` of them (default a block of 1024; a whole flight's at once are
        the rows its blocks would hold)."""
        self.noise = standard_normals(self._rng, self._BLOCK if rows is None else rows, _UNIT5)
        self.turb[TS_K] = 0.0

    def _xi(self) -> np.ndarray:
        if self._k >= len(self.noise):
            self.refill()
        k = self._k
        self.turb[TS_K] = k + 1
        return self.noise[k]

    def step(self, dt: float, h: float, V: float, w20: float, h_min_ft: float = 10.0,
             airspeed_min: float = 1.0) -> np.ndarray:
        """Turbulence [u, v, w] (wind axes) after advancing by dt at height h and airspeed V."""
        L_u, L_w, s_u, s_w = dryden_scales(h, w20, h_min_ft)
        return dryden_step(self.state, L_u, L_w, s_u, s_w, max(V, airspeed_min), dt, self._xi())

    def get_state(self) -> tuple:
        return (self.state.copy(), self._rng.bit_generator.state, self.noise.copy(), self._k)

    def set_state(self, s: tuple) -> None:
        self.state = s[0]
        self._rng.bit_generator.state = s[1]
        self.noise = s[2].copy()
        self.turb[TS_K] = s[3]


class WindField:
    """Total wind and density at (t, p, v): shear + Dryden + gust, and the 1976 density.

    ``sample(t, p, v)`` advances the turbulence from the previous sample to t (exactly
    discretised over that interval), so it must be called with non-decreasing t. One sample is
    one call of the compiled :func:`wind_sample_into` on the arrays ``state``, ``turbulence.turb``,
    ``turbulence.noise`` and ``params`` (what a fused plant step passes it directly).
    """

    def __init__(self, params: WindParams | None = None) -> None:
        self.params = params or WindParams()
        self.packed = pack_wind_params(self.params)
        self.turbulence = DrydenTurbulence(self.params.seed)
        self.state = np.zeros(WS_SIZE)
        self.reset()

    def reset(self) -> None:
        self.turbulence.reset()
        self.state[:] = 0.0

    @property
    def _t(self) -> float | None:
        return float(self.state[WS_T]) if self.state[WS_STARTED] else None

    @property
    def last_turbulence(self) -> np.ndarray:
        """Turbulence [u, v, w] (wind axes) of the last sample (a copy)."""
        return self.state[WS_LAST:WS_LAST + 3].copy()

    def sample(self, t: float, p: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, float]:
        """(wind [m/s] world ENU, rho [kg/m^3]) at time t for a vehicle at p moving with v."""
        out = np.empty(4)
        tb = self.turbulence
        t = float(t)
        p = np.asarray(p, dtype=float)
        v = np.asarray(v, dtype=float)
        code = wind_sample_into(self.state, tb.turb, tb.noise, self.packed, t, p, v, out)
        if code == WIND_NEED_NOISE:
            tb.refill()
            code = wind_sample_into(self.state, tb.turb, tb.noise, self.packed, t, p, v, out)
        self.check(code, t, p)
        return out[:3], float(out[3])

    def check(self, code: int, t: float, p: np.ndarray) -> None:
        """Raise the error a return code of :func:`wind_sample_into` at (t, p) stands for (none for
        WIND_OK)."""
        if code == WIND_BACKWARDS:
            raise ValueError(f"wind sampled backwards in time: t = {t} after {self._t}")
        if code == WIND_ALTITUDE:
            density(self.params.altitude_home + float(p[2]))  # raises the ValueError naming the altitude

    def get_state(self) -> tuple:
        return (self.turbulence.get_state(), self._t, self.last_turbulence)

    def set_state(self, s: tuple) -> None:
        self.turbulence.set_state(s[0])
        self.state[WS_STARTED] = 0.0 if s[1] is None else 1.0
        self.state[WS_T] = 0.0 if s[1] is None else s[1]
        self.state[WS_LAST:WS_LAST + 3] = s[2]
