"""Content stamp of the Python code an FMU carries (stdlib only).

All pythonfmu FMUs loaded into one process share one ``sys.modules``: the first copy of
``tedhr_fmu`` (or of this ``tedhr_fmu.fmus`` package) that gets imported serves every FMU. The
build writes :data:`MANIFEST` into each FMU's resources with the version and the hash of the
code it carries; at load time the slave script recomputes the hash of the code that is actually
imported and refuses to run on a mismatch (see ``fmus/build.py``).

An FMU carries the code its slaves import and nothing else: :func:`carried` follows every import
(function-level ones included) from :data:`ENTRY` through the :data:`PACKAGES`, with their
``__init__`` files, this module (the slave script loads it by path) and the FMI binary's C source.
So editing what no FMU imports (``fmus/ssp.py``, ``fmus/build.py``, the orchestrator, the bridge,
``tedhr_fmu/sweepspec.py``) leaves every built FMU up to date. The packages sit in the namespace
layout the imports need (``resources/tedhr_fmu/`` with ``resources/tedhr_fmu/fmus/`` inside it);
a file belongs to the longest package that holds it, so an FMU, a wheel and a checkout agree.

This module is loaded by file path from the FMU's resources, so it must not import
anything outside the standard library.
"""

from __future__ import annotations

import ast
import hashlib
import json
import os
from pathlib import Path

MANIFEST = "tedhr_manifest.json"
PACKAGES = ("tedhr_fmu", "tedhr_fmu.fmus")
"""The packages an FMU carries, by import name; each at :func:`package_dir` of the resources folder."""
ENTRY = "tedhr_fmu.fmus.slaves"
"""The module every FMU's entry script imports (its slave classes)."""
ALWAYS = {"tedhr_fmu.fmus": ("stamp.py", "native/tedhr_fmi2.c")}
"""Files an FMU carries besides the imports: this module (loaded by path) and the FMI binary's source."""
_cache: dict[tuple, dict[str, list[Path]]] = {}


def package_dir(root: str | os.PathLike, name: str) -> Path:
    """Where the package ``name`` (dotted) sits below an import root: ``tedhr_fmu.fmus`` -> ``root/tedhr_fmu/fmus``."""
    return Path(root, *name.split("."))


def roots_below(root: str | os.PathLike) -> dict[str, Path]:
    """The :data:`PACKAGES` below one import root (an FMU's resources, a stable copy, a staging folder)."""
    return {name: package_dir(root, name) for name in PACKAGES}


def installed_roots() -> dict[str, Path]:
    """The folders of the :data:`PACKAGES` this process imports."""
    import importlib
    return {name: Path(importlib.import_module(name).__file__).resolve().parent for name in PACKAGES}


def _module_file(roots: dict[str, Path], name: str) -> tuple[str, Path] | None:
    """(package, file) of module ``name`` under the longest of ``roots`` that holds it; None outside them."""
    for pkg in sorted(roots, key=len, reverse=True):
        if name == pkg or name.startswith(pkg + "."):
            base = Path(roots[pkg], *name[len(pkg) + 1:].split(".")) if name != pkg else Path(roots[pkg])
            for f in (base.with_suffix(".py"), base / "__init__.py"):
                if (name != pkg or f.name == "__init__.py") and f.is_file():
                    return pkg, f
            return None
    return None


def _imports(name: str, path: Path) -> set[str]:
    """Every module name ``path`` (module ``name``) may import, function-level imports included: for
    ``from M import a`` both ``M`` and ``M.a`` (``a`` may be a submodule).

    Memoised per process by (name, path, modification time, size) in one table that every copy of
    this module shares: each FMU's entry script loads its own copy (by file path), and parsing the
    same sixty files once per FMU was most of a worker's start (1.5 s of 2.4 for two FMU systems)."""
    st = path.stat()
    key = (name, str(path), st.st_mtime_ns, st.st_size)
    found = _PARSED.get(key)
    if found is None:
        found = _PARSED[key] = frozenset(_parse_imports(name, path))
    return set(found)


def _shared_table(name: str) -> dict:
    """A dict shared by every copy of this module in the process (kept in sys.modules under ``name``)."""
    import sys
    import types
    holder = sys.modules.get(name)
    if holder is None:
        holder = sys.modules[name] = types.ModuleType(name, "tedhr_fmu.fmus.stamp's per-process memo")
    return holder.__dict__.setdefault("table", {})


_PARSED: dict[tuple, frozenset] = _shared_table("_tedhr_fmu_stamp_imports")


