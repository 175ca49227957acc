"""The FMUs carry the code their slaves import and are stale only when that code changes.

Truth: the files inside a built FMU (its resources), the manifest the build wrote, and edits made to
a copy of the installed packages (never to the checkout itself): an edit of what no FMU imports
(fmus/ssp.py, fmus/build.py, tedhr_fmu/sweepspec.py) leaves every FMU up to date, an edit of what they
import (fmus/_base.py, tedhr_fmu/dynamics.py, a function-level import) does not.
"""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path

import pytest

from tedhr_fmu.fmus import stamp
from tedhr_fmu.orchestrator.host.builds import MODELS, ensure_fmus, fmu_problem


@pytest.fixture
def copied(tmp_path) -> dict[str, Path]:
    """A copy of the installed tedhr_fmu and tedhr_fmu.fmus packages (their .py and .c files)."""
    roots = stamp.installed_roots()
    out = {"tedhr_fmu": tmp_path / "core", "tedhr_fmu.fmus": tmp_path / "fmus"}
    for name, src in roots.items():
        for f in src.rglob("*"):
            if f.suffix in (".py", ".c") and "__pycache__" not in f.parts and "build" not in f.relative_to(src).parts:
                target = out[name] / f.relative_to(src)
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(f, target)
    return out


def _edit(path: Path) -> None:
    path.write_text(path.read_text() + "\n# an edit\n")


def test_a_copy_hashes_as_the_installation(copied):
    assert stamp.package_hashes(copied) == stamp.package_hashes(stamp.installed_roots())


@pytest.mark.parametrize("package, file", [("tedhr_fmu.fmus", "ssp.py"), ("tedhr_fmu.fmus", "build.py"),
                                           ("tedhr_fmu.fmus", "container.py"), ("tedhr_fmu", "sweepspec.py"),
                                           ("tedhr_fmu", "timeline.py")])
def test_editing_what_no_fmu_imports_keeps_the_stamp(copied, package, file):
    before = stamp.package_hashes(copied)
    _edit(copied[package] / file)
    assert stamp.package_hashes(copied) == before


@pytest.mark.parametrize("package, file", [("tedhr_fmu.fmus", "_base.py"), ("tedhr_fmu.fmus", "stamp.py"),
                                           ("tedhr_fmu.fmus", "native/tedhr_fmi2.c"), ("tedhr_fmu", "dynamics.py"),
                                           ("tedhr_fmu", "__init__.py"), ("tedhr_fmu", "controllers/hc.py")])
def test_editing_what_the_fmus_import_changes_the_stamp(copied, package, file):
    before = stamp.package_hashes(copied)
    _edit(copied[package] / file)
    stamp._cache.clear()
    assert stamp.package_hashes(copied)[package] != before[package]


def test_a_function_level_import_is_followed(copied):
    """A module imported only inside a function of a carried module is carried too."""
    assert (copied["tedhr_fmu"] / "sweepspec.py") not in stamp.carried(copied)["tedhr_fmu"]
    base = copied["tedhr_fmu.fmus"] / "_base.py"
    base.write_text(base.read_text() + "\n\ndef _late():\n    from tedhr_fmu import sweepspec  # noqa: F401\n")
    stamp._cache.clear()
    assert (copied["tedhr_fmu"] / "sweepspec.py") in stamp.carried(copied)["tedhr_fmu"]


def test_built_fmus_carry_exactly_the_followed_code_and_are_up_to_date():
    """Every built FMU holds in its resources the files :func:`stamp.carried` names (no orchestrator, no
    bridge, no fmus/ssp.py), its manifest has the installation's hashes, and the host finds it up to date."""
    d = ensure_fmus(None)
    want = {f"resources/{stamp.package_dir('', name).as_posix()}/{f.relative_to(root).as_posix()}"
            for name, root in stamp.installed_roots().items() for f in stamp.carried(stamp.installed_roots())[name]}
    for model in MODELS:
        with zipfile.ZipFile(d / f"{model}.fmu") as z:
            names = {n for n in z.namelist() if n.startswith("resources/tedhr_fmu/") and n.endswith((".py", ".c"))}
            manifest = json.loads(z.read(f"resources/{stamp.MANIFEST}"))
        assert names == want, model
        assert not any(part in n for n in names for part in ("orchestrator/", "mavlink_bridge/", "/ssp.py", "/build.py"))
        assert {k: v["hash"] for k, v in manifest["packages"].items()} == stamp.package_hashes(stamp.installed_roots())
        assert fmu_problem(d / f"{model}.fmu") is None
