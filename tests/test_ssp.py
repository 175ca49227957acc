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
    from tedhr_fmu.orchestrator.master import FmuSystem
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
    from tedhr_fmu.orchestrator.master import fly_fmus
    from tedhr_fmu.orchestrator.run import apply_overrides, fly
    from tedhr_fmu.orchestrator.scenarios import load_scenario
    sc = apply_overrides(load_scenario("B"), seed=3, duration=4.0)
    a = fly("hcplus", sc, "core")
    b = fly_fmus("hcplus", sc, fmu_dir=built, ssp=packages["hcplus"])
    for key in a.series:
        np.testing.assert_array_equal(b.series[key], a.series[key], err_msg=key)


@pytest.mark.parametrize("controller", ["hc", "fc"])
def test_fmpy_simulate_ssp_flies_the_exported_loop(packages, controller, capsys):
    """fmpy's own SSP master feeds 0.0 to every connected input at the first step (q = 0: HC
    returned NaN and the run stopped). The controller now says so and holds the hover input; the
    loop then tracks the reference (both read from fmpy's result), within 0.1 m after take-off."""
    from fmpy.ssp.simulation import simulate_ssp
    r = simulate_ssp(str(packages[controller]), stop_time=8.0, step_size=0.01)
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
