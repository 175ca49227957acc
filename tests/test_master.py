"""The fmpy master against the in-process loop, exact delay through the FMUs, paper scenarios."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from tedhr_fmu.orchestrator.host.system import FmuSystem
from tedhr_fmu.orchestrator.run import apply_overrides, fly
from tedhr_fmu.orchestrator.scenarios import load_scenario
from tedhr_fmu.params import KpiParams, VehicleParams
from tedhr_fmu.scenarios import InitialState

G = 9.81


@pytest.mark.parametrize("controller,scenario", [("hc", "B"), ("fc", "A"), ("hcplus", "C")])
def test_fmu_cosimulation_equals_core_loop(controller, scenario):
    """Same seeds and settings: FMU co-simulation and the in-process loop agree within 1e-9
    (in fact bit for bit) on every recorded column, wind, noise and delay included."""
    sc = apply_overrides(load_scenario(scenario), seed=5, duration=15.0)
    a, b = fly(controller, sc, "core"), fly(controller, sc, "fmu")
    assert set(a.series) == set(b.series)
    for key in a.series:
        np.testing.assert_allclose(b.series[key], a.series[key], rtol=0, atol=1e-9, err_msg=key)
    assert a.kpis == b.kpis


@pytest.mark.parametrize("delay", [0.0, 0.007, 0.012, 0.025])
def test_delay_is_exact_through_fmus(delay):
    """Free fall from 100 m through the FMUs (thrust coefficient ~0, no drag, no noise): the
    controller's measurement at t_k is z(t_k - t_f) = 100 - g (t_k - t_f)^2 / 2 exactly."""
    sc = apply_overrides(load_scenario("ideal"), delay=delay, duration=0.5)
    sc = dataclasses.replace(sc, vehicle=VehicleParams(c_f=1e-12, area_lateral=0.0, area_upper=0.0),
                             initial=InitialState(p=(0.0, 0.0, 100.0)), kpi=KpiParams(diverge_distance=1e6))
    r = fly("fc", sc, "fmu")
    t, z_m, vz_m = r.series["t"], r.series["p_m"][:, 2], r.series["v_m"][:, 2]
    ts = np.maximum(t - delay, 0.0)
    np.testing.assert_allclose(z_m, 100.0 - 0.5 * G * ts ** 2, rtol=0, atol=1e-7)
    np.testing.assert_allclose(vz_m, -G * ts, rtol=0, atol=1e-7)
    # the true state at t_k is not what the controller saw (unless t_f = 0)
    if delay > 0:
        assert np.abs(r.series["p"][10:, 2] - z_m[10:]).min() > 1e-4


@pytest.fixture(scope="module")
def paper_runs():
    out = {}
    for name, sc in (("fc-A", "A"), ("hc-A", "A"), ("hc-B", "B"), ("fc-B", "B")):
        out[name] = fly(name.split("-")[0], apply_overrides(load_scenario(sc), seed=1), "fmu", None)
    return out


def test_scenario_a_with_delay_and_noise(paper_runs):
    """Paper: FC-A 0.042 m, HC-A 0.041 m. Ours are lower (about 0.016 and 0.010 m, seed 1):
    the 12 ms delay and the tiny noise barely disturb our gains; both stay below 0.05 m."""
    for name in ("fc-A", "hc-A"):
        k = paper_runs[name].kpis
        assert not k.diverged, name
        assert k.e_p < 0.05, (name, k.e_p)


def test_scenario_b_hc_stable_through_gust(paper_runs):
    """HC in wind: no divergence, position error bounded through and after the gust at 25 s."""
    r = paper_runs["hc-B"]
    assert not r.kpis.diverged
    t = r.series["t"]
    e = np.linalg.norm(r.series["p"] - r.series["p_r"], axis=1)
    assert e[(t >= 25) & (t < 35)].max() < 0.5
    assert e[t >= 45].mean() < 0.2
    assert np.abs(r.series["wind"][t >= 28]).max() > 2.0  # the gust and the shear really blow


def test_fmu_system_serves_many_flights():
    """One instance set, reset between flights: the second flight equals the first."""
    system = FmuSystem("hc")
    try:
        sc = apply_overrides(load_scenario("B"), seed=2, duration=3.0)
        a, b = system.fly(sc), system.fly(sc)
        for key in a.series:
            np.testing.assert_array_equal(a.series[key], b.series[key])
    finally:
        system.close()


@pytest.mark.parametrize("controller,scenario,delay,diverge", [
    ("hc", "B", 0.012, 10.0), ("fc", "B", 0.013, 0.02), ("hcplus", "C", 0.0, 10.0)])
def test_compiled_fmu_flight_is_the_drivers(controller, scenario, delay, diverge):
    """The timeline as one compiled call over the master's C sides and on the Python driver over the
    same sides: the same KPIs and every recorded sample bit for bit, a divergence (2 cm bound) at the
    same step, with or without series."""
    sc = apply_overrides(load_scenario(scenario), seed=7, duration=8.0, delay=delay)
    sc = dataclasses.replace(sc, kpi=dataclasses.replace(sc.kpi, diverge_distance=diverge))
    system = FmuSystem(controller)
    try:
        assert system.can_compile
        a, b = system.fly(sc, compiled=True), system.fly(sc, compiled=False)
        assert a.kpis == b.kpis and (a.kpis.diverged == (diverge < 1.0))
        assert np.array_equal(a.table().view(np.uint64), b.table().view(np.uint64))
        assert system.fly(sc, record=False).kpis == a.kpis
    finally:
        system.close()


