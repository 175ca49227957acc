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
    # the default profile's (calibrated) inertia and layout: Hexa-X, rotor 1 clockwise
    np.testing.assert_array_equal(vp.J, np.diag([0.03, 0.03, 0.036]))
    assert vp.rotor_azimuth_offset == math.pi / 6 and vp.rotor1_spin == -1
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


# ---- issue 13 item 9: every value type-checked; item 2/6/10: every parameter bounded ----

from tedhr_fmu.scenarios import InitialState, ReferenceSpec, Scenario  # noqa: E402

ALL_CLASSES = [P.VehicleParams, P.WindParams, P.SensorParams, P.TimingParams, P.KpiParams, P.FCGains,
               P.HCGains, ReferenceSpec, InitialState]


def _typed_fields():
    for cls in ALL_CLASSES:
        for f in fields(cls):
            yield cls, f


@pytest.mark.parametrize("cls, f", list(_typed_fields()), ids=lambda x: getattr(x, "name", getattr(x, "__name__", "")))
def test_every_field_refuses_the_wrong_type(cls, f):
    """A string for anything, a boolean for a number, a string or a number for a boolean: refused with
    the key, the type given and the allowed values (before: "1" and true became 1.0, "false" True)."""
    default = getattr(cls(), f.name)
    if isinstance(default, bool):
        bad = ["false", "off", 0, 1.0, None]
        allowed = "true or false"
    elif isinstance(default, str):
        bad = [1, True, None]
        allowed = "allowed"
    elif isinstance(default, tuple):
        bad = ["1", [str(x) for x in default], [True] * len(default), None]
        allowed = "vector"
    else:
        bad = [str(default), True, False, None, [default]]
        allowed = "allowed"
    for value in bad:
        with pytest.raises(ParameterError) as exc:
            cls(**{f.name: value})
        msg = str(exc.value)
        assert f.name in msg and allowed in msg, msg
        if isinstance(value, str) and not isinstance(default, tuple):
            assert "a string" in msg, msg


def test_every_numeric_field_has_a_bound_with_a_reason():
    """One table, BOUNDS, bounds every number and vector (a new field without one fails here)."""
    for cls, f in _typed_fields():
        default = getattr(cls(), f.name)
        if isinstance(default, bool) or (cls is ReferenceSpec and f.name == "attitude"):
            continue
        b = P.parameter_bound(cls, f.name)
        assert b is not None, f"{cls.__name__}.{f.name} has no entry in params.BOUNDS"
        assert b.why, f"{cls.__name__}.{f.name} has no reason"
        if not b.choices:
            assert math.isfinite(b.lo) and math.isfinite(b.hi), f"{cls.__name__}.{f.name} is unbounded"
            comps = default if isinstance(default, tuple) else (default,)
            assert all(b.contains(float(x)) for x in comps), f"default of {cls.__name__}.{f.name} outside"
            # just beyond either end is refused, naming the parameter and the reason
            for beyond in (b.lo - 1.0 - abs(b.lo), b.hi + 1.0 + abs(b.hi)):
                value = tuple([beyond] * len(default)) if isinstance(default, tuple) else beyond
                if f.name == "inertia":
                    value = (beyond, 0.0, 0.0, 0.0, beyond, 0.0, 0.0, 0.0, beyond)
                with pytest.raises(ParameterError, match=f.name) as exc:
                    cls(**{f.name: value})
                assert b.why in str(exc.value) or f.name in ("spin_max", "h_min_ft"), str(exc.value)


@pytest.mark.parametrize("section, key, value, words", [
    ("timing", "duration", "1", ["duration = '1'", "a string", "(0, 3600] s"]),
    ("reference", "radius", "2", ["radius = '2'", "a string", "[0, 100] m"]),
    ("sensors", "enabled", "false", ["enabled = 'false'", "a string", "true or false"]),
    ("wind", "turbulence", "off", ["turbulence = 'off'", "a string", "true or false"]),
    ("vehicle", "mass", True, ["mass = True", "a boolean", "(0, 100] kg"]),
])
def test_issue_values_refused_in_scenarios(section, key, value, words):
    """The values of issue 13 item 9, as a scenario file gives them."""
    with pytest.raises(ParameterError) as exc:
        Scenario.from_dict({section: {key: value}})
    assert f"[{section}]" in str(exc.value)
    for w in words:
        assert w in str(exc.value), str(exc.value)


