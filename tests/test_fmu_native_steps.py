"""The slaves' C steps (fmus/native_steps.py, issue 26): fmi2DoStep runs without Python, and gives what
the Python step gives, bit for bit, through every rare case the Python step handles.

Each test drives two instances of the same FMU through fmpy and the FMUs' binary: one with its C step,
one whose C step is withheld at instantiation (``_native_step`` returning None, so every doStep is the
Python ``_advance`` of before). Both get the same inputs and calls, including what makes the C step
hand over to Python: the first step, noise blocks used up (sensors 512 draws, wind 1024), a controller
hold on inputs that are no attitude, a change of communication step, a state saved and restored, an
fmi2Reset, a non-finite output, a step after fmi2Terminate. Their outputs and log messages must be
equal; the Python steps the C instance took are counted, so a C step that never runs fails too.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from test_fmus import MODELS, Loaded, _controller_inputs, built  # noqa: E402,F401 (built: a fixture)

from fmpy.fmi1 import FMICallException  # noqa: E402

from tedhr_fmu._jit import ENABLED  # noqa: E402
from tedhr_fmu.fmus._base import TedhrSlave  # noqa: E402
from tedhr_fmu.geometry import hover_input  # noqa: E402
from tedhr_fmu.params import VehicleParams  # noqa: E402
from tedhr_fmu.references import make_reference  # noqa: E402
from tedhr_fmu.rotations import euler_to_quat  # noqa: E402

pytestmark = pytest.mark.skipif(not ENABLED, reason="no C steps without numba (TEDHR_JIT=0)")
N = 1300  # past one wind block (1024 draws) and two sensor blocks (512)


@pytest.fixture
def python_steps(monkeypatch):
    """Count the Python doSteps (``_advance``) per slave object; ``pair(path)`` -> (with C step, without)."""
    calls: dict[int, int] = {}
    advance, native = TedhrSlave._advance, TedhrSlave._native_step

    def counted(self, t, h):
        calls[id(self)] = calls.get(id(self), 0) + 1
        return advance(self, t, h)

    monkeypatch.setattr(TedhrSlave, "_advance", counted)
    made = []

    def pair(path):
        with_c = Loaded(path, "with_c")
        monkeypatch.setattr(TedhrSlave, "_native_step", lambda self: None)
        try:
            without = Loaded(path, "python")
        finally:
            monkeypatch.setattr(TedhrSlave, "_native_step", native)
        made.extend((with_c, without))
        return with_c, without

    yield pair, calls
    for f in made:
        f.close()


def _inputs(model: str, k: int) -> dict:
    """Deterministic inputs of step k; the controllers' q is no attitude on steps 40-44 (a hold)."""
    if model == "TedhrPlant":
        u = hover_input(VehicleParams()) * (1.0 + 0.02 * np.sin([k, k + 1, k + 2, k + 3, k + 4, k + 5]))
        return {"u": u, "wind": [2.0 * np.sin(0.01 * k), 1.0, 0.0], "rho": 1.2}
    if model == "TedhrWind":
        return {"p": [0.1 * k, 0.0, 1.0 + 0.01 * k], "v": [0.5, 0.0, 0.0]}
    if model == "TedhrSensors":
        e = 0.1 * np.sin([0.01 * k, 0.02 * k, 0.03 * k])
        return {"p": [0.0, 0.01 * k, 1.0], "v": [0.1, 0.0, 0.0], "q": euler_to_quat(e), "omega": [0.0, 0.01, 0.0]}
    if model in ("TedhrFC", "TedhrHC"):
        s, m = _controller_inputs(k, make_reference("steps"))
        q = np.zeros(4) if 40 <= k < 45 else m.q
        return dict(p=m.p, v=m.v, q=q, euler=m.euler, omega=m.omega, p_r=s.p, v_r=s.v, a_r=s.a, j_r=s.j,
                    euler_r=s.euler, euler_r_dot=s.euler_dot, euler_r_ddot=s.euler_ddot, q_r=s.q,
                    omega_r=s.omega, omega_r_dot=s.omega_dot)
    return {}


def _init(model: str) -> dict:
    return {"TedhrWind": {"w20": 10.0, "seed": 3}, "TedhrSensors": {"seed": 9},
            "TedhrPlant": {"p_start": [0.0, 0.0, 1.0]}}.get(model, {})


def _outputs(f: Loaded) -> np.ndarray:
    names = [v.name for v in f.md.modelVariables if v.causality == "output"]
    return np.array(f.fmu.getReal([f.vr[n] for n in names]))


def _fly(f: Loaded, model: str, k0: int, n: int) -> np.ndarray:
    out = []
    for k in range(k0, k0 + n):
        f.set(**_inputs(model, k))
        f.step(0.02 if k == 70 else 0.01)  # one longer step: the controllers warn, the C step hands over
        out.append(_outputs(f))
    return np.array(out)


