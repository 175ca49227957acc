"""The repository's documents stand alone: the design notes it points to are its own
(docs/design.md), and every section a docstring or comment names exists there."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("*.py", "*.md", "*.c", "*.toml")


def _tracked() -> list[Path]:
    out = subprocess.run(["git", "ls-files", *SOURCES], cwd=ROOT, capture_output=True, text=True, check=True)
    return [ROOT / f for f in out.stdout.split() if (ROOT / f).is_file()]


def _sections() -> set[str]:
    heads = re.findall(r"^#{2,3} (\d+(?:\.\d+)?)\.? ", (ROOT / "docs" / "design.md").read_text(), re.M)
    return set(heads)


def test_no_reference_to_the_external_design_notes():
    """Before: 45 docstrings and comments pointed to the upper-case design notes file of an earlier
    workspace, which is not in the repository (its name is spelled in pieces here so that this
    file passes its own check)."""
    pattern = re.compile(r"(?<![/\w])" + "DESIGN" + r"\.md")
    bad = [f"{p.relative_to(ROOT)}:{i}" for p in _tracked()
           for i, line in enumerate(p.read_text(errors="replace").splitlines(), 1) if pattern.search(line)]
    assert not bad, bad


def test_every_design_section_named_exists():
    sections = _sections()
    assert {"2", "3.1", "9"} <= sections  # the parser reads the headings
    refs = []
    for p in _tracked():
        for m in re.finditer(r"docs/design\.md §(\d+(?:\.\d+)?)(?:-§(\d+(?:\.\d+)?))?", p.read_text(errors="replace")):
            refs += [(p.relative_to(ROOT), s) for s in m.groups() if s]
    assert len(refs) > 30
    missing = [(str(p), s) for p, s in refs if s not in sections]
    assert not missing, missing


def test_no_paths_outside_the_repository():
    """The docs and code name no file of the machine they were written on."""
    bad = [str(p.relative_to(ROOT)) for p in _tracked() if p.name != "test_docs.py"
           and re.search(r"/work/(shared|main|wt)\b|\.\./shared/", p.read_text(errors="replace"))]
    assert not bad, bad
