"""Content stamp of the Python packages an FMU carries (stdlib only).

All pythonfmu FMUs loaded into one process share one ``sys.modules``: the first copy of
``tedhr_fmu`` (or of this ``tedhr_fmu.fmus`` package) that gets imported serves every FMU. The
build writes :data:`MANIFEST` into each FMU's resources with the version and the hash of the
copies it carries; at load time the slave script recomputes the hash of the copies that
are actually imported and refuses to run on a mismatch (see ``fmus/build.py``).

An FMU carries the :data:`PACKAGES` in the namespace layout the imports need
(``resources/tedhr_fmu/`` with ``resources/tedhr_fmu/fmus/`` inside it). The hash of a package
covers exactly the files that define it: that of ``tedhr_fmu`` (the core) leaves out the
:data:`SUBPACKAGES`, which an installed wheel places inside its folder and an editable install
leaves in the repository's own folders, so that an FMU, a wheel and a checkout agree.

This module is loaded by file path from the FMU's resources, so it must not import
anything outside the standard library.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

MANIFEST = "tedhr_manifest.json"
PACKAGES = ("tedhr_fmu", "tedhr_fmu.fmus")
"""The packages an FMU carries, by import name; each at :func:`package_dir` of the resources folder."""
SUBPACKAGES = ("fmus", "orchestrator", "mavlink_bridge")
"""The subpackages of the ``tedhr_fmu`` namespace installed from folders of their own (pyproject's
package-dir): never part of the hash of the folder they may sit in."""
_EXCLUDE_DIRS = {"__pycache__", "build"}
_cache: dict[str, str] = {}


def package_dir(root: str | os.PathLike, name: str) -> Path:
    """Where the package ``name`` (dotted) sits below an import root: ``tedhr_fmu.fmus`` -> ``root/tedhr_fmu/fmus``."""
    return Path(root, *name.split("."))


def package_files(root: str | os.PathLike) -> list[Path]:
    """The ``*.py`` (and ``*.c``: the FMI binary's source) files of a package directory, sorted,
    without caches, build output and the :data:`SUBPACKAGES` folders directly below it (packages
    of their own, wherever an installation puts them)."""
    root = Path(root)
    out = []
    for dirpath, dirnames, filenames in os.walk(root):
        top = Path(dirpath) == root
        dirnames[:] = sorted(d for d in dirnames if d not in _EXCLUDE_DIRS and not (top and d in SUBPACKAGES))
        for name in sorted(filenames):
            if name.endswith((".py", ".c")):
                out.append(Path(dirpath) / name)
    return out


def package_hash(root: str | os.PathLike) -> str:
    """SHA-256 over the relative paths and contents of :func:`package_files` (cached per path)."""
    key = str(Path(root).resolve())
    if key not in _cache:
        h = hashlib.sha256()
        for f in package_files(root):
            h.update(f.relative_to(root).as_posix().encode() + b"\0")
            h.update(f.read_bytes().replace(b"\r\n", b"\n") + b"\0")
        _cache[key] = h.hexdigest()
    return _cache[key]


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
        got = package_hash(Path(mod.__file__).parent)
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
                for name in PACKAGES:
                    src = package_dir(resources, name)
                    for f in package_files(src):
                        target = package_dir(tmp, name) / f.relative_to(src)
                        target.parent.mkdir(parents=True, exist_ok=True)
                        shutil.copyfile(f, target)
                os.rename(tmp, dest)  # atomic; fails if another process was first, which is as good
            except OSError:
                shutil.rmtree(tmp, ignore_errors=True)
        for name in PACKAGES:
            _cache.pop(str(package_dir(dest, name).resolve()), None)
            if package_hash(package_dir(dest, name)) != manifest["packages"][name]["hash"]:
                return None
        return dest
    except OSError:
        return None
