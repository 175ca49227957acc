"""The master's stages (orchestrator/host/program.py): the C kernel and the Python runner against each
other and against the FMUs' own fmi2 calls, failures named, fallbacks, and the host left clean."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from tedhr_fmu.orchestrator.host import program
from tedhr_fmu.orchestrator.host.fmu import Fmu
from tedhr_fmu.orchestrator.host.system import FmuSystem
from tedhr_fmu.orchestrator.host.builds import ensure_fmus
from tedhr_fmu.orchestrator.run import apply_overrides
from tedhr_fmu.orchestrator.scenarios import load_scenario
from tedhr_fmu.dynamics import Plant
from tedhr_fmu.params import VehicleParams


@pytest.fixture(scope="module")
def fmu_dir() -> Path:
    return ensure_fmus(None)


def _plant(fmu_dir: Path, name: str = "plant-test") -> Fmu:
    f = Fmu(fmu_dir / "TedhrPlant.fmu", name)
    f.start({"p_start": (0.0, 0.0, 10.0)})
    return f


@pytest.fixture(params=["C", "python"])
def kernel(request, fmu_dir, monkeypatch):
    """Stages run by the C kernel, or (TEDHR_MASTER_KERNEL=python) by the Python runner."""
    if request.param == "python":
        monkeypatch.setenv(program.ENV, "python")
    lib, why = program.kernel(fmu_dir)
    assert (lib is not None) == (request.param == "C"), why
    return lib


def test_free_fall_stage_equals_core_plant(fmu_dir, kernel):
    """Ten 10 ms exchanges of the plant FMU in one stage each (u = 0, no wind): the state equals the
    core plant's bit for bit, and free fall from 10 m gives z = 10 - g t^2 / 2."""
    f = _plant(fmu_dir)
    try:
        ln = f.link(["u[1]", "u[2]", "u[3]", "u[4]", "u[5]", "u[6]", "wind[1]", "wind[2]", "wind[3]", "rho"],
                    ["p[1]", "p[2]", "p[3]", "v[3]"])
        ln.ain[9] = 0.0  # no air: no drag
        st = program.Stage([program.exchange(ln, 0)], kernel)
        core = Plant(VehicleParams(), 0.005, np.array([0, 0, 10.0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0]))
        for k in range(10):
            st(k * 0.01, 0.01)
            core.advance(0.01, np.zeros(6), np.zeros(3), 0.0)
            assert ln.aout.tolist() == [*core.p.tolist(), float(core.v[2])]
        assert ln.aout[2] == pytest.approx(10.0 - 0.5 * 9.81 * 0.1 ** 2, abs=1e-12)
    finally:
        f.close()


def test_copy_and_get_operations(fmu_dir, kernel):
    """GET reads what fmi2GetReal reads; COPY moves an output buffer into another buffer."""
    f = _plant(fmu_dir)
    try:
        ln = f.link([], ["q[1]", "q[2]", "q[3]", "q[4]", "p[3]"])
        dst = np.full(2, -1.0)
        program.Stage([program.get(ln), program.copy(ln.aout[3:5], dst)], kernel)()
        assert ln.aout.tolist() == [1.0, 0.0, 0.0, 0.0, 10.0]
        assert dst.tolist() == [0.0, 10.0]
        with pytest.raises(ValueError, match="connection of 3 values into 2 inputs"):
            program.copy(ln.aout[0:3], dst)
        with pytest.raises(ValueError, match="slot 1 of a stage given 1 slots"):
            program.Stage([program.exchange(ln, 1)], kernel, slots=1)
        with pytest.raises(ValueError, match="contiguous float64"):
            program.copy(ln.aout[0:4:2], dst)
        with pytest.raises(TypeError, match="1 .t, h. slots called with 3 times"):
            program.Stage([program.exchange(ln, 0)], kernel)(0.0, 0.01, 0.02)
    finally:
        f.close()


def test_a_failing_call_stops_the_stage_and_is_named(fmu_dir, kernel):
    """A NaN input: fmi2SetReal returns fmi2Error (3), the stage stops there (the plant does not
    step, the next operation does not run), and the error names the FMU and the call."""
    f = _plant(fmu_dir)
    try:
        ln = f.link(["u[1]"], ["p[3]"])
        after = f.link([], ["p[3]"])
        ln.ain[0] = math.nan
        st = program.Stage([program.exchange(ln, 0), program.get(after)], kernel)
        with pytest.raises(program.StageFailed) as e:
            st(0.0, 0.01)
        assert (e.value.function, e.value.status) == ("fmi2SetReal", 3)
        assert "TedhrPlant.fmu: fmi2SetReal returned status 3" in str(e.value)
        assert any("u[1]" in m and "not finite" in m for m in f.messages)
        assert after.aout[0] == 0.0  # never read
        assert f.fmu.getRealStatus(2) == 0.0  # fmi2LastSuccessfulTime: no step was made
        ln.ain[0] = 0.0  # the instance stays usable
        st(0.0, 0.01)
        assert after.aout[0] == ln.aout[0] < 10.0
    finally:
        f.close()


