"""The mission, fence and rally lists kept across restarts of the bridge, as PX4 keeps them (dataman).

A bridge with a parameter file (``--params FILE``, the tests' and the default set-up) keeps its
accepted lists beside it, in ``FILE``'s folder as ``<stem>.missions.json``: each list as uploaded (the
rows the download answers: frame, command, param1-4, x, y [degE7], z), written after every accepted
upload or clear by a writer thread (coalesced: the control loop never waits for the disk; atomic
through a temporary file, so a killed bridge leaves the old file or the new one). A bridge started
on the same parameter file replays the rows through the upload's own checks (against its home and
fence: a list that no longer passes is dropped with the reason printed, the others kept).
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

from tedhr_fmu.atomic_files import atomic_write
from tedhr_fmu.tomlfiles import read_text

NAMES = ("mission", "fence", "rally")
"""The lists by mission_type (0, 1, 2), as the file names them."""
ROW = 9
"""Values per row: frame, command, param1-4, x, y, z."""


class MissionFileError(ValueError):
    """The stored lists cannot be read; the message names the file and what is wrong."""


def store_path(params_path: Path | None) -> Path | None:
    """Where the lists of a bridge with ``params_path`` are kept (None: not kept)."""
    if params_path is None:
        return None
    return Path(params_path).with_name(Path(params_path).stem + ".missions.json")


def load(path: Path | None) -> dict[int, list[tuple]]:
    """The stored rows by mission_type ({} when there is no file); MissionFileError when it is unreadable."""
    if path is None or not Path(path).exists():
        return {}
    text = read_text(path, "mission store", MissionFileError)
    try:
        data = json.loads(text)
    except (ValueError, RecursionError) as e:
        raise MissionFileError(f"{path}: not a valid mission store ({e}); delete it to start empty") from None
    if not isinstance(data, dict) or set(data) - set(NAMES):
        raise MissionFileError(f"{path}: expected the lists {', '.join(NAMES)}; delete it to start empty")
    out: dict[int, list[tuple]] = {}
    for mt, name in enumerate(NAMES):
        rows = data.get(name, [])
        if not isinstance(rows, list) or not all(
                isinstance(r, list) and len(r) == ROW and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                              for v in r) for r in rows):
            raise MissionFileError(f"{path}: {name} is not a list of {ROW}-number rows; delete it to start empty")
        out[mt] = [(int(r[0]), int(r[1]), *map(float, r[2:6]), int(r[6]), int(r[7]), float(r[8])) for r in rows]
    return out


class MissionWriter:
    """Writes the latest lists to ``path`` in a thread of its own; :meth:`flush` waits for it."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._pending: dict | None = None
        self._thread: threading.Thread | None = None

    def save(self, stored: dict[int, list]) -> None:
        snapshot = {NAMES[mt]: [list(r) for r in stored.get(mt, [])] for mt in range(len(NAMES))}
        with self._lock:
            self._pending = snapshot
            if self._thread is None:
                self._thread = threading.Thread(target=self._drain, name="tedhr-mission-writer", daemon=True)
                self._thread.start()

    def _drain(self) -> None:
        while True:
            with self._lock:
                snapshot, self._pending = self._pending, None
                if snapshot is None:
                    self._thread = None  # under the lock: a save after this starts a new writer
                    return
            try:
                self._write(json.dumps(snapshot, allow_nan=True) + "\n")
            except OSError:
                pass  # a full or read-only disk: the lists stay in memory, as PX4 without its SD card

    def _write(self, text: str) -> None:
        atomic_write(self.path, lambda f: f.write(text))

    def flush(self, timeout: float = 10.0) -> None:
        """Wait until what was saved is on disk (the bridge's close; tests)."""
        with self._lock:
            thread = self._thread
        if thread is not None:
            thread.join(timeout)


__all__ = ["NAMES", "MissionFileError", "MissionWriter", "load", "store_path"]
