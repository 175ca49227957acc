"""The SSP 1.0 package of the closed loop: schema-valid, the docs/design.md wiring, read back by the orchestrator.

Truth is independent of the exporter: the official SSP 1.0 XML schemas (vendored unchanged,
checked by hash), a test-side list of the loop's connections, and the FMUs' own model
descriptions read through fmpy.
"""

from __future__ import annotations

import hashlib
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

pytest.importorskip("lxml")
fmpy = pytest.importorskip("fmpy")
from fmpy import read_model_description  # noqa: E402

from tedhr_fmu.fmus import ssp  # noqa: E402

SCHEMA_SHA256 = {  # of the files in the Modelica Association's SSP10.zip
    "SystemStructureCommon.xsd": "c6d7c7bd110738589ef1c8876665d3af08c6efadea07f7f3658614f1039401d0",
    "SystemStructureDescription.xsd": "4835b99aee3b0c9ec410518c1eeb9dbd998f901b5c65283c75f442ff169f66dd",
    "SystemStructureParameterMapping.xsd": "7d22008456348ed560aeacc9f24990be40e58fb4b9aff9e3eb727bf42ef9ebfc",
    "SystemStructureParameterValues.xsd": "3b513f1f0d8fcaf9ee0d81b007131ab689fba8d4c4c7b950166e3a5482863960",
    "SystemStructureSignalDictionary.xsd": "1ad803b4a541a05833ec3dc813e4964c212f1c07ecac9aff07a4ff40de72dd8b",
}
SSD = "{http://ssp-standard.org/SSP1/SystemStructureDescription}"
SSC = "{http://ssp-standard.org/SSP1/SystemStructureCommon}"


def _vec(name: str, n: int) -> list[str]:
    return [name] if n == 1 else [f"{name}[{i + 1}]" for i in range(n)]


def expected_connections() -> set[tuple[str, str, str, str]]:
    """docs/design.md §9 / the issue's loop, written out independently of tedhr_fmu.fmus.ssp.WIRING."""
    out = set()

    def link(a, sa, b, sb, n):
        out.update((a, x, b, y) for x, y in zip(_vec(sa, n), _vec(sb, n)))

    for name, n in (("p_r", 3), ("v_r", 3), ("a_r", 3), ("j_r", 3), ("euler_r", 3), ("euler_r_dot", 3),
                    ("euler_r_ddot", 3), ("q_r", 4), ("omega_r", 3), ("omega_r_dot", 3)):
        link("reference", name, "controller", name, n)
    for m, s, n in (("p_m", "p", 3), ("v_m", "v", 3), ("q_m", "q", 4), ("euler_m", "euler", 3), ("omega_m", "omega", 3)):
        link("sensors", m, "controller", s, n)
    link("controller", "u", "plant", "u", 6)
    for s, n in (("p", 3), ("v", 3), ("q", 4), ("omega", 3)):
        link("plant", s, "sensors", s, n)
    for s in ("p", "v"):
        link("plant", s, "wind", s, 3)
    link("wind", "wind", "plant", "wind", 3)
    link("wind", "rho", "plant", "rho", 1)
    return out


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    from tedhr_fmu.fmus.build import build_all
    out = tmp_path_factory.mktemp("fmus")
    build_all(out)
    return out


