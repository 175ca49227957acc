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
from .atmosphere import density
from .params import FT, WindParams

SQRT3 = math.sqrt(3.0)


def shear_speed(h: float, w20: float, z0_ft: float = 0.15) -> float:
    """MIL-F-8785C log-law mean wind speed at height h [m] above ground [m/s]."""
    h_ft = h / FT
    if h_ft <= z0_ft:
        return 0.0
    return w20 * math.log(h_ft / z0_ft) / math.log(20.0 / z0_ft)


def gust(t: float, amplitude: np.ndarray, start: float = 25.0, length: float = 2.0) -> np.ndarray:
    """Discrete 1 - cos gust velocity at time t [m/s] (world)."""
    a = np.asarray(amplitude, dtype=float)
    if t < start:
        return np.zeros(3)
    if t >= start + length:
        return a.copy()
    return 0.5 * a * (1.0 - math.cos(math.pi * (t - start) / length))


def dryden_scales(h: float, w20: float, h_min_ft: float = 10.0) -> tuple[float, float, float, float]:
    """(L_u, L_w [m], sigma_u, sigma_w [m/s]) of the low-altitude Dryden model at height h [m]."""
    h_ft = min(max(h / FT, h_min_ft), 1000.0)
    k = 0.177 + 0.000823 * h_ft
    L_u = h_ft / k ** 1.2 * FT
    L_w = h_ft * FT
    sigma_w = 0.1 * w20
    return L_u, L_w, sigma_w / k ** 0.4, sigma_w


def dryden_psd(omega: np.ndarray, sigma: float, L: float, V: float, component: str) -> np.ndarray:
    """One-sided MIL-F-8785C Dryden PSD [(m/s)^2 / (rad/s)] at temporal frequency omega [rad/s]."""
    w = np.asarray(omega, dtype=float) * L / V
    if component == "u":
        return sigma ** 2 * 2.0 * L / (math.pi * V) / (1.0 + w ** 2)
    return sigma ** 2 * L / (math.pi * V) * (1.0 + 3.0 * w ** 2) / (1.0 + w ** 2) ** 2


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
    return out


class DrydenTurbulence:
    """Seeded Dryden turbulence, advanced by arbitrary intervals; reproducible from the seed."""

    _BLOCK = 1024

    def __init__(self, seed: int = 0) -> None:
        self.seed = int(seed)
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.Generator(np.random.PCG64(self.seed))
        self.state = np.zeros(5)  # filters start at rest, as MATLAB's blocks do
        self._noise = np.empty((0, 5))
        self._k = 0

    def _xi(self) -> np.ndarray:
        if self._k >= len(self._noise):
            self._noise = self._rng.standard_normal((self._BLOCK, 5))
            self._k = 0
        xi = self._noise[self._k]
        self._k += 1
        return xi

    def step(self, dt: float, h: float, V: float, w20: float, h_min_ft: float = 10.0,
             airspeed_min: float = 1.0) -> np.ndarray:
        """Turbulence [u, v, w] (wind axes) after advancing by dt at height h and airspeed V."""
        L_u, L_w, s_u, s_w = dryden_scales(h, w20, h_min_ft)
        return dryden_step(self.state, L_u, L_w, s_u, s_w, max(V, airspeed_min), dt, self._xi())

    def get_state(self) -> tuple:
        return (self.state.copy(), self._rng.bit_generator.state, self._noise.copy(), self._k)

    def set_state(self, s: tuple) -> None:
        self.state = s[0].copy()
        self._rng.bit_generator.state = s[1]
        self._noise = s[2].copy()
        self._k = s[3]


class WindField:
    """Total wind and density at (t, p, v): shear + Dryden + gust, and the 1976 density.

    ``sample(t, p, v)`` advances the turbulence from the previous sample to t (exactly
    discretised over that interval), so it must be called with non-decreasing t.
    """

    def __init__(self, params: WindParams | None = None) -> None:
        self.params = params or WindParams()
        d = math.radians(self.params.direction_deg)
        self._dir = np.array([math.cos(d), math.sin(d), 0.0])
        self._lat = np.array([-math.sin(d), math.cos(d), 0.0])
        self.turbulence = DrydenTurbulence(self.params.seed)
        self.reset()

    def reset(self) -> None:
        self.turbulence.reset()
        self._t = None
        self.last_turbulence = np.zeros(3)

    def sample(self, t: float, p: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, float]:
        """(wind [m/s] world ENU, rho [kg/m^3]) at time t for a vehicle at p moving with v."""
        wp = self.params
        h = max(float(p[2]), 0.0)
        mean = shear_speed(h, wp.w20, wp.z0_ft) * self._dir
        wind = mean + gust(t, wp.gust_amplitude, wp.gust_start, wp.gust_length)
        if wp.w20 > 0.0 and wp.turbulence:
            dt = 0.0 if self._t is None else t - self._t
            if dt < 0:
                raise ValueError(f"wind sampled backwards in time: t = {t} after {self._t}")
            if dt > 0 or self._t is None:
                V = float(np.linalg.norm(mean - np.asarray(v, dtype=float)))
                self.last_turbulence = self.turbulence.step(dt, h, V, wp.w20, wp.h_min_ft, wp.airspeed_min)
            tu = self.last_turbulence
            wind = wind + tu[0] * self._dir + tu[1] * self._lat + np.array([0.0, 0.0, tu[2]])
        self._t = t
        return wind, density(wp.altitude_home + float(p[2]))

    def get_state(self) -> tuple:
        return (self.turbulence.get_state(), self._t, self.last_turbulence.copy())

    def set_state(self, s: tuple) -> None:
        self.turbulence.set_state(s[0])
        self._t = s[1]
        self.last_turbulence = s[2].copy()
