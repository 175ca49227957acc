"""A non-editable install: one top-level package, ``tedhr_fmu``, with the repository's folders as its
subpackages (``tedhr_fmu.orchestrator`` from orchestrator/, ``tedhr_fmu.mavlink_bridge`` from
mavlink_bridge/, ``tedhr_fmu.fmus`` from fmus/), every file the code reads at run time (C sources
compiled on the user's machine, scenarios, the SSP schemas, profiles, the bridge's README and
example), and entry points that work from a fresh environment.

The wheel is checked against the source tree, then installed into a fresh virtual environment (no
dependencies installed: those of this one are reachable from it through a ``.pth`` line, after its
own site-packages) and run from a folder outside the checkout. An FMU built from the checkout must
load there: its content hash may not depend on whether the subpackages sit inside ``tedhr_fmu/`` (a
wheel) or in folders of their own (an editable install)."""

from __future__ import annotations

import json
import os
import shutil
import site
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# where each package's files land in the wheel -> its folder in the source tree (pyproject's package-dir)
PACKAGES = {"tedhr_fmu": ROOT / "src" / "tedhr_fmu", "tedhr_fmu/orchestrator": ROOT / "orchestrator",
            "tedhr_fmu/mavlink_bridge": ROOT / "mavlink_bridge", "tedhr_fmu/fmus": ROOT / "fmus"}
SKIP_DIRS = {"__pycache__", "build"}  # caches and the built FMUs are made on the user's machine
OLD_TOP_LEVEL = ("orchestrator", "fmus", "mavlink_bridge")  # what the wheel put at the top before