@pytest.fixture(scope="module")
def packages(built, tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("ssp")
    return {c: ssp.export_ssp(c, d / f"{c}.ssp", fmu_dir=built) for c in ssp.CONTROLLERS}


def test_vendored_schemas_are_the_official_ones():
    for name, digest in SCHEMA_SHA256.items():
        data = (ssp.SCHEMA_DIR / name).read_bytes()
        assert hashlib.sha256(data).hexdigest() == digest, name
        assert b"Redistribution and use in source and binary forms" in data  # BSD notice kept
    assert "Modelica Association Project" in (ssp.SCHEMA_DIR / "LICENSE.txt").read_text()


@pytest.mark.parametrize("controller", ssp.CONTROLLERS)
def test_package_validates_and_holds_the_fmus(packages, controller):
    path = packages[controller]
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
        doc = z.read("SystemStructure.ssd")
    model = {"fc": "TedhrFC", "hc": "TedhrHC", "hcplus": "TedhrHC"}[controller]
    fmus = {f"resources/{m}.fmu" for m in ("TedhrReference", "TedhrSensors", model, "TedhrPlant", "TedhrWind")}
    assert names == {"SystemStructure.ssd"} | fmus
    assert ssp.validate(doc) == []
    assert ssp.validate(path) == []
    assert set(ssp.read_components(doc).values()) == fmus
    root = ET.fromstring(doc)
    assert root.get("version") == "1.0"
    exp = root.find(f"{SSD}DefaultExperiment")
    assert float(exp.get("startTime")) == 0.0 and float(exp.get("stopTime")) == 60.0
    # the delay caveat is stated in the SSD
    assert "without delay" in doc.decode() and 'feedbackDelay="0.012"' in doc.decode()


def test_parameter_bindings(packages):
    assert ssp.read_parameters(packages["hcplus"]) == {"controller": {"rate_feedforward": True}}
    assert ssp.read_parameters(packages["hc"]) == {}
    assert ssp.read_parameters(packages["fc"]) == {}


@pytest.mark.parametrize("controller", ssp.CONTROLLERS)
def test_connections_are_the_closed_loop(packages, controller):
    conns = ssp.read_connections(packages[controller])
    assert len(conns) == len(set(conns))
    assert {tuple(c) for c in conns} == expected_connections()


def test_connectors_carry_the_fmus_types_and_units(packages, built):
    root = ET.fromstring(ssp.read_ssd(packages["hc"]))
    models = ssp.read_components(packages["hc"])
    declared = {u.get("name") for u in root.iter(f"{SSC}Unit")}
    for comp in root.iter(f"{SSD}Component"):
        md = read_model_description(str(built / Path(models[comp.get("name")]).name))
        fmu_vars = {v.name: v for v in md.modelVariables}
        io = {n for n, v in fmu_vars.items() if v.causality in ("input", "output")}
        connectors = {c.get("name"): c for c in comp.iter(f"{SSD}Connector")}
        assert set(connectors) == io, comp.get("name")
        for name, c in connectors.items():
            v = fmu_vars[name]
            assert c.get("kind") == v.causality
            (typ,) = list(c)[:1]
            assert typ.tag == f"{SSC}{v.type}"
            assert typ.get("unit") == v.unit
            if v.unit:
                assert v.unit in declared


def test_validation_catches_schema_violations(packages):
    good = ssp.read_ssd(packages["hcplus"]).decode()
    assert ssp.validate(good.encode()) == []
    bad_version = good.replace('version="1.0" name="tedhr', 'name="tedhr', 1)
    assert any("version" in p for p in ssp.validate(bad_version.encode()))
    bad_kind = good.replace('kind="output"', 'kind="sideways"', 1)
    assert ssp.validate(bad_kind.encode())
    # inline parameter sets are validated too (not left to lax processing)
    bad_value = good.replace('<ssv:Boolean value="true"', '<ssv:Boolean value="maybe"', 1)
    assert bad_value != good and ssp.validate(bad_value.encode())


def test_extra_parameter_bindings_and_errors(built, tmp_path):
    path = ssp.export_ssp("hc", tmp_path / "x.ssp", fmu_dir=built,
                          parameters={"sensors": {"enabled": False, "seed": 7}, "plant": {"p_start": (0.0, 1.0, 2.0)},
                                      "wind": {"w20": "10"}})
    assert ssp.validate(path) == []
    got = ssp.read_parameters(path)
    assert got["sensors"] == {"enabled": False, "seed": 7}
    assert got["plant"] == {"p_start[1]": 0.0, "p_start[2]": 1.0, "p_start[3]": 2.0}
    assert got["wind"] == {"w20": 10.0}
    with pytest.raises(ssp.SspError, match="no parameter 'bogus'"):
        ssp.system_structure("hc", built, {"plant": {"bogus": 1.0}})
    with pytest.raises(ssp.SspError, match="unknown component"):
        ssp.system_structure("hc", built, {"gimbal": {"x": 1.0}})
    with pytest.raises(ssp.SspError, match="seed"):
        ssp.system_structure("hc", built, {"sensors": {"seed": 1.5}})
    with pytest.raises(ssp.SspError, match="unknown controller"):
        ssp.system_structure("pid", built)


def test_cli_export(built, tmp_path, capsys):
    from tedhr_fmu.orchestrator.cli import main
    out = tmp_path / "loop.ssp"
    assert main(["export-ssp", "--controller", "hcplus", "--fmus", str(built), "--out", str(out),
                 "--param", "sensors.enabled=false"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert ssp.read_parameters(out) == {"controller": {"rate_feedforward": True}, "sensors": {"enabled": False}}
    assert main(["export-ssp", "--controller", "hc", "--fmus", str(tmp_path / "nowhere"), "--out", str(out)]) == 2
    assert "missing" in capsys.readouterr().err


# ------------------------------------------------------------------ the orchestrator reads the same wiring
def _without(doc: bytes, connector: str) -> bytes:
    root = ET.fromstring(doc)
    conns = root.find(f"{SSD}System/{SSD}Connections")
    for c in list(conns):
        if c.get("endElement") == "controller" and c.get("endConnector") == connector:
            conns.remove(c)
    return ET.tostring(root)


def test_master_wiring_comes_from_the_ssp(packages, built, tmp_path):
    from tedhr_fmu.orchestrator.host.system import FmuSystem
    doc = ssp.read_ssd(packages["hc"])
    wiring = ssp.Wiring.of(doc)
    assert wiring.inputs("sensors", ["q_m[1]", "euler_m[3]"], "controller") == ["q[1]", "euler[3]"]
    with pytest.raises(ssp.SspError, match="does not connect sensors.p_m"):
        wiring.inputs("sensors", ["p_m[1]"], "plant")
    with pytest.raises(ssp.SspError, match="does not realise"):
        wiring.check_complete()
    # a package with a connection missing, or with parameters the master would not apply, is refused
    broken = tmp_path / "broken.ssd"
    broken.write_bytes(_without(doc, "omega_r[2]"))
    with pytest.raises(ssp.SspError, match="reference.omega_r\\[2\\]"):
        FmuSystem("hc", built, ssp=broken)
    with pytest.raises(ssp.SspError, match="not the HC\\+ loop|binds parameters"):
        FmuSystem("hcplus", built, ssp=packages["hc"])
    with pytest.raises(ssp.SspError, match="components"):
        FmuSystem("fc", built, ssp=packages["hc"])


def test_master_flies_bit_identically_from_the_exported_package(packages, built):
    from tedhr_fmu.orchestrator.host.cache import fly_fmus
    from tedhr_fmu.orchestrator.run import apply_overrides, fly
    from tedhr_fmu.orchestrator.scenarios import load_scenario
    sc = apply_overrides(load_scenario("B"), seed=3, duration=4.0)
    a = fly("hcplus", sc, "core")
    b = fly_fmus("hcplus", sc, fmu_dir=built, ssp=packages["hcplus"])
    for key in a.series:
        np.testing.assert_array_equal(b.series[key], a.series[key], err_msg=key)


@pytest.fixture(scope="module")
def fc_legacy(built, tmp_path_factory) -> Path:
    """The FC loop on the legacy-design profile (its FMUs carry that profile as start values)."""
    from tedhr_fmu.profiles import load_profile
    return ssp.export_ssp("fc", tmp_path_factory.mktemp("ssp_legacy") / "fc.ssp", fmu_dir=built,
                          profile=load_profile("legacy-design"))


@pytest.mark.parametrize("controller", ["hc", "fc-legacy-design"])
def test_fmpy_simulate_ssp_flies_the_exported_loop(packages, fc_legacy, controller, capsys):
    """fmpy's own SSP master feeds 0.0 to every connected input at the first step (q = 0: HC
    returned NaN and the run stopped). The controller now says so and holds the hover input; the
    loop then tracks the reference (both read from fmpy's result), within 0.1 m after take-off.

    FC on the legacy-design profile: fmpy copies every connection after all components stepped, so
    the feedback arrives 20 ms late instead of 12 ms; the default profile's FC attitude loop is tuned
    close to the 12 ms edge (docs/reproduction.md) and loses the track at 20 ms, in fmpy as in process
    (`tedhr run --config fc-A --delay 0.02`), while the legacy design's slower loop holds it."""
    from fmpy.ssp.simulation import simulate_ssp
    package = packages["hc"] if controller == "hc" else fc_legacy
    r = simulate_ssp(str(package), stop_time=8.0, step_size=0.01)
    assert "input q[1..4] (norm 0)" in capsys.readouterr().out
    p = np.column_stack([r[f"plant.p[{i}]"] for i in (1, 2, 3)])
    p_r = np.column_stack([r[f"reference.p_r[{i}]"] for i in (1, 2, 3)])
    assert np.isfinite(p).all()
    e = np.linalg.norm(p - p_r, axis=1)
    assert p[-1, 2] > 0.9 and e[r["time"] > 3.0].max() < 0.1, (p[-1], e.max())


def test_cli_bad_output_paths_give_messages(built, tmp_path, capsys):
    """`export-ssp --out DIR` (a folder) and `build-fmus --only Bogus` ended in tracebacks (the
    first leaving DIR.part behind): now a message and exit status 2, nothing written."""
    from tedhr_fmu.orchestrator.cli import main
    folder = tmp_path / "pkg"
    folder.mkdir()
    assert main(["export-ssp", "--controller", "hc", "--fmus", str(built), "--out", str(folder)]) == 2
    err = capsys.readouterr().err
    assert "is a folder" in err and "Traceback" not in err
    assert not (tmp_path / "pkg.part").exists() and list(folder.iterdir()) == []
    ro = tmp_path / "ro"
    ro.mkdir()
    (ro / "file").write_text("x")
    assert main(["export-ssp", "--controller", "hc", "--fmus", str(built), "--out", str(ro / "file" / "x.ssp")]) == 2
    assert "cannot write" in capsys.readouterr().err
    assert main(["build-fmus", "--only", "Bogus", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "unknown FMU(s) Bogus" in err and "TedhrPlant" in err and not (tmp_path / "b").exists()


FMPY_CONTAINER = "0.3.26"  # the last fmpy with fmpy.fmucontainer (removed in 0.3.32)


@pytest.fixture(scope="session")
def fmpy_0326() -> Path:
    """The interpreter of a separate virtual environment with fmpy 0.3.26, made as the README says
    (python -m venv, pip install fmpy==0.3.26) the first time and kept in the per-user cache."""
    import os
    import subprocess
    import sys

    from tedhr_fmu.fmus.stamp import cache_root
    root = cache_root() or Path(os.path.expanduser("~/.cache/tedhr-fmu"))
    venv = root / f"venv-fmpy-{FMPY_CONTAINER}"
    python = venv / "bin" / "python"
    probe = [str(python), "-c", "import fmpy, fmpy.fmucontainer; print(fmpy.__version__)"]
    ok = python.exists() and subprocess.run(probe, capture_output=True, text=True).stdout.strip() == FMPY_CONTAINER
    if not ok:
        import shutil
        shutil.rmtree(venv, ignore_errors=True)
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
        subprocess.run([str(python), "-m", "pip", "install", "--quiet", f"fmpy=={FMPY_CONTAINER}"], check=True,
                       timeout=600, capture_output=True)
        assert subprocess.run(probe, capture_output=True, text=True).stdout.strip() == FMPY_CONTAINER
    return python


def test_container_fmu_of_the_loop_with_fmpy_0326(packages, fmpy_0326, tmp_path):
    """fmus/container.py run by fmpy 0.3.26 makes one FMU of the exported HC loop; the project's
    fmpy (0.3.32) validates and simulates it, and it tracks the reference it contains, as fmpy's
    simulate_ssp does with the same package (the same plain master scheme: within 1 mm)."""
    import subprocess

    from fmpy import simulate_fmu
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.validation import validate_fmu
    out = tmp_path / "loop_hc.fmu"
    script = Path(ssp.__file__).with_name("container.py")
    proc = subprocess.run([str(fmpy_0326), str(script), str(packages["hc"]), str(out)], capture_output=True,
                          text=True, timeout=300, cwd=str(tmp_path))
    assert proc.returncode == 0 and out.is_file(), proc.stderr[-2000:]
    assert validate_fmu(str(out)) == []
    md = read_model_description(str(out))
    assert {"plant.p[1]", "reference.p_r[3]", "controller.u[6]"} <= {v.name for v in md.modelVariables}
    r = simulate_fmu(str(out), stop_time=8.0, output_interval=0.01)
    p = np.column_stack([r[f"plant.p[{i}]"] for i in (1, 2, 3)])
    p_r = np.column_stack([r[f"reference.p_r[{i}]"] for i in (1, 2, 3)])
    e = np.linalg.norm(p - p_r, axis=1)
    assert np.isfinite(p).all() and p[-1, 2] > 0.9 and e[r["time"] > 3.0].max() < 0.1, (p[-1], e.max())
    s = simulate_ssp(str(packages["hc"]), stop_time=8.0, step_size=0.01)
    p_ssp = np.column_stack([s[f"plant.p[{i}]"] for i in (1, 2, 3)])
    # simulate_ssp labels the state after the step [t, t + h] with t, simulate_fmu with t + h
    n = min(len(p) - 1, len(p_ssp))
    assert np.abs(p[1:n + 1] - p_ssp[:n]).max() < 1e-3


# ------------------------------------------------------------------ the packaged FMUs carry the bindings
def _packaged(pkg: Path, model: str, dest: Path) -> Path:
    """The FMU ``model`` of an SSP package, extracted to ``dest``."""
    with zipfile.ZipFile(pkg) as z:
        dest.write_bytes(z.read(f"resources/{model}.fmu"))
    return dest


def _starts(fmu: Path) -> dict[str, object]:
    """The start values of an FMU's variables as its modelDescription.xml states them (read by fmpy)."""
    conv = {"Real": float, "Integer": int, "Boolean": lambda s: {"true": True, "false": False}[s], "String": str}
    return {v.name: conv[v.type](v.start) for v in read_model_description(str(fmu)).modelVariables
            if v.start is not None}


def _series(r, name: str, n: int) -> np.ndarray:
    return np.column_stack([r[f"{name}[{i}]"] for i in range(1, n + 1)])


@pytest.fixture(scope="module")
def windy(built, tmp_path_factory) -> Path:
    """`tedhr export-ssp --controller hc --fmus BUILT --param wind.w20=10` (the CLI, as a user runs it)."""
    from tedhr_fmu.orchestrator.cli import main
    out = tmp_path_factory.mktemp("windy") / "windy.ssp"
    assert main(["export-ssp", "--controller", "hc", "--fmus", str(built), "--out", str(out),
                 "--param", "wind.w20=10"]) == 0
    return out


@pytest.fixture(scope="module")
def legacy(built, tmp_path_factory) -> Path:
    from tedhr_fmu.profiles import load_profile
    out = tmp_path_factory.mktemp("legacy") / "legacy.ssp"
    return ssp.export_ssp("hc", out, fmu_dir=built, profile=load_profile("legacy-design"))


def test_fmpy_simulate_ssp_flies_scenario_a_like_the_in_process_loop(packages, capsys):
    """e_a of fmpy's simulate_ssp over 60 s of the default HC package, computed from its result
    columns with the project's KPI code (plant.q against reference.q_r, both the values at t + h
    in fmpy's row t), against the in-process flight of scenario A.

    Timing. simulate_ssp is a Jacobi master: it steps every component on the outputs of the last
    step, then copies all connections, so each connection lags one 0.01 s step. The measurement of
    the state at t - h reaches the controller at t, whose u acts on the plant from t + h: two steps,
    20 ms from the state to the input that answers it, where the paper's loop has its 12 ms delay.
    HC is near its delay margin there (in process, e_a = 0.83 deg at 12 ms, 1.60 deg at 20 ms,
    5.5 deg at 25 ms), so the reference is `tedhr run --config hc-A --delay 0.02`, i.e. the same
    loop with the delay fmpy's scheme has, and `--aerodynamics on`: an SSP has no scenario, and its plant
    carries the physical vehicle (the drag of its own motion on; scenario A's paper reading switches it
    off, which `--param plant.aerodynamic_force=false` binds). Measured: fmpy 1.636 deg, in process 1.600 deg. The 10 %
    cover what still differs: the sensors' noise (the FMU's default seed 0, the CLI's seed 1 gives
    the sensors seed 3), the reference reaching the controller one step late, and fmpy's first
    step (inputs 0.0, the controller holds the hover input)."""
    from fmpy.ssp.simulation import simulate_ssp

    from tedhr_fmu.kpis import kpis_from_series
    from tedhr_fmu.orchestrator.run import apply_overrides, fly
    from tedhr_fmu.orchestrator.scenarios import load_scenario
    assert ssp.read_parameters(packages["hc"]) == {}  # the FMUs' defaults: profile paper, no scenario
    r = simulate_ssp(str(packages["hc"]), stop_time=60.0, step_size=0.01)
    capsys.readouterr()
    got = kpis_from_series(r["time"], _series(r, "plant.p", 3), _series(r, "reference.p_r", 3),
                           _series(r, "plant.q", 4), _series(r, "reference.q_r", 4),
                           _series(r, "controller.u", 6), _series(r, "plant.u_applied", 6))
    want = fly("hc", apply_overrides(load_scenario("A"), seed=1, delay=0.02, aerodynamics="on"), "core",
               record=False).kpis
    assert not got.diverged and got.samples == 6001 and want.samples == 6000
    assert got.e_a == pytest.approx(want.e_a, rel=0.10), (got.e_a, want.e_a)


def test_bindings_are_the_packaged_fmus_start_values(windy, legacy, packages, built, tmp_path):
    """Every parameter binding of an export is the start value of that component's packaged FMU;
    the FMUs of --fmus are left as they were built."""
    for pkg in (windy, legacy, packages["hcplus"]):
        comps = ssp.read_components(pkg)
        for comp, values in ssp.read_parameters(pkg).items():
            model = Path(comps[comp]).stem
            starts = _starts(_packaged(pkg, model, tmp_path / f"{model}.fmu"))
            for k, v in values.items():  # pythonfmu writes 16 digits (tilt_beta = 10 deg: 1 ulp off)
                assert starts[k] == (pytest.approx(v, rel=1e-15, abs=0) if isinstance(v, float) else v), (pkg, k)
    assert _starts(_packaged(windy, "TedhrWind", tmp_path / "w.fmu"))["w20"] == 10.0
    assert _starts(_packaged(legacy, "TedhrPlant", tmp_path / "p.fmu"))["inertia[1]"] == 0.06
    assert _starts(_packaged(legacy, "TedhrHC", tmp_path / "c.fmu"))["inertia[1]"] == 0.06
    assert _starts(_packaged(packages["hcplus"], "TedhrHC", tmp_path / "h.fmu"))["rate_feedforward"] is True
    assert _starts(built / "TedhrWind.fmu")["w20"] == 0.0 and _starts(built / "TedhrPlant.fmu")["inertia[1]"] == 0.03
    # a component without bindings keeps the FMU as built, byte for byte
    with zipfile.ZipFile(windy) as z:
        assert z.read("resources/TedhrPlant.fmu") == (built / "TedhrPlant.fmu").read_bytes()


def test_fmpy_simulate_ssp_flies_the_bound_wind(windy, built, tmp_path, capsys):
    """With --param wind.w20=10 fmpy's simulate_ssp (which ignores the SSD's bindings) flies wind, and
    exactly the loop that fmpy flies when it is given the binding as its parameter_set on the FMUs as
    built (w20 = 0 there): a master that applies the bindings and one that ignores them agree."""
    from types import SimpleNamespace

    from fmpy.ssp.simulation import simulate_ssp
    r = simulate_ssp(str(windy), stop_time=6.0, step_size=0.01)
    wind = _series(r, "wind.wind", 3)
    speed = np.linalg.norm(wind, axis=1)
    assert np.isfinite(wind).all() and speed[r["time"] > 1.0].min() > 0.1 and speed[-1] > 1.0, speed
    # the same SSD with the FMUs as built, and the binding applied by fmpy itself
    plain = tmp_path / "plain.ssp"
    with zipfile.ZipFile(windy) as zin, zipfile.ZipFile(plain, "w") as zout:
        zout.writestr("SystemStructure.ssd", zin.read("SystemStructure.ssd"))
        for m in ("TedhrReference", "TedhrSensors", "TedhrHC", "TedhrPlant", "TedhrWind"):
            zout.write(built / f"{m}.fmu", f"resources/{m}.fmu")
    ignored = simulate_ssp(str(plain), stop_time=6.0, step_size=0.01)
    assert np.abs(_series(ignored, "wind.wind", 3)).max() == 0.0  # the issue: the binding was not flown
    applied = simulate_ssp(str(plain), stop_time=6.0, step_size=0.01,
                           parameter_set=SimpleNamespace(parameters=[SimpleNamespace(name="wind.w20", value=10.0)]))
    capsys.readouterr()
    for name in r.dtype.names:
        np.testing.assert_array_equal(r[name], applied[name], err_msg=name)


def test_rewritten_fmus_are_those_a_build_with_the_values_makes(windy, legacy, built, tmp_path):
    """The packaged FMUs' model descriptions have the start values (every variable's, the outputs'
    too: the wind and the reference at t = 0 follow the parameters) of FMUs built afresh with the same
    values, the wind's given by variable name and the vehicle's by the profile (the build's other
    path); each has a GUID of its own that its manifest and binary agree with (fmpy instantiates it,
    the orchestrator's checks accept it) and that the original's GUID does not open."""
    from fmpy.fmi2 import FMU2Slave
    from fmpy import extract

    from tedhr_fmu.fmus.build import build_all
    from tedhr_fmu.orchestrator.host.builds import fmu_problem
    from tedhr_fmu.profiles import load_profile
    fresh = tmp_path / "fresh"
    build_all(fresh, ["TedhrWind", "TedhrPlant", "TedhrHC"], profile=load_profile("legacy-design"),
              variables={"TedhrWind": {"w20": 10.0}})
    for pkg, model in ((windy, "TedhrWind"), (legacy, "TedhrPlant"), (legacy, "TedhrHC")):
        fmu = _packaged(pkg, model, tmp_path / f"{model}.fmu")
        assert _starts(fmu) == _starts(fresh / f"{model}.fmu"), model
        assert _starts(fmu) != _starts(built / f"{model}.fmu"), model
        assert fmu_problem(fmu) is None
        md, orig = read_model_description(str(fmu)), read_model_description(str(built / f"{model}.fmu"))
        assert md.guid != orig.guid
        unzipped = extract(str(fmu))
        for guid, ok in ((md.guid, True), (orig.guid, False)):
            s = FMU2Slave(guid=guid, unzipDirectory=unzipped, modelIdentifier=model, instanceName="x")
            if not ok:
                with pytest.raises(Exception, match="instantiate"):
                    s.instantiate()
                continue
            s.instantiate()
            vrs = {v.name: v.valueReference for v in md.modelVariables}
            name = "w20" if model == "TedhrWind" else "inertia[1]"
            assert s.getReal([vrs[name]]) == [10.0 if model == "TedhrWind" else 0.06]  # the binary's value
            s.terminate()
            s.freeInstance()


def test_bad_bindings_are_refused_before_a_package_is_written(built, tmp_path, capsys):
    """A binding the component's model refuses (out of range, wrong type) is an error naming the
    component and the parameter, and nothing is written; so is an FMU of other code than this
    installation when it would have to carry bindings (its slave would not read them as this one)."""
    from tedhr_fmu.orchestrator.cli import main
    out = tmp_path / "bad.ssp"
    for param, words in (("wind.w20=-1", ("wind", "w20")), ("plant.mass=0", ("plant", "mass")),
                         ("sensors.seed=1.5", ("sensors.seed",)), ("reference.scenario=7", ("reference", "scenario"))):
        assert main(["export-ssp", "--controller", "hc", "--fmus", str(built), "--out", str(out),
                     "--param", param]) == 2, param
        err = capsys.readouterr().err
        assert all(w in err for w in words) and "Traceback" not in err, (param, err)
        assert list(tmp_path.iterdir()) == [], param
    # FMUs of other code: refused when they must carry bindings, used as they are when not
    other = tmp_path / "other"
    other.mkdir()
    for m in ("TedhrReference", "TedhrSensors", "TedhrHC", "TedhrPlant", "TedhrWind"):
        src = built / f"{m}.fmu"
        with zipfile.ZipFile(src) as zin, zipfile.ZipFile(other / src.name, "w") as zout:
            for info in zin.infolist():
                data = zin.read(info.filename)
                if info.filename == "resources/tedhr_manifest.json":
                    data = data.replace(b'"hash": "', b'"hash": "0', 1)
                zout.writestr(info, data)
    with pytest.raises(ssp.SspError, match="other tedhr_fmu code than this installation"):
        ssp.export_ssp("hc", out, fmu_dir=other, parameters={"wind": {"w20": 10.0}})
    assert not out.exists() and not out.with_name(out.name + ".part").exists()
    assert ssp.export_ssp("hc", out, fmu_dir=other) == out


def test_slave_start_values_by_variable_name(tmp_path):
    """The slaves read start values by FMU variable name from their resources (what the packaged FMUs
    carry): parameters and inputs, vector scalars one by one; a wrong type or an unknown name fails."""
    import json

    from tedhr_fmu.fmus.errors import FmuError
    from tedhr_fmu.fmus.start_values import START_VALUES_FILE
    from tedhr_fmu.fmus.slaves import TedhrPlant

    def plant(values):
        (tmp_path / START_VALUES_FILE).write_text(json.dumps({"variables": {"TedhrPlant": values}}))
        return TedhrPlant(instance_name="p", resources=str(tmp_path))

    p = plant({"inertia[1]": 0.06, "rotor1_spin": 1, "rho": 1.0, "p_start[3]": 2.0})
    assert p.param("inertia")[:2] == (0.06, 0.0) and p.param("rotor1_spin") == 1
    assert p._in["rho"][0] == 1.0 and p.param("p_start") == (0.0, 0.0, 2.0)
    with pytest.raises(FmuError, match="rotor1_spin = 1.5 .* not an Integer"):
        plant({"rotor1_spin": 1.5})
    with pytest.raises(FmuError, match="inertia\\[10\\]"):
        plant({"inertia[10]": 1.0})
    with pytest.raises(FmuError, match="rho = -1.0"):
        plant({"rho": -1.0})
