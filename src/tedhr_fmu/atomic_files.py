"""Files written whole: a write goes through a temporary file in the same folder, renamed over the
target once complete and on disk, so that a killed writer leaves the old file or the new one and a
reader never sees half of one. Used by the results (orchestrator/results.py) and the bridge's kept
mission lists (mavlink_bridge/mission_store.py)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any, Callable


def _umask() -> int:
    """The process umask, read without changing it (Linux reports it in /proc; elsewhere set and restore)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write(path: Path, write: Callable[[Any], None], mode: str = "w") -> None:
    """Write through a temporary file in the same folder, then rename over ``path``.

    The file gets the mode a plain ``open`` would give it (0666 less the umask; an existing
    file keeps its own), not the temporary file's 0600; a symbolic link is written through:
    its target is replaced and the link stays.
    """
    path = Path(os.path.realpath(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        perm = path.stat().st_mode & 0o7777
    except FileNotFoundError:
        perm = 0o666 & ~_umask()
    # the writer's pid in the name: a killed writer's leftover is recognisable (sweep_temporaries)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}-", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            write(f)
            f.flush()
            os.fchmod(f.fileno(), perm)
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


__all__ = ["atomic_write"]
