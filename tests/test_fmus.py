"""The FMUs as an importer sees them: built once with pythonfmu, loaded alone through fmpy.

Truth is independent of the slaves: the core objects called directly, the MIL-F-8785C
log law and the 1976 density table, the hover equilibrium, and a test-side list of the
dimensionless variables (every other Real must declare a unit).
"""

from __future__ import annotations

import json
import math
import os
import shlex
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE,  # noqa: E402
                       fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE)
from fmpy.validation import validate_fmu  # noqa: E402

from tedhr_fmu.fmus.errors import FmuError  # noqa: E402
from tedhr_fmu.controllers import make_controller  # noqa: E402
from tedhr_fmu.geometry import hover_input  # noqa: E402
from tedhr_fmu.params import SensorParams, VehicleParams  # noqa: E402
from tedhr_fmu.references import make_reference  # noqa: E402
from tedhr_fmu.rotations import euler_to_quat  # noqa: E402
from tedhr_fmu.sensors import Sensors, exact_measurement  # noqa: E402

MODELS = ("TedhrPlant", "TedhrWind", "TedhrReference", "TedhrSensors", "TedhrFC", "TedhrHC")
FT = 0.3048
# Real variables that are dimensionless by nature (test-side list, not the slaves' table)
DIMENSIONLESS = {"q", "q_r", "q_m", "q_start", "drag_coefficient", "f_min_ratio",
                 "q_p", "q_v", "q_att", "q_omega", "r_f", "r_tau"}


@pytest.fixture(scope="session")
def built(tmp_path_factory) -> dict[str, Path]:
    from tedhr_fmu.fmus.build import build_all
    out = tmp_path_factory.mktemp("fmus")
    paths = build_all(out)
    return {p.stem: p for p in paths}


