"""The FMI 2.0 binary of the TedHR FMUs: ``tedhr_fmi2.c``, compiled at build time.

:func:`compile_binary` builds it with the C compiler of this machine (``$CC``, else ``cc``)
against this Python's headers (limited API 3.10) and the FMI 2.0 headers that fmpy ships.
Where that is impossible (no compiler, a platform other than Linux, or
``TEDHR_FMI_BINARY=pythonfmu``) the FMUs keep pythonfmu's generic binary, whose only
difference is that a bad value ends in fmi2Fatal instead of fmi2Error; the build says so.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

SOURCE = Path(__file__).resolve().parent / "tedhr_fmi2.c"
ENV = "TEDHR_FMI_BINARY"
"""``pythonfmu`` forces pythonfmu's binary; anything else (or unset) asks for ours."""


def platform_folder() -> str | None:
    """The FMI 2.0 ``binaries/`` folder this machine's build goes to, or None where we don't compile."""
    if sys.platform.startswith("linux") and sys.maxsize > 2**32:
        return "linux64"
    return None


def source_hash() -> str:
    return hashlib.sha256(SOURCE.read_bytes()).hexdigest()


def compile_binary(workdir: Path) -> tuple[Path | None, str]:
    """(the compiled library, a description) or (None, why pythonfmu's binary is kept)."""
    if os.environ.get(ENV, "").strip().lower() == "pythonfmu":
        return None, f"{ENV}=pythonfmu"
    if platform_folder() is None:
        return None, f"no build of tedhr_fmi2.c for {sys.platform}/{platform.machine()} yet"
    out, why = compile_library(SOURCE, workdir / "tedhr_fmi2.so", python=True)
    return (out, f"tedhr_fmi2 {source_hash()[:12]}") if out is not None else (None, why)


def compile_library(source: Path, out: Path, python: bool) -> tuple[Path | None, str]:
    """Compile one C file into the shared library ``out`` against the FMI 2.0 headers fmpy ships
    (and this Python's headers if ``python``): (out, "") or (None, why not)."""
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not cc:
        return None, "no C compiler found (install gcc, or set CC)"
    import fmpy
    fmi_headers = Path(fmpy.__file__).resolve().parent / "c-code"
    cmd = [cc, "-O2", "-shared", "-fPIC", "-o", str(out), str(source), "-I" + str(fmi_headers)]
    if python:
        cmd += ["-I" + sysconfig.get_paths()["include"], "-lpthread", "-ldl"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as e:
        return None, f"compiling {source.name} failed: {e}"
    if proc.returncode != 0 or not out.is_file():
        return None, f"compiling {source.name} failed: {(proc.stderr or proc.stdout).strip()[-800:]}"
    return out, ""