@pytest.mark.parametrize("cls, name, value, why", [
    (P.WindParams, "gust_amplitude", (1e30, 0.0, 0.0), "gust"),      # item 2: 1e30 crashed the bridge
    (P.WindParams, "w20", 1e30, "MIL-F-8785C"),
    (P.HCGains, "k_pp", 3e38, ""), (P.HCGains, "k_att", 3e38, ""),   # item 6: accepted in flight
    (P.FCGains, "r_f", 1e-45, ""),                                     # item 1: singular R
    (P.TimingParams, "duration", 1e6, "recorded in memory"),          # item 10: MemoryError
    (P.TimingParams, "max_step", 1e-9, "RK4"),                       # item 10: hang
    (P.TimingParams, "max_step", 1e-300, "RK4"),                     # item 10: silently one step
])
def test_issue_values_out_of_bounds(cls, name, value, why):
    with pytest.raises(ParameterError, match=name) as exc:
        cls(**{name: value})
    assert why in str(exc.value) and "allowed" in str(exc.value)


def test_duration_needs_a_step_and_fits_in_memory():
    """Zero steps gave NaN KPIs in kpis.json; more than MAX_SAMPLES steps a MemoryError."""
    with pytest.raises(ParameterError, match="at least one step"):
        P.TimingParams(duration=0.004)
    assert P.TimingParams(duration=0.01).duration == 0.01
    with pytest.raises(ParameterError, match="at most 360000"):
        P.TimingParams(rate=1000.0, duration=3600.0)  # within each bound, 3.6 million steps together
    assert P.TimingParams(duration=P.MAX_DURATION).duration == 3600.0


def test_record_columns_matches_the_loop():
    from tedhr_fmu.loop import SERIES_COLUMNS
    assert P.RECORD_COLUMNS == sum(n for _, n in SERIES_COLUMNS.values())


def test_numbers_are_stored_as_float_and_vectors_as_tuples():
    vp = P.VehicleParams(mass=3, inertia=np.array([0.06, 0.06, 0.11]))
    assert type(vp.mass) is float and vp.mass == 3.0
    assert vp.inertia == (0.06, 0.0, 0.0, 0.0, 0.06, 0.0, 0.0, 0.0, 0.11)
    assert P.WindParams(gust_amplitude=[1, 2, 3]).gust_amplitude == (1.0, 2.0, 3.0)
    assert P.SensorParams(enabled=np.bool_(False)).enabled is False


def test_validate_parameter_change():
    """The single-change check for the bridge: the whole object is validated, the old one kept."""
    w = P.WindParams()
    w2 = P.validate_parameter_change(w, "gust_amplitude[1]", 2.5)
    assert w2.gust_amplitude == (0.0, 2.5, 0.0) and w.gust_amplitude == (0.0, 0.0, 0.0)
    assert P.validate_parameter_change(P.HCGains(), "k_pp", 40).k_pp == 40.0
    with pytest.raises(ParameterError, match=r"gust_amplitude\[0\]"):
        P.validate_parameter_change(w, "gust_amplitude[0]", 1e30)
    with pytest.raises(ParameterError, match="h_min_ft"):   # a cross-field rule: h_min_ft > z0_ft
        P.validate_parameter_change(w, "h_min_ft", 0.1)
    with pytest.raises(ParameterError, match="unknown WindParams parameter 'speed'"):
        P.validate_parameter_change(w, "speed", 1.0)
    with pytest.raises(ParameterError, match="no such component"):
        P.validate_parameter_change(w, "gust_amplitude[5]", 1.0)
    with pytest.raises(ParameterError, match="a string"):
        P.validate_parameter_change(P.HCGains(), "k_pp", "40")
    b = P.parameter_bound(P.HCGains, "k_pp")
    assert b.lo > 0 and b.hi < 3e38


def _gain_ends():
    for cls in (P.FCGains, P.HCGains):
        for f in fields(cls):
            b = P.parameter_bound(cls, f.name)
            if b is not None:
                yield cls, f.name, b.lo
                yield cls, f.name, b.hi


@pytest.mark.parametrize("cls, name, value", list(_gain_ends()),
                         ids=lambda x: getattr(x, "__name__", str(x)))
def test_gain_bounds_are_stable_ranges(cls, name, value):
    """Each gain at either end of its documented range, the others at a built-in profile's values,
    still flies scenario A's take-off, circle and first attitude step: a change within the range
    does not destabilise the vehicle of that profile (independent truth: the closed loop itself,
    core physics, delay, noise). The legacy-design profile first; where the bound's reason names
    the paper profile, that one (its lighter vehicle takes a stiffer attitude loop)."""
    from tedhr_fmu.orchestrator.run import apply_overrides
    from tedhr_fmu.orchestrator.scenarios import load_scenario
    from tedhr_fmu.controllers.fc import FlatnessController
    from tedhr_fmu.controllers.hc import HierarchicalController
    from tedhr_fmu.loop import simulate
    from tedhr_fmu.profiles import load_profile
    b = P.parameter_bound(cls, name)
    names = ["legacy-design"] + (["paper"] if "paper" in b.why else [])
    flown = []
    for prof in names:
        sc = apply_overrides(load_scenario("A", load_profile(prof)), seed=1, duration=12.0)
        kind = FlatnessController if cls is P.FCGains else HierarchicalController
        base = sc.fc if cls is P.FCGains else sc.hc
        ctrl = kind(sc.vehicle, base.replace(**{name: value}), sc.timing.rate)
        k = simulate(ctrl, sc.reference.build(), vehicle=sc.vehicle, wind=sc.wind, sensors=sc.sensors,
                     timing=sc.timing, kpi=sc.kpi, x0=sc.initial.state(), record=False).kpis
        flown.append((prof, k))
        if not k.diverged and k.e_p < 0.3 and k.e_a < 10.0:
            return
    pytest.fail(f"{cls.__name__}.{name} = {value} is unstable on every profile tried: {flown}")


