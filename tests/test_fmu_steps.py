"""The slaves' compiled doStep (one core call on the flat buffer) keeps the error paths of the method
calls it replaced: the core's error, outputs left as they were, the controllers' hold. In process, on
the real slave classes (what the FMUs' binary calls)."""

from __future__ import annotations

import numpy as np
import pytest

from tedhr_fmu.fmus.slaves import FmuError, TedhrHC, TedhrPlant, TedhrWind
from tedhr_fmu.params import WindParams
from tedhr_fmu.wind import WindField


def _started(cls, *indexed, **params):
    """A slave in step mode with parameters set by name, and ``indexed`` (name, value, index) ones."""
    s = cls(instance_name="t")
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    for name, value in params.items():
        s._set_param(name, value)
    for name, value, i in indexed:
        s._set_param(name, value, i)
    s.exit_initialization_mode()
    return s


def test_wind_outputs_are_the_core_samples_and_stay_put_on_an_altitude_error():
    """The outputs after each doStep are WindField.sample at t + h (the method, computed here on a second
    field); a vehicle above the 1976 atmosphere gets the core's error naming the altitude, and the
    outputs of the last good step stay."""
    s = _started(TedhrWind, w20=8.0, seed=5)
    core = WindField(WindParams(w20=8.0, seed=5))
    core.sample(0.0, np.zeros(3), np.zeros(3))
    for k in range(1500):  # more samples than one block of normals (1024): a refill on the way
        p, v = np.array([0.1, 0.0, 1.0 + 0.001 * k]), np.array([0.5, 0.0, 0.0])
        s._in["p"][:], s._in["v"][:] = p, v
        s.do_step(k * 0.01, 0.01)
        w, rho = core.sample(k * 0.01 + 0.01, p, v)  # t + h, as the slave forms it
        assert s._out["wind"].tolist() == w.tolist() and s._out["rho"][0] == rho
    before = s._out_block.copy()
    s._in["p"][2] = 2.0e5
    with pytest.raises(FmuError, match="altitude"):
        s.do_step(15.0, 0.01)
    assert s._out_block.tolist() == before.tolist()


def test_wind_refuses_to_go_backwards():
    s = _started(TedhrWind, w20=8.0)
    s.do_step(0.0, 0.5)
    s.time = 0.0  # a master's bookkeeping error past the slave's own time check: the core's check remains
    with pytest.raises(FmuError, match="backwards"):
        s.do_step(0.0, 0.1)


def test_controller_keeps_its_last_u_when_the_step_is_not_finite():
    """A measurement far outside anything flyable (1e308 m, m/s) gives a non-finite u: the error names u and
    the output keeps the last finite u; the bad-quaternion hold still holds it without stepping."""
    s = _started(TedhrHC)
    s._in["p_r"][2] = 1.0
    s.do_step(0.0, 0.01)
    good = s._out["u"].copy()
    assert np.all(np.isfinite(good)) and np.any(good != 0.0)
    s._in["p"][0] = s._in["v"][0] = 1e308
    with pytest.raises(FmuError, match=r"output u = \[.*\] is not finite"):
        s.do_step(0.01, 0.01)
    assert s._out["u"].tolist() == good.tolist()
    s._in["p"][0] = s._in["v"][0] = 0.0
    s._in["q"][:] = 0.0
    state = s._ctrl.kernel_args()[0].copy()
    s.do_step(0.02, 0.01)
    assert s._out["u"].tolist() == good.tolist()  # held, and the controller not stepped:
    assert np.array_equal(s._ctrl.kernel_args()[0], state, equal_nan=True)  # (NaN since the bad step, as before)


def test_plant_state_round_trips_through_the_fmu_state():
    """The plant advances its state in place; a restored state is the one saved (not a stale array)."""
    s = _started(TedhrPlant, ("p_start", 1.0, 2))
    s._in["u"][:] = 1500.0
    for k in range(10):
        s.do_step(k * 0.01, 0.01)
    saved = s._get_fmu_state()
    a = [s.do_step(0.1 + k * 0.01, 0.01) and s._out_block.copy() for k in range(10)]
    s._set_fmu_state(saved)
    b = [s.do_step(0.1 + k * 0.01, 0.01) and s._out_block.copy() for k in range(10)]
    assert np.array_equal(np.array(a), np.array(b)) and not np.array_equal(a[0], a[-1])