@pytest.mark.parametrize("model", MODELS)
def test_c_step_equals_python_step_through_every_rare_case(built, python_steps, model):
    pair, calls = python_steps
    with_c, without = pair(built[model])
    for f in (with_c, without):
        f.init(**_init(model))
    a = [_fly(f, model, 0, N) for f in (with_c, without)]
    np.testing.assert_array_equal(a[0], a[1])
    # a state saved, flown past, restored and flown again; then fmi2Reset and the first steps again
    for f in (with_c, without):
        f.state, f.t_saved = f.fmu.getFMUstate(), f.t
    b = [_fly(f, model, N, 60) for f in (with_c, without)]
    for f in (with_c, without):
        f.fmu.setFMUstate(f.state)
        f.t = f.t_saved
    again = [_fly(f, model, N, 60) for f in (with_c, without)]
    np.testing.assert_array_equal(b[0], b[1])
    np.testing.assert_array_equal(again[0], b[0])
    for f in (with_c, without):
        f.fmu.freeFMUstate(f.state)
        f.fmu.reset()
        f.init(**_init(model))
    c = [_fly(f, model, 0, 100) for f in (with_c, without)]
    np.testing.assert_array_equal(c[0], c[1])
    np.testing.assert_array_equal(c[0], a[0][:100])
    assert [m.replace("'with_c'", "'inst'") for _, m in with_c.logs] == \
        [m.replace("'python'", "'inst'") for _, m in without.logs]
    # the Python steps the C instance took: the rare cases only
    steps = N + 60 + 60 + 100
    python = {id_: n for id_, n in calls.items()}
    assert sorted(python.values())[-1] == steps  # the instance without its C step: every step
    taken = sum(python.values()) - steps
    limit = {"TedhrPlant": 0, "TedhrReference": 0, "TedhrWind": 2, "TedhrSensors": 5}.get(model, 25)  # measured 0 0 1 4 19
    print(f"{model}: {taken} of {steps} steps in Python")
    assert taken <= limit, (model, taken)


@pytest.mark.parametrize("model", ["TedhrPlant", "TedhrHC"])
def test_errors_of_a_c_step_are_the_python_steps(built, python_steps, model):
    """A non-finite output (the plant in air of density 1e308 at 1e308 m/s; the controller at a measured position
    of 1e308 m moving at -1e308 m/s: inf - inf), a time going backwards and a step after fmi2Terminate: fmi2Error with the same
    message from both instances."""
    pair, _ = python_steps
    with_c, without = pair(built[model])
    bad = {"TedhrPlant": {"wind": [1e308, 0.0, 0.0], "rho": 1e308}, "TedhrHC": {"p": [1e308, 0.0, 0.0], "v": [-1e308, 0.0, 0.0]}}[model]
    messages = []
    for f in (with_c, without):
        f.init()
        f.set(**_inputs(model, 0))
        f.step(0.01)  # fine (the controller's first step, in Python: from here on its C step runs)
        f.set(**bad)
        with pytest.raises(FMICallException):
            f.step(0.01)
        errors = [f.logs[-1][1]]
        with pytest.raises(FMICallException):
            f.fmu.doStep(f.t - 1.0, 0.01)  # backwards in time
        errors.append(f.logs[-1][1])
        f.fmu.terminate()
        with pytest.raises(FMICallException):
            f.fmu.doStep(f.t, 0.01)
        errors.append(f.logs[-1][1])
        messages.append([m.replace("'with_c'", "'inst'").replace("'python'", "'inst'") for m in errors])
    assert messages[0] == messages[1]
    assert "not finite" in messages[0][0], messages[0]
    assert "backwards" in messages[0][1] and "after fmi2Terminate" in messages[0][2], messages[0]


@pytest.mark.parametrize("model", ["TedhrHC", "TedhrPlant"])
def test_a_masters_rounded_times_stay_in_c(built, python_steps, model):
    """A master whose t_k = k * h differs from the slave's t + h by rounding (0.07 + 0.01 is
    0.08000000000000002), and a controller step of 1/rate within rounding: the C step takes them all."""
    pair, calls = python_steps
    with_c, _ = pair(built[model])
    with_c.init()
    with_c.set(**_inputs(model, 100))
    with_c.fmu.doStep(0.0, 0.01)  # the controller's first step is Python's
    before = sum(calls.values())
    behind = 0
    for k in range(1, 300):
        t = k * 0.01
        behind += t < (k - 1) * 0.01 + 0.01
        with_c.set(**_inputs(model, 100 + k))  # past the hold of steps 40-44
        with_c.fmu.doStep(t, (k + 1) * 0.01 - t)  # h = 0.01 within rounding
    assert behind > 0  # the case is exercised
    assert sum(calls.values()) == before


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # the error numba prints
def test_a_c_step_that_raises_is_never_taken_for_a_step_made(built, python_steps, monkeypatch):
    """A numba cfunc that raises prints the error and returns 0; the binary takes 0 for "not made" and
    runs the Python step (before, 0 meant done: the step would have been skipped without a word)."""
    from numba import cfunc, types

    from tedhr_fmu.fmus import native_steps
    sig = types.int32(types.float64, types.float64, types.CPointer(types.intp), types.CPointer(types.float64))

    @cfunc(sig)
    def raises(t, h, p, c):
        return int(1.0 / (t - t))  # ZeroDivisionError: numba prints it and returns 0

    pair, calls = python_steps
    monkeypatch.setattr(native_steps, "address", lambda name: raises.address)
    with_bad_c, without = pair(built["TedhrPlant"])
    for f in (with_bad_c, without):
        f.init(**_init("TedhrPlant"))
    a = [_fly(f, "TedhrPlant", 0, 5) for f in (with_bad_c, without)]
    np.testing.assert_array_equal(a[0], a[1])
    assert sorted(calls.values()) == [5, 5]  # every step of both made in Python
