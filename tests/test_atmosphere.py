"""U.S. Standard Atmosphere 1976 against the standard's own tables (docs/design.md §4).

Independent truth: the tabulated values of the 1976 standard (NOAA/NASA/USAF,
NOAA-S/T 76-1562) and the closed-form troposphere law of docs/design.md. Note on the
11 000 m density: the standard tabulates 0.36480 kg/m^3 at *geometric* altitude
Z = 11 000 m (H = 10 981 m); at *geopotential* H = 11 000 m (the tropopause, T =
216.65 K, p = 22 632 Pa) the density is 22632.06 / (287.053 * 216.65) = 0.36392 kg/m^3.
Both are checked below with the altitude kind they belong to.
"""

import math

import numpy as np
import pytest

from tedhr_fmu import atmosphere

# 1976 table, geopotential altitude H [m] -> density [kg/m^3]. docs/design.md's values; up to 5000 m
# the geometric/geopotential difference is below 0.05 % (within the 0.1 % tolerance); at
# 11000 m it is 0.24 %, so the geopotential (tropopause) value is used there.
GEOPOTENTIAL_DENSITY = {0.0: 1.2250, 1000.0: 1.1117, 2000.0: 1.0066, 5000.0: 0.73643, 11000.0: 0.36392}
# 1976 table, geometric altitude Z [m] -> density [kg/m^3]
GEOMETRIC_DENSITY = {0.0: 1.2250, 1000.0: 1.1117, 2000.0: 1.0066, 5000.0: 0.73643, 11000.0: 0.36480}
# Layer-base pressures of the 1976 standard (geopotential H [m] -> p [Pa], T [K])
LAYER_BASES = {0.0: (101325.0, 288.15), 11000.0: (22632.1, 216.65), 20000.0: (5474.89, 216.65),
               32000.0: (868.019, 228.65), 47000.0: (110.906, 270.65), 51000.0: (66.9389, 270.65),
               71000.0: (3.95642, 214.65)}


@pytest.mark.parametrize("H, rho_table", sorted(GEOPOTENTIAL_DENSITY.items()))
def test_density_at_geopotential_altitude_matches_1976_table(H, rho_table):
    rho = atmosphere.standard_atmosphere(H)[2]
    assert rho == pytest.approx(rho_table, rel=1e-3)


@pytest.mark.parametrize("Z, rho_table", sorted(GEOMETRIC_DENSITY.items()))
def test_density_at_geometric_altitude_matches_1976_table(Z, rho_table):
    """The plant's rho input: geometric altitude, converted to geopotential inside."""
    assert atmosphere.density(Z) == pytest.approx(rho_table, rel=1e-3)


def test_sea_level_and_tropopause_temperature_and_pressure():
    T0, p0, _ = atmosphere.standard_atmosphere(0.0)
    T11, p11, _ = atmosphere.standard_atmosphere(11000.0)
    assert T0 == pytest.approx(288.15, abs=1e-9)
    assert p0 == pytest.approx(101325.0, abs=1e-6)
    assert T11 == pytest.approx(216.65, abs=1e-6)
    assert p11 == pytest.approx(22632.0, abs=1.0)


@pytest.mark.parametrize("H, pT", sorted(LAYER_BASES.items()))
def test_layer_base_pressure_and_temperature(H, pT):
    T, p, rho = atmosphere.standard_atmosphere(H)
    assert p == pytest.approx(pT[0], rel=1e-4)
    assert T == pytest.approx(pT[1], abs=1e-6)
    assert rho == pytest.approx(p / (287.053 * T), rel=1e-5)  # ideal gas, R = 287.053 J/(kg K)


@pytest.mark.parametrize("H", [0.0, 500.0, 3000.0, 7777.0, 10999.0])
def test_troposphere_closed_form_of_design_md(H):
    """docs/design.md: T = 288.15 - 0.0065 H, p = 101325 (T/288.15)^5.2559, rho = p / (287.053 T)."""
    T = 288.15 - 0.0065 * H
    p = 101325.0 * (T / 288.15) ** 5.2559
    rho = p / (287.053 * T)
    Tc, pc, rhoc = atmosphere.standard_atmosphere(H)
    assert Tc == pytest.approx(T, rel=1e-12)
    assert pc == pytest.approx(p, rel=1e-5)   # 5.2559 is the rounded exponent g0 M0 / (R* L)
    assert rhoc == pytest.approx(rho, rel=1e-5)


def test_geopotential_conversion():
    r0 = 6356766.0
    for Z in (0.0, 100.0, 11000.0, 50000.0):
        assert atmosphere.geopotential(Z) == pytest.approx(r0 * Z / (r0 + Z), rel=1e-14, abs=1e-12)
    assert atmosphere.geopotential(11000.0) == pytest.approx(10980.99, abs=0.01)


def test_density_decreases_monotonically_and_is_continuous():
    H = np.linspace(-5000.0, 84852.0, 4001)
    rho = atmosphere.density_table(H)
    assert np.all(np.diff(rho) < 0)
    # continuity across the layer boundaries
    for Hb in (11000.0, 20000.0, 32000.0, 47000.0, 51000.0, 71000.0):
        lo = atmosphere.standard_atmosphere(Hb - 1e-6)
        hi = atmosphere.standard_atmosphere(Hb + 1e-6)
        for a, b in zip(lo, hi):
            assert a == pytest.approx(b, rel=1e-8)


@pytest.mark.parametrize("H", [-5000.1, -10000.0, 84852.1, 90000.0, math.nan])
def test_out_of_range_altitude_raises_and_names_range(H):
    with pytest.raises(ValueError) as exc:
        atmosphere.standard_atmosphere(H)
    msg = str(exc.value)
    assert "-5000" in msg and "84852" in msg


def test_density_out_of_range_geometric_raises():
    with pytest.raises(ValueError, match="84852"):
        atmosphere.density(100000.0)
