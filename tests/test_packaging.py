"""A non-editable install carries every file of the packages: the modules, the files the code
reads at run time (C sources compiled on the user's machine, scenarios, the SSP schemas), the
bridge's README and example. The wheel against the source tree."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# package -> its folder in the source tree (pyproject's package-dir)
PACKAGES = {"tedhr_fmu": ROOT / "src" / "tedhr_fmu", "orchestrator": ROOT / "orchestrator",
            "mavlink_bridge": ROOT / "mavlink_bridge", "fmus": ROOT / "fmus"}
SKIP_DIRS = {"__pycache__", "build"}  # caches and the built FMUs are made on the user's machine


def _data_files() -> set[str]:
    out = set()
    for pkg, folder in PACKAGES.items():
        for f in folder.rglob("*"):
            rel = f.relative_to(folder)
            if f.is_file() and f.suffix not in (".pyc", ".so") and not SKIP_DIRS & set(rel.parts[:-1]) \
                    and not rel.name.startswith("."):
                out.add(f"{pkg}/{rel.as_posix()}")
    return out


def test_wheel_carries_every_package_file(tmp_path):
    build = ROOT / "build"  # setuptools builds in the tree: leave no build/ behind that was not there
    had_build = build.exists()
    try:
        proc = subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps",
                               "-q", "-w", str(tmp_path)],
                              capture_output=True, text=True, timeout=300)
    finally:
        if not had_build:
            shutil.rmtree(build, ignore_errors=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (wheel,) = tmp_path.glob("*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    wanted = _data_files()
    assert {"orchestrator/fmi2_program.c", "fmus/native/tedhr_fmi2.c", "orchestrator/scenarios/A.toml",
            "tedhr_fmu/controllers/hc.py", "mavlink_bridge/examples/offboard.py"} <= wanted
    assert not wanted - names, sorted(wanted - names)