class Loaded:
    """One FMU instance through fmpy, with its log messages captured."""

    def __init__(self, path: Path, name: str = "inst"):
        self.md = read_model_description(str(path))
        self.dir = extract(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.logs: list[tuple[int, str]] = []

        def logger(env, inst, status, category, message):
            self.logs.append((status, message.decode("utf-8", "replace")))

        from fmpy.fmi1 import calloc, free
        self._cb = fmi2CallbackFunctions()
        self._cb.logger = fmi2CallbackLoggerTYPE(logger)
        self._cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.fmu.instantiate(callbacks=self._cb, loggingOn=True)
        self.t = 0.0

    def init(self, **params):
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.set(**params)
        self.fmu.exitInitializationMode()
        self.t = 0.0

    def set(self, **values):
        for name, value in values.items():
            if np.ndim(value) == 0:
                self._set1(name, value)
            else:
                for i, x in enumerate(np.asarray(value).reshape(-1)):
                    self._set1(f"{name}[{i + 1}]", x)

    def _set1(self, name, value):
        vr, kind = [self.vr[name]], self.types[name]
        if kind == "Real":
            self.fmu.setReal(vr, [float(value)])
        elif kind == "Integer":
            self.fmu.setInteger(vr, [int(value)])
        elif kind == "Boolean":
            self.fmu.setBoolean(vr, [bool(value)])
        else:
            self.fmu.setString(vr, [str(value)])

    def get(self, name: str, n: int | None = None) -> np.ndarray:
        names = [name] if n is None else [f"{name}[{i + 1}]" for i in range(n)]
        return np.array(self.fmu.getReal([self.vr[x] for x in names]))

    def step(self, h: float):
        self.fmu.doStep(self.t, h)
        self.t += h

    def close(self):
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()
            shutil.rmtree(self.dir, ignore_errors=True)


# ------------------------------------------------------------------ model descriptions
@pytest.mark.parametrize("model", MODELS)
def test_the_hosts_reading_of_the_description_is_fmpys(built, model):
    """The FMI host reads its FMUs' modelDescription.xml with the standard library's parser
    (orchestrator/host/builds.read_description): against fmpy's reader, the same GUID, model identifier
    and variables (names, value references, causality, variability, type), in the same order."""
    from tedhr_fmu.orchestrator.host.builds import read_description
    with zipfile.ZipFile(built[model]) as z:
        mine = read_description(z.read("modelDescription.xml"))
    md = read_model_description(str(built[model]))
    assert (mine.guid, mine.model) == (md.guid, md.coSimulation.modelIdentifier)
    theirs = [(v.name, v.valueReference, v.causality, v.variability, v.type) for v in md.modelVariables]
    assert [tuple(v) for v in mine.variables] == theirs and len(theirs) > 10


@pytest.mark.parametrize("model", MODELS)
def test_validates_and_declares_units(built, model):
    path = built[model]
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    defined = {u.name for u in md.unitDefinitions}
    missing = []
    for v in md.modelVariables:
        base = v.name.split("[")[0]
        if v.type == "Real" and base not in DIMENSIONLESS:
            if v.unit is None:
                missing.append(v.name)
            else:
                assert v.unit in defined
    assert missing == []
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canHandleVariableCommunicationStepSize
    names = {v.name for v in md.modelVariables}
    # docs/design.md §9 names
    expect = {"TedhrPlant": ["u[6]", "wind[3]", "rho", "p[3]", "v[3]", "q[4]", "omega[3]", "euler[3]",
                             "f_aero[3]", "u_applied[6]", "mass", "tilt_alpha", "c_f", "inertia[9]"],
              "TedhrWind": ["p[3]", "v[3]", "wind[3]", "rho", "seed", "w20"],
              "TedhrReference": ["p_r[3]", "v_r[3]", "a_r[3]", "j_r[3]", "euler_r[3]", "euler_r_dot[3]",
                                 "euler_r_ddot[3]", "q_r[4]", "scenario", "radius"],
              "TedhrSensors": ["p[3]", "v[3]", "q[4]", "omega[3]", "p_m[3]", "v_m[3]", "euler_m[3]",
                               "q_m[4]", "omega_m[3]", "seed", "enabled"],
              "TedhrFC": ["p[3]", "v[3]", "q[4]", "euler[3]", "omega[3]", "p_r[3]", "q_r[4]", "u[6]", "q_p"],
              "TedhrHC": ["p[3]", "q[4]", "euler[3]", "j_r[3]", "u[6]", "k_pp", "rate_feedforward"]}[model]
    assert set(expect) <= names
    with zipfile.ZipFile(path) as z:
        files = set(z.namelist())
        manifest = json.loads(z.read("resources/tedhr_manifest.json"))
        root = ET.fromstring(z.read("modelDescription.xml"))
    # the namespace layout the slave's imports need; the orchestrator and the bridge stay out
    assert "resources/tedhr_fmu/dynamics.py" in files and "resources/tedhr_fmu/fmus/slaves.py" in files
    assert not any(f.startswith(("resources/fmus/", "resources/tedhr_fmu/orchestrator/")) for f in files)
    assert set(manifest["packages"]) == {"tedhr_fmu", "tedhr_fmu.fmus"}
    mass = [sv for sv in root.iter("ScalarVariable") if sv.get("name") == "mass"]
    if mass:
        assert float(mass[0].find("Real").get("start")) == VehicleParams().mass
        assert mass[0].find("Real").get("unit") == "kg"


# ------------------------------------------------------------------ plant
def test_plant_hover_stays_put_with_variable_steps(built):
    from tedhr_fmu.dynamics import Plant
    f = Loaded(built["TedhrPlant"])
    try:
        f.init(p_start=[0.5, -0.2, 1.0])
        u = hover_input(VehicleParams())
        f.set(u=u)
        core = Plant(VehicleParams(), 0.005, np.array([0.5, -0.2, 1.0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0]))
        for h in [0.01, 0.003, 0.017, 0.0, 0.25, 0.01] * 5:
            f.step(h)
            core.advance(h, u)
        p, v, q = f.get("p", 3), f.get("v", 3), f.get("q", 4)
        assert f.t > 1.4
        np.testing.assert_allclose(p, [0.5, -0.2, 1.0], atol=1e-9)
        np.testing.assert_allclose(v, 0.0, atol=1e-9)
        np.testing.assert_allclose(q, [1, 0, 0, 0], atol=1e-12)
        np.testing.assert_array_equal(p, core.p)  # the adapter adds nothing
        np.testing.assert_allclose(f.get("u_applied", 6), u, rtol=1e-15)
        f.set(u=np.full(6, 1e5))  # saturated by the plant (outputs change at doStep)
        f.step(0.001)
        np.testing.assert_array_equal(f.get("u_applied", 6), np.full(6, 83.5 ** 2))
    finally:
        f.close()


# ------------------------------------------------------------------ wind
def test_wind_shear_and_density(built):
    f = Loaded(built["TedhrWind"])
    try:
        f.init(w20=10.0, turbulence=False, p=[0.0, 0.0, 20 * FT])
        np.testing.assert_allclose(f.get("wind", 3), [10.0, 0.0, 0.0], rtol=1e-12, atol=1e-12)
        f.set(p=[0.0, 0.0, 6.0])
        f.step(0.01)
        expect = 10.0 * math.log(6.0 / FT / 0.15) / math.log(20.0 / 0.15)
        np.testing.assert_allclose(f.get("wind", 3), [expect, 0.0, 0.0], rtol=1e-12, atol=1e-12)
        assert 9.9 < expect < 10.0
        f.set(p=[0.0, 0.0, 0.0])
        f.step(0.01)
        assert f.get("rho")[0] == pytest.approx(1.2250, abs=5e-5)
        np.testing.assert_array_equal(f.get("wind", 3), 0.0)  # below z0: no shear
        f.set(p=[0.0, 0.0, 1000.0])
        f.step(0.01)
        assert f.get("rho")[0] == pytest.approx(1.1117, abs=2e-4)  # 1976 table (geometric ~ geopotential)
    finally:
        f.close()


# ------------------------------------------------------------------ reference
@pytest.mark.parametrize("scenario,name", [(0, "steps"), (1, "ramps"), (2, "level")])
def test_reference_reproduces_core(built, scenario, name):
    f = Loaded(built["TedhrReference"])
    try:
        f.init(scenario=scenario, radius=1.5, period=8.0)
        ref = make_reference(name, radius=1.5, period=8.0)
        for h in [0.0, 0.37, 1.1, 2.9, 5.2, 7.0, 13.3, 0.01]:
            if h:
                f.step(h)
            s = ref.sample(f.t)
            for out, val in (("p_r", s.p), ("v_r", s.v), ("a_r", s.a), ("j_r", s.j), ("euler_r", s.euler),
                             ("euler_r_dot", s.euler_dot), ("euler_r_ddot", s.euler_ddot), ("q_r", s.q),
                             ("omega_r", s.omega), ("omega_r_dot", s.omega_dot)):
                np.testing.assert_array_equal(f.get(out, len(val)), val, err_msg=f"{out} at {f.t}")
    finally:
        f.close()


# ------------------------------------------------------------------ sensors
def test_sensors_reproduce_core_noise(built):
    f = Loaded(built["TedhrSensors"])
    try:
        f.init(seed=1234)
        core = Sensors(SensorParams(seed=1234))
        rng = np.random.default_rng(5)
        for _ in range(20):
            p, v, w = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
            q = euler_to_quat(rng.uniform(-0.5, 0.5, 3))
            f.set(p=p, v=v, q=q, omega=w)
            f.step(0.01)
            m = core.measure(p, v, q, w)
            for out, val in (("p_m", m.p), ("v_m", m.v), ("euler_m", m.euler), ("q_m", m.q), ("omega_m", m.omega)):
                np.testing.assert_array_equal(f.get(out, len(val)), val)
        assert not np.array_equal(f.get("p_m", 3), p)  # noise is on
    finally:
        f.close()


# ------------------------------------------------------------------ controllers
def _controller_inputs(k: int, ref):
    s = ref.sample(3.0 + 0.01 * k)
    e = s.euler + 0.02 * np.sin([k, k + 1, k + 2])
    meas = exact_measurement(s.p + 0.05 * np.cos([k, 2 * k, 3 * k]), s.v + 0.01, euler_to_quat(e), s.omega + 0.01)
    return s, meas


@pytest.mark.parametrize("model,name,extra", [("TedhrFC", "fc", {}), ("TedhrHC", "hc", {}),
                                               ("TedhrHC", "hcplus", {"rate_feedforward": True})])
def test_controller_matches_core(built, model, name, extra):
    f = Loaded(built[model])
    try:
        f.init(**extra)
        ctrl = make_controller(name)
        ref = make_reference("ramps")
        for k in range(30):
            s, m = _controller_inputs(k, ref)
            f.set(p=m.p, v=m.v, q=m.q, euler=m.euler, omega=m.omega, p_r=s.p, v_r=s.v, a_r=s.a, j_r=s.j,
                  euler_r=s.euler, euler_r_dot=s.euler_dot, euler_r_ddot=s.euler_ddot, q_r=s.q,
                  omega_r=s.omega, omega_r_dot=s.omega_dot)
            t = f.t
            f.step(0.01)
            np.testing.assert_array_equal(f.get("u", 6), ctrl.step(t, m, s))
    finally:
        f.close()


# ------------------------------------------------------------------ reset and FMU state
def _run_wind(f: Loaded, n: int) -> np.ndarray:
    out = []
    for k in range(n):
        f.set(p=[0.1 * k, 0.0, 1.0 + 0.01 * k], v=[0.5, 0.0, 0.0])
        f.step(0.01 if k % 3 else 0.023)
        out.append(f.get("wind", 3))
    return np.array(out)


def _run_hc(f: Loaded, n: int, k0: int = 0) -> np.ndarray:
    ref = make_reference("steps")
    out = []
    for k in range(k0, k0 + n):
        s, m = _controller_inputs(k, ref)
        f.set(p=m.p, v=m.v, q=m.q, euler=m.euler, omega=m.omega, p_r=s.p, v_r=s.v, a_r=s.a, j_r=s.j, q_r=s.q)
        f.step(0.01)
        out.append(f.get("u", 6))
    return np.array(out)


def test_reset_gives_identical_runs(built):
    f = Loaded(built["TedhrWind"])
    try:
        f.init(w20=10.0, seed=42, gust_amplitude=[2.0, 2.0, 1.0], gust_start=0.1)
        a = _run_wind(f, 40)
        assert np.std(a[:, 1]) > 0  # turbulence is on
        f.fmu.reset()
        f.init(w20=10.0, seed=42, gust_amplitude=[2.0, 2.0, 1.0], gust_start=0.1)
        np.testing.assert_array_equal(_run_wind(f, 40), a)
        f.fmu.reset()  # back to the start values: the defaults (no wind)
        f.init()
        np.testing.assert_array_equal(_run_wind(f, 5), 0.0)
    finally:
        f.close()


@pytest.mark.parametrize("model", ["TedhrWind", "TedhrHC", "TedhrSensors", "TedhrPlant"])
def test_fmu_state_round_trip_is_bit_identical(built, model):
    f = Loaded(built[model])
    try:
        run = {"TedhrWind": lambda n: _run_wind(f, n), "TedhrHC": lambda n: _run_hc(f, n)}.get(model)
        if model == "TedhrWind":
            f.init(w20=10.0, seed=3)
        elif model == "TedhrSensors":
            f.init(seed=9)

            def run(n):
                out = []
                for _ in range(n):
                    f.set(p=[1.0, 2.0, 3.0])
                    f.step(0.01)
                    out.append(f.get("p_m", 3))
                return np.array(out)
        elif model == "TedhrPlant":
            f.init(p_start=[0.0, 0.0, 1.0])
            f.set(u=hover_input(VehicleParams()) * np.array([1.05, 1, 1, 1, 1, 0.97]), wind=[3.0, 1.0, 0.0])

            def run(n):
                out = []
                for k in range(n):
                    f.step(0.01 + 0.001 * (k % 4))
                    out.append(np.concatenate([f.get("p", 3), f.get("q", 4), f.get("f_aero", 3)]))
                return np.array(out)
        else:
            f.init()
        run(15)
        t_saved = f.t
        state = f.fmu.getFMUstate()
        a = run(25)
        f.fmu.setFMUstate(state)
        f.t = t_saved
        np.testing.assert_array_equal(run(25), a)
        # serialised round trip
        blob = f.fmu.serializeFMUstate(state)
        f.fmu.freeFMUstate(state)
        state2 = f.fmu.deSerializeFMUstate(blob)
        f.fmu.setFMUstate(state2)
        f.t = t_saved
        np.testing.assert_array_equal(run(25), a)
        f.fmu.freeFMUstate(state2)
    finally:
        f.close()


# ------------------------------------------------------------------ errors and version mismatch
_BAD_SCRIPT = r"""
import json, shutil, sys
sys.path.insert(0, {tests!r})
from test_fmus import Loaded
from fmpy.fmi1 import FMICallException
import math
import os
res = {{}}

def attempt(key, path, action):
    f = Loaded(path)
    try:
        action(f)
        res[key] = {{"status": 0}}
    except FMICallException as e:
        res[key] = {{"status": e.status, "logs": [m for s, m in f.logs if s >= 3]}}
    if {reuse!r}:  # FMI 2.0 2.1.3: after fmi2Error the instance may be reset and used again
        f.fmu.reset()
        f.init()
        f.step(0.01)
        res[key]["after_reset"] = f.get("p_r", 3).tolist() if "Reference" in path else f.t
        f.fmu.terminate()
    f.fmu.freeInstance()
    shutil.rmtree(f.dir, ignore_errors=True)

paths = json.loads({paths!r})
attempt("mass", paths["TedhrPlant"], lambda f: f.init(mass=-1.0))
attempt("nan", paths["TedhrPlant"], lambda f: (f.init(), f.set(u=[0, 0, math.nan, 0, 0, 0])))
attempt("scenario", paths["TedhrReference"], lambda f: f.init(scenario=7))
attempt("seed", paths["TedhrSensors"], lambda f: f.init(seed=-3))
attempt("drag_law", paths["TedhrFC"], lambda f: f.init(drag_law="100%s"))
attempt("negative_step", paths["TedhrPlant"], lambda f: (f.init(), f.fmu.doStep(0.0, -0.01)))
attempt("nan_step", paths["TedhrPlant"], lambda f: (f.init(), f.fmu.doStep(0.0, math.nan)))
attempt("before_init", paths["TedhrPlant"], lambda f: f.fmu.doStep(0.0, 0.01))
# the host still works: a fresh instance of the same FMU runs
g = Loaded(paths["TedhrPlant"]); g.init(); g.step(0.01); res["after"] = g.get("p", 3).tolist(); g.close()
for k in range(25):  # many instances of one FMU in one process, some alive at once
    gs = [Loaded(paths["TedhrReference"], name=f"r{{k}}_{{j}}") for j in range(2)]
    for g in gs:
        g.init(); g.step(0.5); g.close()
res["instances"] = 50
print("RESULT" + json.dumps(res))
"""
_BAD_CASES = (("mass", "mass"), ("nan", "u[3]"), ("scenario", "scenario"), ("seed", "seed"),
              ("drag_law", "drag_law"), ("negative_step", "communication step size -0.01"),
              ("nan_step", "communication step size nan"), ("before_init", "before fmi2ExitInitializationMode"))


def _run_bad(paths: dict[str, Path], reuse: bool) -> dict:
    script = _BAD_SCRIPT.format(tests=str(Path(__file__).parent), reuse=reuse,
                                paths=json.dumps({k: str(v) for k, v in paths.items()}))
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.split("RESULT", 1)[1])