def test_a_failing_fmu_call_in_a_compiled_flight_is_named():
    """A control stage with a NaN input to the sensors FMU from its second instant on: fmi2SetReal
    returns fmi2Error, the compiled flight stops there and raises the driver's error, word for word;
    the system flies the next flight normally."""
    from tedhr_fmu.orchestrator.host.program import ControlStages, exchange, kernel
    sc = apply_overrides(load_scenario("A"), seed=1, duration=2.0)
    system = FmuSystem("hc")
    try:
        side = system.control_side
        good = side.stages
        bad = system.sens.link(["p[1]"], [])
        bad.ain[0] = float("nan")
        lib = kernel(system.plant.path.parent)[0]
        first, other = good.stages
        side.stages = ControlStages(first, system.sens.stage([exchange(bad, 0)] + other.ops, slots=3), lib)
        errors = []
        for compiled in (True, False):
            with pytest.raises(RuntimeError) as e:
                system.fly(sc, compiled=compiled)
            errors.append(str(e.value))
        assert errors[0] == errors[1]
        assert "TedhrSensors.fmu: fmi2SetReal returned status 3" in errors[0] and "not finite" in errors[0]
        side.stages = good
        assert system.fly(sc).kpis.samples == 200
    finally:
        system.close()


def test_compiled_fmu_flight_refuses_what_it_cannot_fly():
    system = FmuSystem("hc")
    try:
        sc = apply_overrides(load_scenario("A"), seed=1, duration=1.0)
        with pytest.raises(ValueError, match="no progress callback; use compiled=False"):
            system.fly(sc, progress=lambda f: None, compiled=True)
        seconds = []
        assert system.fly(sc, progress=seconds.append).kpis == system.fly(sc).kpis and seconds == [0.0]
    finally:
        system.close()


# ------------------------------------------------------------------ FMUs the master must not use
def _rezip(src, dst, replace: dict, add: dict | None = None) -> None:
    """A copy of the FMU ``src`` with members replaced (bytes), dropped (None) or added."""
    import zipfile
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            data = replace.get(info.filename, zin.read(info.filename))
            if data is not None:
                zout.writestr(info, data)
        for name, data in (add or {}).items():
            zout.writestr(zipfile.ZipInfo(name), data)


def _swap_vrs(xml: bytes, a: str, b: str) -> bytes:
    import re
    va = re.search(rb'name="' + re.escape(a.encode()) + rb'" valueReference="(\d+)"', xml).group(1)
    vb = re.search(rb'name="' + re.escape(b.encode()) + rb'" valueReference="(\d+)"', xml).group(1)
    xml = xml.replace(b'name="%s" valueReference="%s"' % (a.encode(), va), b'name="%s" valueReference="X"' % a.encode())
    xml = xml.replace(b'name="%s" valueReference="%s"' % (b.encode(), vb), b'name="%s" valueReference="%s"' % (b.encode(), va))
    return xml.replace(b'name="%s" valueReference="X"' % a.encode(), b'name="%s" valueReference="%s"' % (a.encode(), vb))


def test_tampered_fmus_are_refused_with_a_message(tmp_path):
    """Each of these ran silently wrong or ended in a traceback: swapped valueReferences, another
    GUID or modelIdentifier in the model description, a missing or unloadable binary, a member
    with an absolute path. The master refuses each with a message naming the FMU and the problem,
    and `tedhr run` prints it (exit 2), no traceback."""
    import shutil
    import subprocess
    import sys
    import zipfile

    from tedhr_fmu.orchestrator.host.builds import FmuMissing, ensure_fmus
    good = ensure_fmus(None)
    plant = good / "TedhrPlant.fmu"
    with zipfile.ZipFile(plant) as z:
        xml = z.read("modelDescription.xml")
    guid = xml.split(b'guid="', 1)[1].split(b'"', 1)[0]
    lib = "binaries/linux64/TedhrPlant.so"
    cases = {
        "swapped": ({"modelDescription.xml": _swap_vrs(xml, "p[1]", "p[2]")}, None, "does not match its code"),
        "guid": ({"modelDescription.xml": xml.replace(guid, b"{11111111-2222-3333-4444-555555555555}")}, None,
                 "is not the build's"),
        "ident": ({"modelDescription.xml": xml.replace(b'modelIdentifier="TedhrPlant"', b'modelIdentifier="Other"')},
                  None, "modelIdentifier 'Other'"),
        "no binary": ({lib: None}, None, "has no binary binaries/linux64/TedhrPlant.so"),
        "absolute": ({}, {"/tmp/evil.txt": b"x"}, "outside the FMU's folder ('/tmp/evil.txt')"),
        "bad binary": ({lib: b"not an ELF file" * 10}, None, "its binary cannot be loaded"),
    }
    for name, (replace, add, words) in cases.items():
        d = tmp_path / name.replace(" ", "_")
        shutil.copytree(good, d, ignore=shutil.ignore_patterns(".*", "*.lock"))
        _rezip(plant, d / "TedhrPlant.fmu", replace, add)
        with pytest.raises(FmuMissing) as exc:
            FmuSystem("hc", fmu_dir=d).close()
        assert "TedhrPlant.fmu" in str(exc.value) and words in str(exc.value), (name, str(exc.value))
    assert not Path("/tmp/evil.txt").exists()
    assert Path.cwd().is_dir()  # a failed load leaves the working directory where it was
    proc = subprocess.run([sys.executable, "-m", "tedhr_fmu.orchestrator.cli", "run", "--backend", "fmu", "--fmu-dir",
                           str(tmp_path / "swapped"), "--config", "hc-A", "--duration", "0.1", "--quiet",
                           "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert "does not match its code" in proc.stderr
    assert ensure_fmus(good) == good  # the genuine ones still pass
