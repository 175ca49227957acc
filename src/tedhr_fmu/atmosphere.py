"""U.S. Standard Atmosphere 1976 (COESA), as MATLAB's ``atmoscoesa`` uses it.

Seven layers of constant lapse rate in geopotential altitude H from 0 to 84 852 m, plus
the 1976 standard's own extension of the first layer down to H = -5000 m. Outside
[-5000, 84852] m a :class:`ValueError` names the altitude and the range (no silent
clamp). In each layer with base b:

    T = T_b + L_b (H - H_b)
    p = p_b (T_b / T)^(g0 M0 / (R* L_b))          (L_b != 0)
    p = p_b exp(-g0 M0 (H - H_b) / (R* T_b))      (L_b == 0)
    rho = p M0 / (R* T)

In the troposphere this is docs/design.md's T = 288.15 - 0.0065 H, p = 101325 (T/288.15)^5.2559.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import jit

G0 = 9.80665            # m/s^2
R_STAR = 8314.32        # J/(kmol K), 1976 value
M0 = 28.9644            # kg/kmol
R_AIR = R_STAR / M0     # 287.053 J/(kg K)
EARTH_RADIUS = 6356766.0  # m, for geometric <-> geopotential
H_MIN, H_MAX = -5000.0, 84852.0

_H_BASE = (0.0, 11000.0, 20000.0, 32000.0, 47000.0, 51000.0, 71000.0)
_LAPSE = (-0.0065, 0.0, 0.001, 0.0028, 0.0, -0.0028, -0.002)


def _bases() -> tuple[tuple[float, ...], tuple[float, ...]]:
    T, p = [288.15], [101325.0]
    for i in range(len(_H_BASE) - 1):
        dH = _H_BASE[i + 1] - _H_BASE[i]
        Tn = T[i] + _LAPSE[i] * dH
        if _LAPSE[i] == 0.0:
            pn = p[i] * math.exp(-G0 * M0 * dH / (R_STAR * T[i]))
        else:
            pn = p[i] * (T[i] / Tn) ** (G0 * M0 / (R_STAR * _LAPSE[i]))
        T.append(Tn)
        p.append(pn)
    return tuple(T), tuple(p)


_T_BASE, _P_BASE = _bases()


def geopotential(h_geometric: float) -> float:
    """Geopotential altitude of a geometric altitude [m]."""
    return EARTH_RADIUS * h_geometric / (EARTH_RADIUS + h_geometric)


_H_BASE_A = np.array(_H_BASE)
_LAPSE_A = np.array(_LAPSE)
_T_BASE_A = np.array(_T_BASE)
_P_BASE_A = np.array(_P_BASE)


@jit
def _layers(H: float, H_base: np.ndarray, lapse: np.ndarray, T_base: np.ndarray,
            p_base: np.ndarray) -> tuple[float, float, float]:
    """(T, p, rho) at geopotential altitude H inside the range (the layer formulas of the module docstring)."""
    i = 0
    while i + 1 < len(H_base) and H >= H_base[i + 1]:
        i += 1
    Tb, pb, Lb, Hb = T_base[i], p_base[i], lapse[i], H_base[i]
    T = Tb + Lb * (H - Hb)
    if Lb == 0.0:
        p = pb * math.exp(-G0 * M0 * (H - Hb) / (R_STAR * Tb))
    else:
        p = pb * (Tb / T) ** (G0 * M0 / (R_STAR * Lb))
    return T, p, p / (R_AIR * T)


def standard_atmosphere(H: float) -> tuple[float, float, float]:
    """Temperature [K], pressure [Pa], density [kg/m^3] at geopotential altitude H [m]."""
    H = float(H)
    if not (H_MIN <= H <= H_MAX):
        raise ValueError(f"altitude {H!r} m is outside the 1976 Standard Atmosphere range "
                         f"[{H_MIN:g}, {H_MAX:g}] m (geopotential)")
    return _layers(H, _H_BASE_A, _LAPSE_A, _T_BASE_A, _P_BASE_A)


@jit
def density_kernel(h_geometric: float) -> float:
    """:func:`density` compiled, for the compiled wind sample; -1 when the altitude is outside the
    range (the caller raises :func:`density`'s error)."""
    H = EARTH_RADIUS * h_geometric / (EARTH_RADIUS + h_geometric)  # geopotential()
    if not (H_MIN <= H <= H_MAX):
        return -1.0
    return _layers(H, _H_BASE_A, _LAPSE_A, _T_BASE_A, _P_BASE_A)[2]


def density(h_geometric: float) -> float:
    """Air density [kg/m^3] at a geometric altitude [m] (the plant's ``rho`` input)."""
    rho = density_kernel(float(h_geometric))
    return rho if rho >= 0.0 else standard_atmosphere(geopotential(h_geometric))[2]


def density_table(H: np.ndarray) -> np.ndarray:
    """Density at an array of geopotential altitudes."""
    return np.array([standard_atmosphere(h)[2] for h in np.asarray(H, dtype=float).reshape(-1)])