def test_bad_values_fail_with_fmi2error_named_message_and_host_survives(built):
    """FMI 2.0 2.1.3: fmi2Error, not fmi2Fatal; the message names the variable; the same instance
    can be reset and run again; the host process survives and keeps loading instances."""
    from fmpy.fmi2 import fmi2Error as ERROR
    res = _run_bad(built, reuse=True)
    for key, word in _BAD_CASES:
        assert res[key]["status"] == ERROR, (key, res[key])
        assert any(word in m for m in res[key]["logs"]), (key, res[key]["logs"])
        assert res[key]["after_reset"], key
    assert res["scenario"]["after_reset"] == pytest.approx(make_reference("steps").sample(0.01).p.tolist(), abs=1e-12)
    # the message is a printf format (FMI 2.0 2.1.5): formatted, as a C host does, it shows the value
    assert "100%s" in " ".join(res["drag_law"]["logs"]) % ()
    assert res["after"] == [0.0, 0.0, 0.0]


def test_fallback_pythonfmu_binary_still_names_the_variable(tmp_path, monkeypatch):
    """Where our binary cannot be compiled the build keeps pythonfmu's (TEDHR_FMI_BINARY=pythonfmu
    forces it): its status for a bad value is fmi2Fatal, the message and the host's survival hold."""
    from fmpy.fmi2 import fmi2Fatal as FATAL
    from tedhr_fmu.fmus import native
    from tedhr_fmu.fmus.build import build_all
    monkeypatch.setenv(native.ENV, "pythonfmu")
    paths = {p.stem: p for p in build_all(tmp_path, ["TedhrPlant", "TedhrReference", "TedhrSensors", "TedhrFC"])}
    for p in paths.values():
        with zipfile.ZipFile(p) as z:
            assert json.loads(z.read("resources/tedhr_manifest.json"))["fmi_binary"].startswith("pythonfmu")
    res = _run_bad(paths, reuse=False)
    for key, word in _BAD_CASES:
        assert res[key]["status"] == FATAL, (key, res[key])
        assert any(word in m for m in res[key]["logs"]), (key, res[key]["logs"])
    assert res["after"] == [0.0, 0.0, 0.0]


