"""Folders to extract FMUs to, named after the process, and the sweep of those of dead processes."""

from __future__ import annotations

from pathlib import Path

_UNZIP_PREFIX = "tedhr-fmu-"
_swept = False


def unzip_dir() -> str:
    """A new folder to extract an FMU to, named after this process (``tedhr-fmu-<pid>-...``).
    :meth:`~tedhr_fmu.orchestrator.host.fmu.Fmu.close` deletes it; a process that was killed cannot, so the first call of every
    process deletes the folders of processes that no longer run (a killed campaign's workers)."""
    import os
    import shutil
    import tempfile
    global _swept
    if not _swept:
        _swept = True
        for d in Path(tempfile.gettempdir()).glob(_UNZIP_PREFIX + "*-*"):
            pid = d.name[len(_UNZIP_PREFIX):].split("-", 1)[0]
            if pid.isdigit() and not _alive(int(pid)):
                shutil.rmtree(d, ignore_errors=True)
    return tempfile.mkdtemp(prefix=f"{_UNZIP_PREFIX}{os.getpid()}-")


def _alive(pid: int) -> bool:
    import os
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True