def named_imports(name: str, path: Path) -> set[str]:
    """Every module name the file ``path`` (module ``name``) names in an ``import`` statement, read with
    ``ast`` (nothing is imported), function-level imports included: for ``from M import a`` both ``M``
    and ``M.a`` (``a`` may be a submodule); relative imports resolved against ``name``'s package."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1])
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)
    return out


def _parse_imports(name: str, path: Path) -> set[str]:
    """:func:`named_imports` and their parent packages: importing a.b.c runs a/__init__.py and
    a/b/__init__.py first, so an FMU needs those files too."""
    out = named_imports(name, path)
    return out | {".".join(m.split(".")[:i]) for m in out for i in range(1, m.count(".") + 1)}


def carried(roots: dict[str, Path]) -> dict[str, list[Path]]:
    """The files an FMU carries, by package: the import closure of :data:`ENTRY` within ``roots``
    and :data:`ALWAYS`, sorted (cached per set of roots)."""
    key = tuple(sorted((k, str(Path(v).resolve())) for k, v in roots.items()))
    if key in _cache:
        return _cache[key]
    found: dict[str, set[Path]] = {name: set() for name in roots}
    todo, seen = [ENTRY], set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        where = _module_file(roots, name)
        if where is None:
            continue  # the standard library, numpy, pythonfmu, ...: not carried
        pkg, path = where
        found[pkg].add(path)
        todo.extend(_imports(name, path) - seen)
    for pkg, files in ALWAYS.items():
        found[pkg].update(Path(roots[pkg], f) for f in files if Path(roots[pkg], f).is_file())
    _cache[key] = out = {pkg: sorted(files) for pkg, files in found.items()}
    return out


def package_hashes(roots: dict[str, Path]) -> dict[str, str]:
    """SHA-256 per package over the relative paths and contents of the files it carries (:func:`carried`)."""
    out = {}
    for pkg, files in carried(roots).items():
        h = hashlib.sha256()
        for f in files:
            h.update(f.relative_to(roots[pkg]).as_posix().encode() + b"\0")
            h.update(f.read_bytes().replace(b"\r\n", b"\n") + b"\0")
        out[pkg] = h.hexdigest()
    return out


def read_manifest(resources: str | os.PathLike) -> dict:
    return json.loads((Path(resources) / MANIFEST).read_text())


def check_loaded(manifest: dict) -> str | None:
    """None when the imported :data:`PACKAGES` match the manifest, else a message."""
    import importlib
    problems = []
    for name in PACKAGES:
        want = manifest["packages"][name]
        try:
            mod = importlib.import_module(name)
        except Exception as e:  # noqa: BLE001 - reported, not raised here
            problems.append(f"cannot import {name}: {e!r}")
            continue
        version = getattr(mod, "__version__", None) if name == "tedhr_fmu" else want.get("version")
        got = package_hashes(installed_roots())[name]
        if version != want.get("version") or got != want["hash"]:
            problems.append(f"{name}: this FMU carries version {want.get('version')} (hash {want['hash'][:12]}), "
                            f"but the process already imported version {version} (hash {got[:12]}) "
                            f"from {Path(mod.__file__).parent}")
    if not problems:
        return None
    return ("tedhr_fmu version mismatch: all pythonfmu FMUs in one process share sys.modules, so this FMU "
            "would run on other code than it was built with; load FMUs of one build only (and/or the same "
            "tedhr_fmu as the host). " + "; ".join(problems))


CACHE_ENV = "TEDHR_FMU_CACHE"
"""Folder of the per-user code cache (default ``$XDG_CACHE_HOME/tedhr-fmu`` or ``~/.cache/tedhr-fmu``);
``0`` turns the cache off (the FMU then runs from its extraction folder)."""


def cache_root() -> Path | None:
    """The per-user cache folder, or None when turned off."""
    env = os.environ.get(CACHE_ENV)
    if env is not None:
        return None if env.strip() in ("", "0", "off", "no") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "tedhr-fmu"


def stable_copy(resources: str | os.PathLike, manifest: dict) -> Path | None:
    """A folder holding this FMU's :data:`PACKAGES` at a path that does not change between
    extractions: ``<cache>/<hash of both>``, copied there once (atomically) from ``resources``.

    Why: numba caches compiled kernels next to their source (``__pycache__``). Every host extracts an
    FMU to a new folder, so from the extraction folder each new host process would compile again
    (some 6-7 s of CPU per FMU); from this folder it compiles once per user and code version. The
    copy is checked against the manifest's hashes on every load; None (use ``resources``) when the
    cache is off, not writable, not this user's own (or writable by others) or its content differs."""
    root = cache_root()
    if root is None:
        return None
    tag = "-".join(manifest["packages"][name]["hash"][:16] for name in PACKAGES)
    dest = root / tag
    try:
        root.mkdir(parents=True, exist_ok=True, mode=0o700)
        st = root.stat()
        if hasattr(os, "getuid") and (st.st_uid != os.getuid() or st.st_mode & 0o022):
            return None  # another user's folder, or writable by others: not a place to import code from
        if not dest.is_dir():
            import shutil
            import tempfile
            tmp = Path(tempfile.mkdtemp(prefix=".part-", dir=root))
            try:
                src = roots_below(resources)
                for name, files in carried(src).items():
                    for f in files:
                        target = package_dir(tmp, name) / f.relative_to(src[name])
                        target.parent.mkdir(parents=True, exist_ok=True)
                        shutil.copyfile(f, target)
                os.rename(tmp, dest)  # atomic; fails if another process was first, which is as good
            except OSError:
                shutil.rmtree(tmp, ignore_errors=True)
        _cache.clear()  # the copy may have been written just now
        got = package_hashes(roots_below(dest))
        if any(got[name] != manifest["packages"][name]["hash"] for name in PACKAGES):
            return None
        return dest
    except OSError:
        return None