def test_version_mismatch_is_reported(built, tmp_path):
    fake = tmp_path / "tedhr_fmu"
    fake.mkdir()
    (fake / "__init__.py").write_text('__version__ = "0.0.0-other"\n')
    script = textwrap.dedent(f'''
        import sys
        sys.path.insert(0, {str(tmp_path)!r})
        import tedhr_fmu
        assert tedhr_fmu.__version__ == "0.0.0-other"
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave
        path = {str(built["TedhrWind"])!r}
        md = read_model_description(path)
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path, {str(tmp_path / "unzip")!r}),
                        modelIdentifier="TedhrWind")
        try:
            fmu.instantiate(loggingOn=True)
            print("LOADED")
        except Exception as e:
            print("REFUSED", e)
        # skip interpreter finalisation: pythonfmu 0.7.0's wrapper may abort the process at exit
        # ("corrupted double-linked list") after a refused instantiation; what we test is printed
        sys.stdout.flush()
        import os
        os._exit(0)
    ''')
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "REFUSED" in proc.stdout
    assert "version mismatch" in proc.stdout + proc.stderr


def _readme_native_recipe() -> list[str]:
    """The shell lines of the README's native-host recipe (the ```sh block after "Native hosts")."""
    text = (Path(__file__).parent.parent / "README.md").read_text()
    block = text.split("- Native hosts", 1)[1].split("```sh", 1)[1].split("```", 1)[0]
    return [line.strip() for line in block.strip().splitlines()]


