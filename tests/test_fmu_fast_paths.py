"""The slaves' get_real/set_real fast paths behave exactly like pythonfmu's general path.

The general path (``Fmi2Slave.get_real/set_real``: one registered getter/setter per variable)
is the reference: same values, same order of side effects, same errors and messages, also
after an FMU-state restore. The slaves are used in process, without the FMI wrapper.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pythonfmu.fmi2slave import Fmi2Slave
from pythonfmu.variables import Real

from tedhr_fmu.fmus.errors import FmuError
from tedhr_fmu.fmus.slaves import SLAVES, TedhrPlant


def make(cls):
    s = cls(instance_name="t", resources=".", visible=False)
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    return s


def reals(s, causality=None):
    return [vr for vr, v in s.vars.items() if isinstance(v, Real) and (causality is None or v.causality.name == causality)]


def general_get(s, vrs):
    return s._guard(Fmi2Slave.get_real.__get__(s), vrs)


def general_set(s, vrs, values):
    return s._guard(Fmi2Slave.set_real.__get__(s), vrs, values)


def error_of(fn, *args):
    with pytest.raises(FmuError) as e:
        fn(*args)
    return str(e.value)


@pytest.mark.parametrize("cls", SLAVES, ids=lambda c: c.__name__)
def test_get_real_equals_general_path(cls):
    s = make(cls)
    s.do_step(0.0, 0.01)
    every = reals(s)
    rng = np.random.default_rng(1)
    subsets = [every, every[::-1], every[:1], [every[-1]] * 3, list(rng.permutation(every)), []]
    for vrs in subsets * 2:  # the second round hits the cached plans
        fast, ref = s.get_real(list(vrs)), general_get(s, list(vrs))
        assert fast == ref and all(type(x) is float for x in fast)


@pytest.mark.parametrize("cls", SLAVES, ids=lambda c: c.__name__)
def test_set_real_equals_general_path(cls):
    a, b = make(cls), make(cls)
    ins = reals(a, "input")
    rng = np.random.default_rng(2)
    for k in range(4):
        vrs = list(rng.permutation(ins)) if k % 2 else ins
        vals = [float(x) for x in rng.uniform(0.1, 2.0, len(vrs))]
        a.set_real(vrs, vals)
        general_set(b, vrs, vals)
        assert a.get_real(reals(a)) == general_get(b, reals(b))
        a.do_step(0.01 * k, 0.01)
        b.do_step(0.01 * k, 0.01)
        assert a.get_real(reals(a)) == general_get(b, reals(b))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("cls", SLAVES, ids=lambda c: c.__name__)
def test_non_finite_input_same_error_and_side_effects(cls, bad):
    a, b = make(cls), make(cls)
    ins = reals(a, "input")
    if not ins:
        pytest.skip("no inputs")
    vals = [0.5] * len(ins)
    vals[len(ins) // 2] = bad
    assert error_of(a.set_real, ins, vals) == error_of(general_set, b, ins, vals)
    assert "is not finite" in error_of(a.set_real, ins, vals)
    assert a.get_real(ins) == general_get(b, ins)  # the values before the bad one are set, as before


def test_sum_overflow_is_not_mistaken_for_a_non_finite_value():
    a, b = make(TedhrPlant), make(TedhrPlant)
    u = [vr for vr in reals(a, "input") if a.vars[vr].name.startswith("u[")]
    vals = [1.5e308] * len(u)  # finite, but their sum overflows
    a.set_real(u, vals)
    general_set(b, u, vals)
    assert a.get_real(u) == general_get(b, u) == vals


def test_rho_minimum_same_error_and_side_effects():
    a, b = make(TedhrPlant), make(TedhrPlant)
    ins = reals(a, "input")
    vals = [1.0] * len(ins)
    vals[[a.vars[vr].name for vr in ins].index("rho")] = -1.0
    msg = error_of(a.set_real, ins, vals)
    assert msg == error_of(general_set, b, ins, vals)
    assert "input rho = -1.0; allowed a density >= 0 [kg/m3]" in msg
    assert a.get_real(ins) == general_get(b, ins)


def test_other_references_take_the_general_path():
    s = make(TedhrPlant)
    mass = next(vr for vr, v in s.vars.items() if v.name == "mass")
    out = reals(s, "output")[0]
    assert s.get_real([mass, out]) == general_get(s, [mass, out])  # parameters are readable
    # unknown and non-Real references: the general path's error
    for bad in ([10 ** 6], [out, 10 ** 6]):
        assert error_of(s.get_real, bad) == error_of(general_get, s, bad)
        assert error_of(s.set_real, bad, [1.0] * len(bad)) == error_of(general_set, s, bad, [1.0] * len(bad))
    # fixed parameters after initialisation: the same refusal
    assert "is fixed" in error_of(s.set_real, [mass], [2.0])
    assert error_of(s.set_real, [mass], [2.0]) == error_of(general_set, s, [mass], [2.0])


@pytest.mark.parametrize("cls", SLAVES, ids=lambda c: c.__name__)
def test_fast_paths_after_state_restore(cls):
    s = make(cls)
    ins = reals(s, "input")
    s.set_real(ins, [0.3] * len(ins))
    s.do_step(0.0, 0.01)
    state = s._get_fmu_state()
    before = s.get_real(reals(s))
    s.set_real(ins, [0.7] * len(ins))
    s.do_step(0.01, 0.01)
    s._set_fmu_state(state)
    assert s.get_real(reals(s)) == before == general_get(s, reals(s))
    s.set_real(ins, [0.9] * len(ins))  # writes reach what the slave's own code reads
    assert general_get(s, ins) == [0.9] * len(ins)
    assert all(np.all(v == 0.9) for v in s._in.values())