@pytest.mark.parametrize("cls, name, value", [(P.HCGains, "k_att", 4000.0), (P.HCGains, "k_rate", 300.0),
                                              (P.FCGains, "q_omega", 1000.0)])
def test_gains_beyond_the_range_do_destabilise(cls, name, value):
    """The check above can fail: ten times past the upper end the same flight loses its attitude."""
    from tedhr_fmu.orchestrator.run import apply_overrides
    from tedhr_fmu.orchestrator.scenarios import load_scenario
    from tedhr_fmu.controllers.fc import FlatnessController
    from tedhr_fmu.controllers.hc import HierarchicalController
    from tedhr_fmu.loop import simulate
    sc = apply_overrides(load_scenario("A"), seed=1, duration=12.0)
    gains = object.__new__(cls)  # past the bound: built without the check
    for f in fields(cls):
        object.__setattr__(gains, f.name, value if f.name == name else getattr(cls(), f.name))
    kind = FlatnessController if cls is P.FCGains else HierarchicalController
    k = simulate(kind(sc.vehicle, gains, sc.timing.rate), sc.reference.build(), vehicle=sc.vehicle,
                 wind=sc.wind, sensors=sc.sensors, timing=sc.timing, kpi=sc.kpi, x0=sc.initial.state(),
                 record=False).kpis
    assert k.diverged or k.e_a > 10.0, k
    with pytest.raises(ParameterError, match=name):
        cls(**{name: value})


def doc_default(value) -> str:
    """A default as docs/parameters.md writes it (numbers to 6 significant digits)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(f"{x:g}" for x in value) + "]"
    if isinstance(value, str):
        return repr(value)
    return f"{value:g}"


def test_docs_list_every_bound():
    """docs/parameters.md lists every field with the allowed values and the reason of BOUNDS."""
    from pathlib import Path
    doc = (Path(__file__).resolve().parents[1] / "docs" / "parameters.md").read_text()
    rows = {}
    section = None
    for line in doc.splitlines():
        if line.startswith("### "):
            section = line.split("`")[1]
        elif line.startswith("| `") and section:
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[(section, cells[0].strip("`"))] = cells
    for cls, f in _typed_fields():
        assert (cls.__name__, f.name) in rows, f"{cls.__name__}.{f.name} missing in docs/parameters.md"
        # the default column is the class's default (the default profile's value)
        assert rows[(cls.__name__, f.name)][2] == doc_default(getattr(cls(), f.name)), (cls.__name__, f.name)
        b = P.parameter_bound(cls, f.name)
        if b is not None:
            cells = rows[(cls.__name__, f.name)]
            assert cells[3].startswith(b.text()) and cells[4] == b.why, (cells, b)


def test_integer_choices():
    """An integer parameter may be a set of values (e.g. a spin direction of -1 or +1)."""
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class Demo(P._Params):
        spin: int = 1

    P.BOUNDS["Demo"] = {"spin": P.Bound(why="a direction", choices=(-1, 1))}
    try:
        assert Demo(spin=-1).spin == -1 and Demo(spin=1.0).spin == 1
        with pytest.raises(ParameterError, match=r"spin = 0; allowed one of -1, 1: a direction"):
            Demo(spin=0)
        with pytest.raises(ParameterError, match="a boolean"):
            Demo(spin=True)
    finally:
        del P.BOUNDS["Demo"]


def test_rotor1_spin_is_a_sign():
    """+1 and -1 as int or as the float a TOML file, an FMI Real or MAVLink REAL32 gives; stored as int."""
    for v, want in ((1, 1), (-1, -1), (1.0, 1), (-1.0, -1)):
        vp = P.VehicleParams(rotor1_spin=v)
        assert vp.rotor1_spin == want and type(vp.rotor1_spin) is int
    assert P.VehicleParams(rotor_azimuth_offset=math.pi).rotor_azimuth_offset == math.pi