def test_a_c_host_that_is_not_python_runs_the_plant(built, tmp_path):
    """A C program (as Simulink or OpenModelica are), built without libpython, loads the plant's
    binary with dlopen under the README's recipe run as written (LD_PRELOAD, PYTHONHOME,
    PYTHONPATH from the venv's interpreter): the binary starts its own interpreter, a bad mass is
    fmi2Error, fmi2Reset recovers, and 0.1 s with the rotors off from 10 m equals the core
    plant's free fall."""
    import shutil
    import sysconfig

    import fmpy
    from tedhr_fmu.atmosphere import density
    from tedhr_fmu.dynamics import Plant, initial_state
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    if not (sysconfig.get_config_var("LDLIBRARY") or "").endswith(".so"):
        pytest.skip("this Python has no shared libpython to preload")
    exe = tmp_path / "host"
    # not linked with libpython: the preload of the recipe provides the Python C API symbols
    subprocess.run([cc, "-O1", "-o", str(exe), str(Path(__file__).parent / "c_host" / "host.c"),
                    "-I" + str(Path(fmpy.__file__).parent / "c-code"), "-ldl"], check=True)
    md = read_model_description(str(built["TedhrPlant"]))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzip = Path(extract(str(built["TedhrPlant"]), tmp_path / "unzip"))
    args = [str(unzip / "binaries" / "linux64" / "TedhrPlant.so"), str(unzip / "resources"),
            md.guid, str(vr["p[3]"]), str(vr["mass"]), str(vr["p_start[3]"])]
    without = subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=120)
    assert "undefined symbol" in without.stdout, without.stdout  # the preload is what makes it load
    lines = _readme_native_recipe()
    assert lines[0].startswith("PY=") and lines[-1] == "your-tool ...", lines
    venv_python = Path(sys.prefix) / "bin" / "python"
    assert venv_python.exists()
    script = "\n".join([f"PY={venv_python}", *lines[1:-1], " ".join(map(shlex.quote, [str(exe), *args]))])
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "TEDHR_FMU_CACHE": str(tmp_path / "cache")}
    proc = subprocess.run(["bash", "-euc", script], capture_output=True, text=True, timeout=180, env=env)
    out = proc.stdout
    assert proc.returncode == 0, out + proc.stderr[-2000:]
    assert "BAD 3" in out and "RESET 0" in out, out
    assert any(line.startswith("LOG 3") and "mass" in line for line in out.splitlines()), out
    z = float(out.split("Z ", 1)[1].split()[0])
    core = Plant(VehicleParams(), 0.005, initial_state((0.0, 0.0, 10.0)))
    for _ in range(10):
        core.advance(0.01, np.zeros(6), np.zeros(3), density(0.0))
    assert "STEP 0" in out
    assert z == core.p[2]
    assert z == pytest.approx(10.0 - 0.5 * VehicleParams().gravity * 0.1 ** 2, abs=1e-3)
    if sys.prefix != sys.base_prefix:  # from a venv, the old recipe (PYTHONHOME = the venv) aborts
        old = script.replace('export PYTHONHOME="$("$PY" -c \'import sys; print(sys.base_prefix)\')"',
                             f"export PYTHONHOME={sys.prefix}")
        assert old != script
        bad = subprocess.run(["bash", "-euc", old], capture_output=True, text=True, timeout=120, env=env)
        assert bad.returncode != 0 and "encodings" in bad.stderr + bad.stdout


