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


# --- every path the documents name exists; the layout names every module ------------------------

DOCUMENTS = ("README.md", "docs/*.md", "benchmarks/README.md", "mavlink_bridge/README.md")
# folders a backticked or bare path must start with to be checked as a path of the repository
REPO_PREFIXES = ("src/", "docs/", "tests/", "scripts/", "benchmarks/", "orchestrator/", "fmus/",
                 "mavlink_bridge/", ".ci/")
# paths the commands write, not files of the repository
OUTPUT_PATHS = ("fmus/build",)
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
BACKTICKED = re.compile(r"`([^`\s]+)`")
BARE = re.compile(r"(?<![\w/.~$-])((?:" + "|".join(re.escape(p) for p in REPO_PREFIXES) + r")[\w./*-]*\w)")


def _documents() -> list[Path]:
    return sorted({p for pattern in DOCUMENTS for p in ROOT.glob(pattern)})


def _exists(path: Path) -> bool:
    if "*" in path.name or "*" in str(path.parent):
        return any(ROOT.glob(str(path.relative_to(ROOT))))
    return path.exists()


def _repo_path(text: str) -> str | None:
    """The repository path a backticked or bare mention names, or None if it is no such path."""
    text = re.sub(r"::.*$|:\d+(-\d+)?$", "", text).rstrip(".,;:")
    if not text.startswith(REPO_PREFIXES) or any(c in text for c in "<>${}") or "..." in text:
        return None
    if text.startswith(OUTPUT_PATHS):
        return None
    return text


def _named_paths(doc: Path) -> list[tuple[str, Path]]:
    """(how the document names it, the path it resolves to) for every link and repository path."""
    text = doc.read_text()
    found = []
    for m in LINK.finditer(text):
        target = m.group(1).split("#", 1)[0]
        if not target or re.match(r"[a-z]+:", target):  # an anchor in the page, a URL
            continue
        found.append((m.group(0), (doc.parent / target).resolve()))
    for pattern in (BACKTICKED, BARE):
        for m in pattern.finditer(text):
            path = _repo_path(m.group(1))
            if path is not None:
                found.append((m.group(1), ROOT / path))
    return found


def test_the_documents_parse():
    """The parser sees the README's links and the paths the docs name (so the next test checks something)."""
    readme = {shown for shown, _ in _named_paths(ROOT / "README.md")}
    assert any("docs/reproduction.md" in s for s in readme) and "tests/test_fmus.py" in readme, readme
    assert len([p for d in _documents() for p in _named_paths(d)]) > 200


def test_every_path_the_documents_name_exists():
    """Every relative link, and every path of the repository named in backticks or bare (src/...,
    docs/..., tests/..., scripts/..., benchmarks/...), in README.md, docs/*.md and the other READMEs
    exists; paths the commands write (results/, campaign folders, fmus/build) are not paths of the
    repository and are not checked."""
    missing = [f"{doc.relative_to(ROOT)}: {shown}" for doc in _documents()
               for shown, path in _named_paths(doc) if not _exists(path)]
    assert not missing, "\n".join(missing)


LAYOUT = ROOT / "docs" / "layout.md"
PACKAGE_FOLDERS = ("src/tedhr_fmu", "orchestrator", "mavlink_bridge", "fmus")


def _layout_rows() -> set[str]:
    """The paths in the first column of docs/layout.md's tables."""
    return set(re.findall(r"^\| `([^`]+)` \|", LAYOUT.read_text(), re.M))


def test_the_layout_names_every_module():
    """docs/layout.md has a row for every .py file of the package's four folders, as they are when the
    test runs (a module added or moved needs its row), and every row is a file that exists."""
    rows = _layout_rows()
    modules = sorted(str(p.relative_to(ROOT)) for folder in PACKAGE_FOLDERS for p in (ROOT / folder).rglob("*.py")
                     if "__pycache__" not in p.parts and "build" not in p.relative_to(ROOT / folder).parts)
    assert len(modules) > 60
    missing = [m for m in modules if m not in rows]
    assert not missing, f"modules without a row in docs/layout.md: {missing}"
    gone = sorted(r for r in rows if not _exists(ROOT / r))
    assert not gone, f"rows of docs/layout.md whose file is gone: {gone}"