def test_python_runner_flies_the_same_flight_as_the_c_kernel(fmu_dir, monkeypatch):
    """The whole loop with either runner: the same series, bit for bit."""
    sc = apply_overrides(load_scenario("B"), seed=3, duration=4.0)
    runs = {}
    for mode in ("C", "python"):
        if mode == "python":
            monkeypatch.setenv(program.ENV, "python")
        system = FmuSystem("hc", fmu_dir)
        try:
            assert system.kernel.startswith(mode if mode == "C" else "Python")
            runs[mode] = system.fly(sc)
        finally:
            system.close()
    for key, col in runs["C"].series.items():
        np.testing.assert_array_equal(runs["python"].series[key], col, err_msg=key)
    assert runs["C"].kpis == runs["python"].kpis


def test_without_a_compiler_the_stages_run_in_python(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    lib, why = program.load_kernel(tmp_path / "cache")
    assert lib is None and "compiling fmi2_program.c failed" in why
    assert not list((tmp_path / "cache").glob("*.so"))  # nothing half written


def test_kernel_goes_to_the_user_cache_when_the_fmu_folder_is_not_writable(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    blocked = tmp_path / "a-file"
    blocked.write_text("not a folder")
    lib, why = program.load_kernel(blocked / "fmus")
    assert lib is not None, why
    assert [p.name for p in (tmp_path / "xdg" / "tedhr-fmu").glob("*.so")] == [Path(lib._name).name]
    assert program.load_kernel(blocked / "fmus")[0] is not None  # found there the next time


def test_master_says_when_its_stages_fall_back_to_python(fmu_dir, tmp_path, monkeypatch):
    """FMUs in a folder without a cached kernel and no compiler: the master flies with the Python
    runner and says so in a RuntimeWarning, with the reason."""
    import shutil
    for f in fmu_dir.glob("*.fmu"):
        shutil.copy(f, tmp_path / f.name)
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    with pytest.warns(RuntimeWarning, match="stages run in Python.*no-such-cc"):
        system = FmuSystem("fc", tmp_path)
    try:
        assert system.kernel.startswith("Python (compiling fmi2_program.c failed")
        r = system.fly(apply_overrides(load_scenario("hover"), seed=1, duration=1.0))
        assert not r.kpis.diverged and len(r.series["t"]) == 100
    finally:
        system.close()


def test_plain_fmpy_host_keeps_its_sys_path(fmu_dir, tmp_path):
    """The FMUs' binary puts the resources folder on sys.path only while it imports the slave: a
    host that instantiates the FMU with plain fmpy finds sys.path as it was (the FMU's copy of the
    project must not shadow the host's packages in later imports or in spawned Dask workers)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    path = fmu_dir / "TedhrWind.fmu"
    md = read_model_description(str(path))
    unzip = extract(str(path), tmp_path / "unzip")
    before = list(sys.path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="TedhrWind", instanceName="plain")
    fmu.instantiate()
    try:
        assert sys.path == before
        assert not any(str(unzip) in p for p in sys.path)
    finally:
        fmu.freeInstance()


def test_closing_an_fmu_deletes_its_extracted_folder(fmu_dir):
    f = Fmu(fmu_dir / "TedhrWind.fmu", "wind-test")
    unzip = Path(f.unzip)
    assert (unzip / "resources").is_dir()
    f.close()
    assert not unzip.exists()


def test_a_closed_system_refuses_to_fly(fmu_dir):
    """After close the instances are freed: flying again is a clear error, not a call into freed
    memory, and closing twice is harmless."""
    system = FmuSystem("fc", fmu_dir)
    system.close()
    system.close()
    with pytest.raises(RuntimeError, match=r"TedhrPlant.fmu \(plant\) is closed: instantiate it again"):
        system.fly(apply_overrides(load_scenario("hover"), seed=1, duration=0.5))


def test_folders_of_killed_processes_are_swept(tmp_path, monkeypatch):
    """A killed process cannot delete the folders its FMUs were extracted to; the next process
    deletes those of processes that no longer run, and only those."""
    import os
    import subprocess

    from tedhr_fmu.orchestrator.host import unzip
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    monkeypatch.setattr(unzip, "_swept", False)
    gone = subprocess.Popen(["true"])
    gone.wait()  # a pid that no longer runs
    dead = tmp_path / f"tedhr-fmu-{gone.pid}-abc"
    live = tmp_path / f"tedhr-fmu-{os.getpid()}-def"
    other = tmp_path / "tedhr-fmu-notapid"
    for d in (dead, live, other):
        (d / "resources").mkdir(parents=True)
    new = Path(unzip.unzip_dir())
    assert not dead.exists() and live.exists() and other.exists()
    assert new.parent == tmp_path and new.name.startswith(f"tedhr-fmu-{os.getpid()}-")