@pytest.mark.parametrize("model", ["TedhrPlant", "TedhrWind", "TedhrSensors", "TedhrHC"])
def test_binary_get_set_equal_the_slave_in_process(built, model):
    """Through the binary (whose fmi2GetReal/fmi2SetReal of Real inputs and outputs run in C on the
    slave's buffer) and on the same slave class in process, the same calls give the same values:
    mixed lists of parameters, inputs and outputs; a list with a NaN in the middle (rejected with
    fmi2Error, the values before it set, as pythonfmu's per-variable path does); a negative rho."""
    from fmpy.fmi2 import fmi2Error as ERROR
    from tedhr_fmu.fmus import slaves
    from pythonfmu.variables import Real
    f = Loaded(built[model])
    s = getattr(slaves, model)(instance_name="t", resources=".", visible=False)
    try:
        f.init()
        s.setup_experiment(0.0)
        s.enter_initialization_mode()
        s.exit_initialization_mode()
        every = [vr for vr, v in s.vars.items() if isinstance(v, Real)]
        inputs = [vr for vr in every if s.vars[vr].causality.name == "input"]
        rng = np.random.default_rng(3)
        for k in range(5):
            vals = (rng.uniform(0.1, 2.0, len(inputs))).tolist()
            f.fmu.setReal(inputs, vals)
            s.set_real(inputs, vals)
            f.fmu.doStep(0.01 * k, 0.01)
            s.do_step(0.01 * k, 0.01)
            order = list(rng.permutation(every))
            assert f.fmu.getReal(order) == s.get_real(order)
        bad = [0.5] * len(inputs)
        bad[len(bad) // 2] = math.nan
        with pytest.raises(FMICallException) as e:
            f.fmu.setReal(inputs, bad)
        assert e.value.status == ERROR
        with pytest.raises(FmuError):
            s.set_real(inputs, bad)
        assert f.fmu.getReal(every) == s.get_real(every)
        if model == "TedhrPlant":
            rho = f.fmu.getReal([f.vr["rho"]])
            with pytest.raises(FMICallException) as e:
                f.fmu.setReal([f.vr["rho"]], [-1.0])
            assert e.value.status == ERROR and any("rho" in m for st, m in f.logs if st >= 3)
            assert f.fmu.getReal([f.vr["rho"]]) == rho  # a rejected value is not taken
    finally:
        f.close()


def test_binary_status_strings_and_unsupported_calls(built):
    """FMI 2.0 inquiry functions of our binary: fmi2LastSuccessfulTime and fmi2Terminated,
    String and Integer values through the slave, and fmi2Error (with a message) for what the
    model description declares unsupported."""
    from fmpy.fmi2 import fmi2Error as ERROR
    from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated
    f = Loaded(built["TedhrFC"])
    try:
        f.init()
        f.step(0.01)
        f.step(0.01)
        assert f.fmu.getRealStatus(fmi2LastSuccessfulTime) == pytest.approx(0.02, abs=1e-15)
        assert f.fmu.getBooleanStatus(fmi2Terminated) is False
        assert f.fmu.getString([f.vr["drag_law"]]) == [b"paper"]
        for call in (f.fmu.cancelStep, lambda: f.fmu.getDirectionalDerivative([f.vr["u[1]"]], [f.vr["p[1]"]], [1.0])):
            with pytest.raises(FMICallException) as e:
                call()
            assert e.value.status == ERROR
        assert any("not provided" in m or "synchronous" in m for st, m in f.logs if st >= 3)
    finally:
        f.close()
    g = Loaded(built["TedhrSensors"])
    try:
        g.init(seed=42)
        assert g.fmu.getInteger([g.vr["seed"]]) == [42]
    finally:
        g.close()


# ------------------------------------------------------------------ hostile hosts (issue 13)
def _errors(f: Loaded) -> str:
    return " | ".join(m for st, m in f.logs if st >= 3)


class _Marker:
    """A pickle that creates a file when unpickled: what a crafted FMU state could do."""

    def __init__(self, path: str):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_deserialize_refuses_pickles_and_foreign_bytes(built, tmp_path):
    """fmi2DeSerializeFMUstate parses data only: a crafted pickle is refused with fmi2Error and
    never executed; truncated bytes, another format version, another model's and another build's
    states are refused too, each with a message; a genuine state still restores."""
    import pickle
    marker = tmp_path / "pwned"
    f, w = Loaded(built["TedhrPlant"]), Loaded(built["TedhrWind"])
    try:
        f.init()
        w.init()
        good = f.fmu.serializeFMUstate(f.fmu.getFMUstate())
        foreign = w.fmu.serializeFMUstate(w.fmu.getFMUstate())
        guid = md_guid = f.md.guid.encode()
        other_build = good.replace(md_guid, md_guid[:-2] + (b"00" if md_guid[-2:] != b"00" else b"11"))
        assert other_build != good
        version2 = good[:8] + (2).to_bytes(2, "little") + good[10:]
        cases = {"pickle": (pickle.dumps({"x": _Marker(str(marker))}), "not a TedHR FMU state"),
                 "truncated": (good[:-9], "size"), "version": (version2, "version 2"),
                 "other model": (foreign, "TedhrWind"), "other build": (other_build, "GUID"),
                 "empty": (b"\0" * 4, "too short")}
        for name, (blob, words) in cases.items():
            f.logs.clear()
            with pytest.raises(FMICallException):
                f.fmu.deSerializeFMUstate(blob)
            assert words in _errors(f), (name, f.logs)
        assert not marker.exists()  # the pickle was never loaded
        assert guid in good
        state = f.fmu.deSerializeFMUstate(good)
        f.fmu.setFMUstate(state)
        f.fmu.freeFMUstate(state)
    finally:
        f.close()
        w.close()


def test_fmi_call_sequence_is_enforced(built):
    f = Loaded(built["TedhrReference"])
    try:
        with pytest.raises(FMICallException):
            f.fmu.exitInitializationMode()  # without enterInitializationMode
        assert "fmi2ExitInitializationMode called right after fmi2Instantiate" in _errors(f)
        f.init()
        f.step(0.01)
        f.step(0.01)
        f.logs.clear()
        with pytest.raises(FMICallException):
            f.fmu.doStep(0.0, 0.01)  # back to t = 0 after two steps
        assert "time cannot go backwards" in _errors(f)
        f.fmu.doStep(0.02, 0.01)  # the FMU's own time is fine
        f.fmu.terminate()
        f.logs.clear()
        with pytest.raises(FMICallException):
            f.fmu.doStep(0.03, 0.01)
        assert "fmi2DoStep after fmi2Terminate" in _errors(f)
        f.fmu.reset()  # and the instance is usable again
        f.init()
        f.step(0.01)
    finally:
        f.fmu.freeInstance()
        shutil.rmtree(f.dir, ignore_errors=True)


@pytest.mark.parametrize("model, params, output", [
    ("TedhrPlant", {"p_start": [0.0, 0.0, 1.0], "v_start": [1e308, 0.0, 0.0]}, "output p[1]"),
    ("TedhrReference", {"radius": 1e308}, "output "),
])
def test_non_finite_outputs_are_never_returned_with_ok(built, model, params, output):
    f = Loaded(built[model])
    try:
        with pytest.raises(FMICallException):
            f.init(**params)
            for _ in range(500):  # the reference reaches the circle after take-off
                f.step(0.1)
        assert output in _errors(f) and "is not finite" in _errors(f), f.logs
    finally:
        f.close()


def test_plant_refuses_a_step_it_could_not_finish(built):
    """doStep(0, 1e6) would take 2e8 RK4 steps (it hung): refused at once, the instance unharmed."""
    f = Loaded(built["TedhrPlant"])
    try:
        f.init(p_start=[0.0, 0.0, 1.0])
        with pytest.raises(FMICallException):
            f.fmu.doStep(0.0, 1e6)
        assert "at most 200000 per fmi2DoStep" in _errors(f)
        f.fmu.doStep(0.0, 0.01)
        assert f.get("p", 3)[2] < 1.0  # falls with the rotors off
    finally:
        f.close()


@pytest.mark.parametrize("max_step", [1e-9, 1e-300])
def test_plant_refuses_a_max_step_outside_the_core_bound(built, max_step):
    """Before: max_step = 1e-9 hung the plant and 1e-300 silently became one RK4 step; now the
    core's bound (params.BOUNDS, TimingParams.max_step) refuses it when the FMU initialises."""
    f = Loaded(built["TedhrPlant"])
    try:
        with pytest.raises(FMICallException):
            f.init(max_step=max_step)
        assert "max_step" in _errors(f) and "allowed" in _errors(f), _errors(f)
    finally:
        f.close()


def test_instantiate_refuses_another_guid(built):
    md = read_model_description(str(built["TedhrSensors"]))
    d = extract(str(built["TedhrSensors"]))
    logs = []
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(lambda env, inst, st, cat, msg: logs.append(msg.decode()))
    from fmpy.fmi1 import calloc, free
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    try:
        fmu = FMU2Slave(guid="{00000000-0000-0000-0000-000000000000}", unzipDirectory=d,
                        modelIdentifier="TedhrSensors", instanceName="g")
        with pytest.raises(Exception, match="instantiate"):
            fmu.instantiate(callbacks=cb, loggingOn=True)
        assert any("fmuGUID" in m and md.guid in m for m in logs), logs
    finally:
        shutil.rmtree(d, ignore_errors=True)


@pytest.mark.parametrize("model", ["TedhrHC", "TedhrFC"])
def test_controller_holds_a_safe_u_on_a_zero_quaternion(built, model):
    """What fmpy's simulate_ssp does at the first step (every input 0.0): no NaN, a warning naming
    the input, u = the hover input; then the last valid u while the inputs stay bad."""
    f = Loaded(built[model])
    try:
        f.init()
        f.set(q=[0.0] * 4, q_r=[0.0] * 4)
        f.step(0.01)
        np.testing.assert_allclose(f.get("u", 6), hover_input(VehicleParams()), rtol=1e-12)
        warn = [m for st, m in f.logs if st == 1]
        assert any("input q[1..4] (norm 0)" in m and "q_r[1..4]" in m for m in warn), f.logs
        f.set(q=[1.0, 0, 0, 0], q_r=[1.0, 0, 0, 0], p_r=[0.0, 0.0, 1.0])
        f.step(0.01)
        u_ok = f.get("u", 6)
        assert np.all(np.isfinite(u_ok)) and not np.allclose(u_ok, hover_input(VehicleParams()))
        f.set(q=[2.0, 0, 0, 0])
        f.step(0.01)
        np.testing.assert_array_equal(f.get("u", 6), u_ok)  # held
    finally:
        f.close()


# ------------------------------------------------------------------ what a host needs (issue 14)
_HOST_SCRIPT = r"""
import json, os, sys
for name in {blocked!r}:
    sys.modules[name] = None  # as if not installed: its import fails
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
logs = []
cb = fmi2CallbackFunctions()
cb.logger = fmi2CallbackLoggerTYPE(lambda e, i, st, c, m: logs.append(m.decode()))
path = {path!r}
md = read_model_description(path)
f = FMU2Slave(guid=md.guid, unzipDirectory=extract(path, {unzip!r}), modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName="x")
for name in {hidden!r}:
    sys.modules[name] = None  # hidden from what is imported from now on (the FMU's slave)
try:
    f.instantiate(callbacks=cb, loggingOn=True)
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    f.exitInitializationMode()
    f.doStep(0.0, 0.01)
    ok = True
except Exception:
    ok = False
third = sorted(m for m in ("numpy", "scipy", "control", "numba") if sys.modules.get(m) is not None)
print(json.dumps({{"ok": ok, "modules": third, "logs": logs}}))
sys.stdout.flush()
os._exit(0)
"""


def _fresh_host(path: Path, tmp: Path, blocked: tuple[str, ...] = (), env: dict | None = None,
                hidden: tuple[str, ...] = ()) -> dict:
    script = _HOST_SCRIPT.format(blocked=list(blocked), hidden=list(hidden), path=str(path),
                                 unzip=str(tmp / f"unzip-{len(list(tmp.iterdir()))}"))
    e = dict(os.environ, TEDHR_JIT="0", TEDHR_FMU_CACHE=str(tmp / "cache"), **(env or {}))
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300,
                          env=e, cwd=str(tmp))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("model", MODELS)
