"""Parameter validation: every bad value raises ParameterError naming the parameter."""

import math
from dataclasses import fields

import numpy as np
import pytest

from tedhr_fmu import params as P
from tedhr_fmu.params import ParameterError

NAN = math.nan

VEHICLE_BAD = [
    ("mass", 0.0), ("mass", -1.0), ("mass", NAN), ("mass", -math.inf),
    ("tilt_alpha", math.pi / 2), ("tilt_alpha", -2.0), ("tilt_alpha", NAN),
    ("tilt_beta", math.pi / 2), ("tilt_beta", NAN),
    ("arm_length", 0.0), ("arm_length", NAN),
    ("inertia", (0.06, 0.01, 0, 0, 0.06, 0, 0, 0, 0.11)),          # not symmetric
    ("inertia", (1.0, 0, 0, 0, 1.0, 0, 0, 0, -1.0)),               # not positive definite
    ("inertia", (1.0, 2.0, 0, 2.0, 1.0, 0, 0, 0, 1.0)),            # symmetric, indefinite
    ("inertia", (0.06, 0.06, 0.0)),                                 # singular diagonal
    ("inertia", (0.06, NAN, 0.11)),
    ("inertia", (1.0, 2.0, 3.0, 4.0)),
    ("c_f", 0.0), ("c_f", NAN),
    ("c_tau_ratio", -0.01),
    ("spin_min", -1.0),
    ("spin_max", 0.0),
    ("area_lateral", -0.1), ("area_upper", -0.1), ("area_upper", NAN),
    ("drag_coefficient", -1.0),
    ("gravity", 0.0),
    ("rotor_azimuth_offset", 3.2), ("rotor_azimuth_offset", -3.2), ("rotor_azimuth_offset", NAN),
    ("rotor1_spin", 0), ("rotor1_spin", 2), ("rotor1_spin", 0.5), ("rotor1_spin", True), ("rotor1_spin", "cw"),
    ("rotor1_spin", NAN),
]


@pytest.mark.parametrize("name, value", VEHICLE_BAD)
def test_vehicle_rejects_bad_value(name, value):
    with pytest.raises(ParameterError, match=name):
        P.VehicleParams(**{name: value})


@pytest.mark.parametrize("name", ["mass", "arm_length", "c_f", "c_tau_ratio", "gravity", "area_lateral",
                                  "area_upper", "drag_coefficient"])
def test_vehicle_rejects_infinite_physical_constant(name):
    """+inf passes _check_range for every parameter without an upper bound; for these it gives
    NaN states (gravity, areas), a silently thrust-less vehicle (mass) or a LinAlgError (arm, c_f)."""
    with pytest.raises(ParameterError, match=name):
        P.VehicleParams(**{name: math.inf})


def test_spin_max_must_exceed_spin_min():
    with pytest.raises(ParameterError, match="spin_max"):
        P.VehicleParams(spin_min=10.0, spin_max=10.0)
    with pytest.raises(ParameterError, match="spin_max"):
        P.VehicleParams(spin_min=10.0, spin_max=5.0)
    assert P.VehicleParams(spin_min=10.0, spin_max=10.5).u_min == 100.0


def test_bad_drag_law():
    with pytest.raises(ParameterError, match="drag_law"):
        P.VehicleParams(drag_law="linear")


def test_coplanar_tilt_refused():
    with pytest.raises(ParameterError, match="tilt"):
        P.VehicleParams(tilt_alpha=0.0, tilt_beta=0.0)
    P.VehicleParams(tilt_alpha=0.0, tilt_beta=0.1)  # one tilt is enough


def test_vehicle_defaults_are_design_values():
    vp = P.VehicleParams()
    assert vp.mass == 3.5
    assert vp.tilt_alpha == pytest.approx(math.radians(25)) and vp.tilt_beta == pytest.approx(math.radians(10))
    assert vp.arm_length == 0.28
    np.testing.assert_array_equal(vp.J, np.diag([0.06, 0.06, 0.11]))
    assert vp.c_f == 3.9156e-3 and vp.c_tau_ratio == 0.015
    assert vp.u_min == 0.0 and vp.u_max == pytest.approx(6972.25)
    assert vp.area_lateral == 0.111 and vp.area_upper == 0.885
    assert vp.drag_law == "paper" and vp.gravity == 9.81


def test_inertia_diagonal_shorthand():
    vp = P.VehicleParams(inertia=(0.1, 0.2, 0.3))
    np.testing.assert_array_equal(vp.J, np.diag([0.1, 0.2, 0.3]))


