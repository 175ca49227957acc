"""A first ``tedhr run``: the FMUs' build says so on stderr, one line per FMU, and the run lists the
files it wrote. Real ``tedhr`` processes on an FMU folder of their own (``TEDHR_FMU_DIR``, the folder
used, and rebuilt when missing or stale, when no ``--fmu-dir`` is given); one full build for the
module (a few seconds with numba's cache warm, some 25 s cold), then rebuilds of single FMUs."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from tedhr_fmu.fmus import stamp
from tedhr_fmu.fmus.stamp import MANIFEST
from tedhr_fmu.orchestrator.host.builds import FMU_DIR_ENV, MODELS

BIN = Path(sys.executable).parent / "tedhr"
FLIGHT = ("run", "--config", "fc-hover", "--duration", "1", "--no-plots")
"""The smallest flight through the FMUs (the default backend, fmu): it needs the plant, wind,
reference, sensors and FC FMUs, and the build makes all six."""
LINE = re.compile(r"^  (Tedhr\w+)\.fmu \((\d+)/(\d+)\) \.\.\. \d+\.\d s$")


def tedhr(fmu_dir: Path, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in (FMU_DIR_ENV, "TEDHR_QUIET")}
    env[FMU_DIR_ENV] = str(fmu_dir)
    return subprocess.run([str(BIN), *args], capture_output=True, text=True, timeout=600, env=env)


def code_hashes() -> tuple[str, ...]:
    """The content hashes the FMUs are checked against, computed afresh (no per-process cache)."""
    stamp._cache.clear()
    return tuple(stamp.package_hashes(stamp.installed_roots()).values())


def unchanged_since(before: tuple[str, ...]) -> None:
    """Skip when the code was edited while the test ran (a shared checkout): its FMUs are stale then,
    and a rebuild is what should happen."""
    if code_hashes() != before:
        pytest.skip("tedhr_fmu was edited while the test ran; the FMUs are stale, rightly rebuilt")


def assert_no_build(r: subprocess.CompletedProcess, built: tuple[str, ...]) -> None:
    """``r`` succeeded and said nothing of FMUs (skipped if the code was edited since ``built``)."""
    assert r.returncode == 0, r.stderr
    if "FMU" in r.stderr:
        unchanged_since(built)
    assert "FMU" not in r.stderr and not built_lines(r.stderr), r.stderr


def built_lines(stderr: str) -> list[tuple[str, int, int]]:
    return [(m[1], int(m[2]), int(m[3])) for m in map(LINE.match, stderr.splitlines()) if m]


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    """A run on a missing FMU folder (a fresh clone's first use), with the figures."""
    root = tmp_path_factory.mktemp("first")
    fmus, out = root / "fmus", root / "results"
    r = tedhr(fmus, "run", "--config", "fc-hover", "--duration", "1", "--out", str(out))
    return r, fmus, out, code_hashes()


def test_first_use_builds_with_a_line_per_fmu(first):
    r, fmus, _, _ = first
    assert r.returncode == 0, r.stderr
    assert f"tedhr: building the FMUs (first use) in {fmus}" in r.stderr.splitlines()
    assert built_lines(r.stderr) == [(m, k + 1, len(MODELS)) for k, m in enumerate(MODELS)]
    assert re.search(r"^tedhr: 6 FMU\(s\) built in \d+\.\d s$", r.stderr, re.M)
    assert sorted(p.name for p in fmus.glob("*.fmu")) == sorted(f"{m}.fmu" for m in MODELS)
    assert "building" not in r.stdout and "Tedhr" not in r.stdout  # notices on stderr only


def test_up_to_date_fmus_build_nothing(first, tmp_path):
    _, fmus, _, built = first
    r = tedhr(fmus, *FLIGHT, "--out", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    assert_no_build(r, built)
    assert r.stderr.splitlines()[-1].startswith("fc-hover: done in ")


def test_listing_names_every_file_of_the_out_folder(first):
    r, _, out, _ = first
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    head = next(i for i, ln in enumerate(lines) if ln.endswith(f"results in {out}/"))
    listed = [ln[2:] for ln in lines[head + 1:]]
    assert all(ln.startswith("  ") for ln in lines[head + 1:])
    on_disk = sorted(os.listdir(out))  # the independent truth: what the folder holds
    assert sorted(Path(p).name for p in listed) == on_disk
    assert all(Path(p).parent == out and Path(p).is_file() for p in listed)
    assert {"fc-hover.csv", "kpis.json", "run.json", "pose.png", "mismatch.png"} <= set(on_disk)


def _stale_copy(fmus: Path, dest: Path, model: str) -> None:
    """``fmus`` copied to ``dest`` with ``model``'s FMU claiming other code (as after an edit)."""
    shutil.copytree(fmus, dest, ignore=shutil.ignore_patterns(".build*", "*.so"))
    fmu = dest / f"{model}.fmu"
    with zipfile.ZipFile(fmus / f"{model}.fmu") as zin, zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename == f"resources/{MANIFEST}":
                manifest = json.loads(data)
                manifest["packages"]["tedhr_fmu"]["hash"] = "0" * 64
                data = json.dumps(manifest).encode()
            zout.writestr(info, data)


def test_stale_fmu_is_rebuilt_alone_and_said(first, tmp_path):
    _, fmus, _, built = first
    unchanged_since(built)
    stale = tmp_path / "fmus"
    _stale_copy(fmus, stale, "TedhrSensors")
    r = tedhr(stale, *FLIGHT, "--out", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    assert f"tedhr: rebuilding the FMUs (the code changed) in {stale}" in r.stderr.splitlines()
    assert built_lines(r.stderr) == [("TedhrSensors", 1, 1)]
    assert_no_build(tedhr(stale, *FLIGHT, "--out", str(tmp_path / "o")), built)  # current now


def test_quiet_and_json(first, tmp_path):
    """--quiet: nothing at all on stderr, the build included; --json (no progress either): stdout is
    the JSON alone, stderr empty; the FMU is rebuilt all the same."""
    _, fmus, _, built = first
    unchanged_since(built)
    quiet, as_json = tmp_path / "quiet", tmp_path / "json"
    _stale_copy(fmus, quiet, "TedhrReference")
    r = tedhr(quiet, *FLIGHT, "--quiet", "--out", str(tmp_path / "o1"))
    assert r.returncode == 0, r.stderr
    assert r.stderr == "" and r.stdout == ""
    assert_no_build(tedhr(quiet, *FLIGHT, "--out", str(tmp_path / "o2")), built)
    _stale_copy(fmus, as_json, "TedhrReference")
    r = tedhr(as_json, *FLIGHT, "--json", "--out", str(tmp_path / "o3"))
    assert r.returncode == 0, r.stderr
    assert list(json.loads(r.stdout)) == ["fc-hover"] and r.stderr == ""
    assert_no_build(tedhr(as_json, *FLIGHT, "--out", str(tmp_path / "o4")), built)