def test_each_fmu_imports_only_what_its_manifest_requires(built, model, tmp_path):
    """Measured in a fresh host process without numba (optional: the kernels then run as plain
    Python; when installed, numba itself imports scipy if present): the third-party packages
    imported by loading, initialising and stepping the FMU are exactly its manifest's requirements."""
    from tedhr_fmu.fmus import slaves
    with zipfile.ZipFile(built[model]) as z:
        manifest = json.loads(z.read("resources/tedhr_manifest.json"))
    assert manifest["requirements"] == list(getattr(slaves, model).REQUIRES) and manifest["optional"] == ["numba"]
    assert manifest["guid"] == read_model_description(str(built[model])).guid
    got = _fresh_host(built[model], tmp_path, blocked=("numba",))
    assert got["ok"], got["logs"]
    assert got["modules"] == sorted(manifest["requirements"]), got
    assert "control" not in got["modules"]  # FC's LQR gain is scipy's (controllers/fc.py says why)


def test_a_missing_requirement_is_named_in_the_log(built, tmp_path):
    """Without scipy and python-control every FMU runs (none needs them: FC's LQR is a closed form, the
    kernels call no BLAS); an FMU that cannot find numpy refuses to instantiate with a log message naming
    the package (fmpy itself needs numpy, so it is hidden after fmpy's import: what the FMU's check sees
    is a Python without it; libcosim, which needs no numpy, in tests/test_third_party.py)."""
    for model in MODELS:
        assert _fresh_host(built[model], tmp_path, blocked=("control", "scipy"))["ok"], model
    got = _fresh_host(built["TedhrFC"], tmp_path, hidden=("numpy",))
    assert not got["ok"]
    assert any("needs the Python package(s) 'numpy'" in m and "pip install numpy" in m for m in got["logs"]), got