WIND_BAD = [
    ("w20", -1.0), ("w20", 101.0), ("w20", NAN),
    ("z0_ft", 0.0), ("z0_ft", 20.0),
    ("direction_deg", 361.0),
    ("h_min_ft", 0.1),            # must exceed z0_ft = 0.15
    ("airspeed_min", 0.0),
    ("gust_start", -1.0),
    ("gust_length", 0.0),
    ("gust_amplitude", (1.0, NAN, 0.0)), ("gust_amplitude", (1.0, 2.0)),
    ("altitude_home", -6000.0), ("altitude_home", 90000.0),
]


@pytest.mark.parametrize("name, value", WIND_BAD)
def test_wind_rejects_bad_value(name, value):
    with pytest.raises(ParameterError, match=name):
        P.WindParams(**{name: value})


BAD_SEEDS = [-1, 1.5, True, 2 ** 31, 2 ** 63, NAN]  # seeds are FMI Integers (32-bit)


@pytest.mark.parametrize("cls", [P.WindParams, P.SensorParams])
@pytest.mark.parametrize("seed", BAD_SEEDS)
def test_bad_seed(cls, seed):
    with pytest.raises(ParameterError, match="seed"):
        cls(seed=seed)


@pytest.mark.parametrize("cls", [P.WindParams, P.SensorParams])
@pytest.mark.parametrize("seed", ["abc", None])
def test_non_numeric_seed_raises_parameter_error(cls, seed):
    """The module promises ParameterError naming the parameter for any bad value."""
    with pytest.raises(ParameterError, match="seed"):
        cls(seed=seed)


@pytest.mark.parametrize("value", ["heavy", None])
def test_non_numeric_mass_raises_parameter_error(value):
    with pytest.raises(ParameterError, match="mass"):
        P.VehicleParams(mass=value)


def test_good_seeds_accepted():
    assert P.WindParams(seed=2 ** 31 - 1).seed == 2 ** 31 - 1
    assert P.SensorParams(seed=np.int64(7)).seed == 7
    assert P.SensorParams(seed=3.0).seed == 3 and isinstance(P.SensorParams(seed=3.0).seed, int)


@pytest.mark.parametrize("name", ["var_p", "var_euler_deg", "var_v", "var_omega_deg"])
@pytest.mark.parametrize("value", [(1e-6, -1e-9, 1e-6), (1e-6, NAN, 1e-6), (1e-6, 1e-6)])
def test_sensor_rejects_bad_variance(name, value):
    with pytest.raises(ParameterError, match=name):
        P.SensorParams(**{name: value})


TIMING_BAD = [("rate", 0.0), ("rate", NAN), ("delay", -0.001), ("duration", 0.0), ("max_step", 0.0),
              ("max_step", 2.0)]


@pytest.mark.parametrize("name, value", TIMING_BAD)
def test_timing_rejects_bad_value(name, value):
    with pytest.raises(ParameterError, match=name):
        P.TimingParams(**{name: value})


def test_timing_defaults():
    tp = P.TimingParams()
    assert tp.rate == 100.0 and tp.dt == 0.01 and tp.delay == 0.012 and tp.duration == 60.0


def test_kpi_params():
    assert P.KpiParams().diverge_distance == 5.0
    with pytest.raises(ParameterError, match="diverge_distance"):
        P.KpiParams(diverge_distance=0.0)


@pytest.mark.parametrize("cls", [P.FCGains, P.HCGains])
def test_gains_must_be_positive(cls):
    for f in fields(cls):
        if f.type in ("bool", bool):
            continue
        for bad in (0.0, -1.0, NAN):
            with pytest.raises(ParameterError, match=f.name):
                cls(**{f.name: bad})


@pytest.mark.parametrize("cls", [P.VehicleParams, P.WindParams, P.SensorParams, P.TimingParams,
                                 P.KpiParams, P.FCGains, P.HCGains])
def test_from_dict_rejects_unknown_keys_and_round_trips(cls):
    with pytest.raises(ParameterError, match="bogus"):
        cls.from_dict({"bogus": 1.0})
    obj = cls()
    assert cls.from_dict(obj.to_dict()) == obj


def test_replace_validates():
    vp = P.VehicleParams()
    assert vp.replace(mass=4.0).mass == 4.0
    with pytest.raises(ParameterError, match="mass"):
        vp.replace(mass=-4.0)


def test_params_are_frozen_and_hashable():
    vp = P.VehicleParams()
    with pytest.raises(Exception):
        vp.mass = 1.0  # type: ignore[misc]
    assert hash(vp) == hash(P.VehicleParams())


def test_rotor1_spin_is_a_sign():
    """+1 and -1 as int or as the float a TOML file, an FMI Real or MAVLink REAL32 gives; stored as int."""
    for v, want in ((1, 1), (-1, -1), (1.0, 1), (-1.0, -1)):
        vp = P.VehicleParams(rotor1_spin=v)
        assert vp.rotor1_spin == want and type(vp.rotor1_spin) is int
    assert P.VehicleParams(rotor_azimuth_offset=math.pi).rotor_azimuth_offset == math.pi