def _data_files() -> set[str]:
    out = set()
    for pkg, folder in PACKAGES.items():
        for f in folder.rglob("*"):
            rel = f.relative_to(folder)
            if f.is_file() and f.suffix not in (".pyc", ".so") and not SKIP_DIRS & set(rel.parts[:-1]) \
                    and not rel.name.startswith("."):
                out.add(f"{pkg}/{rel.as_posix()}")
    return out


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    build = ROOT / "build"  # setuptools builds in the tree: leave no build/ behind that was not there
    had_build = build.exists()
    try:
        proc = subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps",
                               "-q", "-w", str(out)],
                              capture_output=True, text=True, timeout=300)
    finally:
        if not had_build:
            shutil.rmtree(build, ignore_errors=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (whl,) = out.glob("*.whl")
    return whl


def test_wheel_carries_every_package_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    wanted = _data_files()
    assert {"tedhr_fmu/orchestrator/host/fmi2_program.c", "tedhr_fmu/fmus/native/tedhr_fmi2.c",
            "tedhr_fmu/orchestrator/scenarios/A.toml", "tedhr_fmu/controllers/hc.py",
            "tedhr_fmu/mavlink_bridge/examples/offboard.py", "tedhr_fmu/profiles/paper.toml",
            "tedhr_fmu/fmus/ssp_schema/SystemStructureDescription.xsd", "tedhr_fmu/mavlink_bridge/README.md",
            "tedhr_fmu/orchestrator/__main__.py", "tedhr_fmu/mavlink_bridge/__main__.py"} <= wanted
    assert not wanted - names, sorted(wanted - names)


def test_wheel_has_one_top_level_package(wheel):
    top = {n.split("/", 1)[0] for n in zipfile.ZipFile(wheel).namelist()}
    dist_info = {t for t in top if t.endswith(".dist-info")}
    assert len(dist_info) == 1 and next(iter(dist_info)).startswith("tedhr_fmu-"), top
    assert top - dist_info == {"tedhr_fmu"}, sorted(top)
    entry_points = zipfile.ZipFile(wheel).read(f"{next(iter(dist_info))}/entry_points.txt").decode()
    assert "tedhr = tedhr_fmu.orchestrator.cli:main" in entry_points, entry_points


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    """A fresh virtual environment with the wheel installed (``--no-deps``, offline) and this
    environment's site-packages appended to its path for the dependencies. Appended as a plain path
    line, so this environment's editable-install hook (a ``.pth`` of its own) is not run there."""
    env_dir = tmp_path_factory.mktemp("venv") / "env"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env_dir)], check=True, timeout=120)
    python = env_dir / "bin" / "python"
    proc = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps",
                           "--no-index", "-q", str(wheel)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    purelib = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    Path(purelib, "zz_parent_env.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    return env_dir


def _run(venv: Path, args: list[str], cwd: Path, **env) -> subprocess.CompletedProcess:
    e = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    e.update(env)
    return subprocess.run(args, capture_output=True, text=True, timeout=300, cwd=str(cwd), env=e)


def test_installed_wheel_entry_points_and_imports(venv, tmp_path):
    """From outside the checkout: ``tedhr``, ``python -m tedhr_fmu.orchestrator`` and ``python -m
    tedhr_fmu.mavlink_bridge`` answer --help; the master imports from the new environment; the old
    top-level names no longer resolve; the package data is where the code looks for it; and the hash
    of each package an FMU carries equals that of the checkout's folders."""
    python = str(venv / "bin" / "python")
    r = _run(venv, [str(venv / "bin" / "tedhr"), "--help"], tmp_path)
    assert r.returncode == 0 and all(c in r.stdout for c in ("run", "campaign", "build-fmus", "bridge")), r.stderr
    r = _run(venv, [python, "-m", "tedhr_fmu.orchestrator", "--help"], tmp_path)
    assert r.returncode == 0 and "build-fmus" in r.stdout, r.stderr
    r = _run(venv, [python, "-m", "tedhr_fmu.mavlink_bridge", "--help"], tmp_path)
    assert r.returncode == 0 and "--mode" in r.stdout, r.stderr
    script = textwrap.dedent(f"""
        import importlib.util, json
        from pathlib import Path
        import tedhr_fmu, tedhr_fmu.fmus, tedhr_fmu.orchestrator.host.system
        from tedhr_fmu.fmus import native, ssp, stamp
        from tedhr_fmu.orchestrator.host import program
        from tedhr_fmu.orchestrator.scenarios import load_scenario
        from tedhr_fmu.profiles import load_profile
        print(json.dumps({{
            "files": [m.__file__ for m in (tedhr_fmu, tedhr_fmu.fmus, tedhr_fmu.orchestrator.host.system)],
            "old": [n for n in {list(OLD_TOP_LEVEL)!r} if importlib.util.find_spec(n) is not None],
            "scenario_A": load_scenario("A").name,
            "profile": load_profile("paper").name,
            "c_sources": [native.SOURCE.is_file(), (Path(program.__file__).parent / "fmi2_program.c").is_file()],
            "schema": (Path(ssp.__file__).parent / "ssp_schema" / "SystemStructureDescription.xsd").is_file(),
            "hashes": stamp.package_hashes(stamp.installed_roots()),
        }}))
    """)
    r = _run(venv, [python, "-c", script], tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert all(Path(f).is_relative_to(venv) for f in got["files"]), got["files"]
    # the wheel's layout: the subpackages inside tedhr_fmu/ (what makes the hash comparison below bite)
    assert Path(got["files"][1]).parent == Path(got["files"][0]).parent / "fmus"
    assert got["old"] == []
    assert got["scenario_A"] == "A" and got["profile"] == "paper" and got["c_sources"] == [True, True] and got["schema"]
    from tedhr_fmu.fmus import stamp
    assert got["hashes"] == stamp.package_hashes({"tedhr_fmu": ROOT / "src" / "tedhr_fmu", "tedhr_fmu.fmus": ROOT / "fmus"})


def test_fmu_built_from_the_checkout_runs_under_the_wheel(venv, tmp_path):
    """An FMU built here (editable install: tedhr_fmu.fmus in the repository's fmus/) is current for
    the wheel's master (fmu_problem) and instantiates and steps in the wheel's environment, where its
    load-time check compares its code with the wheel's tedhr_fmu/ and tedhr_fmu/fmus/."""
    from tedhr_fmu.fmus.build import build_all
    (fmu,) = build_all(tmp_path / "fmus", ["TedhrReference"])
    with zipfile.ZipFile(fmu) as z:
        names = set(z.namelist())
    assert {"resources/tedhr_fmu/references.py", "resources/tedhr_fmu/fmus/slaves.py",
            "resources/tedhr_fmu/fmus/stamp.py"} <= names
    assert not any(n.startswith(("resources/fmus/", "resources/tedhr_fmu/orchestrator/",
                                 "resources/tedhr_fmu/mavlink_bridge/")) for n in names)
    script = textwrap.dedent(f"""
        import json, os, sys
        from pathlib import Path
        from tedhr_fmu.orchestrator.host.builds import fmu_problem
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave
        path = {str(fmu)!r}
        problem = fmu_problem(Path(path))
        md = read_model_description(path)
        f = FMU2Slave(guid=md.guid, unzipDirectory=extract(path, {str(tmp_path / "unzip")!r}),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="r")
        f.instantiate()
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.exitInitializationMode()
        f.doStep(0.0, 0.5)
        vr = {{v.name: v.valueReference for v in md.modelVariables}}
        p = f.getReal([vr["p_r[1]"], vr["p_r[2]"], vr["p_r[3]"]])
        mods = sorted({{m.__file__ for n, m in sys.modules.items() if n.startswith("tedhr_fmu") and m.__file__}})
        print(json.dumps({{"problem": problem, "p_r": list(p), "modules": mods}}))
        sys.stdout.flush()
        os._exit(0)  # what is tested is printed; skip pythonfmu's interpreter finalisation
    """)
    r = _run(venv, [str(venv / "bin" / "python"), "-c", script], tmp_path, TEDHR_FMU_CACHE="0", TEDHR_JIT="0")
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["problem"] is None
    assert all(Path(m).is_relative_to(venv) for m in got["modules"]), got["modules"]  # the wheel's code ran it
    from tedhr_fmu.references import make_reference
    assert got["p_r"] == pytest.approx(make_reference("steps").sample(0.5).p.tolist(), abs=1e-12)