def test_numba_cache_survives_new_extractions(built, tmp_path):
    """Two fresh host processes, each extracting the FMU to a new folder: the second compiles
    nothing (numba loads every kernel from the per-user cache the first one filled)."""
    pytest.importorskip("numba")
    debug = {"TEDHR_JIT": "1", "NUMBA_DEBUG_CACHE": "1"}

    def run() -> str:
        script = _HOST_SCRIPT.format(blocked=[], hidden=[], path=str(built["TedhrReference"]),
                                     unzip=str(tmp_path / f"unzip-{len(list(tmp_path.iterdir()))}"))
        e = dict(os.environ, TEDHR_FMU_CACHE=str(tmp_path / "cache"), **debug)
        proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300,
                              env=e, cwd=str(tmp_path))
        assert proc.returncode == 0 and json.loads(proc.stdout.strip().splitlines()[-1])["ok"], proc.stderr[-2000:]
        return proc.stdout
    first, second = run(), run()
    assert "[cache] data saved" in first  # compiled once ...
    assert "[cache] data loaded" in second and "[cache] data saved" not in second  # ... and reused


def test_a_state_with_a_bad_value_is_refused_and_the_fmu_keeps_its_own(built):
    """Well-formed state bytes with a value the model refuses (mass = -1): fmi2SetFMUstate fails
    naming it, and the instance goes on from the state it had (same step result as an untouched one)."""
    from tedhr_fmu.fmus import fmu_state
    f = Loaded(built["TedhrPlant"])
    try:
        f.init(p_start=[0.0, 0.0, 2.0])
        f.step(0.01)
        blob = f.fmu.serializeFMUstate(f.fmu.getFMUstate())
        tree, guid, model = fmu_state.decode(blob, None, None)
        tree["params"]["mass"] = -1.0
        tree["time"] = 123.0
        bad = f.fmu.deSerializeFMUstate(fmu_state.encode(tree, guid, model))
        with pytest.raises(FMICallException):
            f.fmu.setFMUstate(bad)
        assert "mass" in _errors(f), f.logs
        before = f.get("p", 3)
        f.step(0.01)  # at the FMU's own time 0.01, not the state's 123 s
        after = f.get("p", 3)
        assert after[2] < before[2] < 2.0
    finally:
        f.close()


def _first_float_array(tree, path="state"):
    if isinstance(tree, dict):
        for k, v in tree.items():
            found = _first_float_array(v, f"{path}.{k}")
            if found:
                return found
    elif isinstance(tree, np.ndarray) and tree.dtype.kind == "f" and tree.size:
        return tree, path
    return None


@pytest.mark.parametrize("model", ["TedhrPlant", "TedhrHC", "TedhrWind"])
def test_a_state_holding_nan_is_refused_when_set(built, model):
    """Issue 24: a state with a NaN in it was deserialized and set, and the next doStep failed. Now the
    state is refused at fmi2DeSerializeFMUstate / fmi2SetFMUstate naming where, and the FMU goes on."""
    from tedhr_fmu.fmus import fmu_state
    f = Loaded(built[model])
    try:
        f.init()
        f.step(0.01)
        blob = f.fmu.serializeFMUstate(f.fmu.getFMUstate())
        tree, guid, model_name = fmu_state.decode(blob, None, None)
        array, where = _first_float_array(tree)
        array.flat[0] = np.nan
        with pytest.raises(FMICallException):
            f.fmu.setFMUstate(f.fmu.deSerializeFMUstate(fmu_state.encode(tree, guid, model_name)))
        assert "NaN or inf" in _errors(f) and where.split(".")[-1] in _errors(f), (where, f.logs)
        f.step(0.01)  # still stepping from its own state
    finally:
        f.close()


def test_code_cache_is_used_only_when_private(built, tmp_path):
    """The per-user code cache: filled once and checked (a changed file there is not imported),
    and a cache folder writable by others is not used at all."""
    from tedhr_fmu.fmus import stamp
    with zipfile.ZipFile(built["TedhrWind"]) as z:
        z.extractall(tmp_path / "x")
    res = tmp_path / "x" / "resources"
    manifest = stamp.read_manifest(res)
    cache = tmp_path / "cache"
    old = os.environ.get(stamp.CACHE_ENV)
    os.environ[stamp.CACHE_ENV] = str(cache)
    try:
        dest = stamp.stable_copy(res, manifest)
        assert dest is not None and dest.parent == cache and (dest / "tedhr_fmu" / "wind.py").is_file()
        assert stamp.stable_copy(res, manifest) == dest
        (dest / "tedhr_fmu" / "wind.py").write_text("raise SystemExit('tampered')\n")
        assert stamp.stable_copy(res, manifest) is None  # content differs from the manifest: not used
        shutil.rmtree(dest)
        cache.chmod(0o777)
        assert stamp.stable_copy(res, manifest) is None  # writable by others: not used
    finally:
        if old is None:
            os.environ.pop(stamp.CACHE_ENV, None)
        else:
            os.environ[stamp.CACHE_ENV] = old
