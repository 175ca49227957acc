"""Result files, written atomically: a failed run leaves no half file and earlier results intact."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np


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
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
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


def write_json(path: Path, data: Any) -> None:
    """Standard JSON: a NaN or infinite number (a KPI without samples) is written as null."""
    atomic_write(path, lambda f: json.dump(_finite(data), f, indent=2, sort_keys=False, default=_jsonable,
                                           allow_nan=False))


def _finite(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, (float, np.floating)) and not math.isfinite(x):
        return None
    return x


def write_series_csv(path: Path, columns: list[str], table: np.ndarray) -> None:
    """Time series as CSV, one header row of column names with units."""
    def write(f):
        f.write(",".join(columns) + "\n")
        np.savetxt(f, table, delimiter=",", fmt="%.10g")
    atomic_write(path, write)


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def kpi_table(rows: dict[str, dict], paper: dict[str, dict | None] | None = None) -> str:
    """A plain-text KPI table (one row per configuration), the paper's values beside ours."""
    head = f"{'configuration':14s} {'e_p [m]':>9s} {'e_a [deg]':>10s} {'u_n [Hz^2]':>11s} {'u_e [Hz]':>9s}  diverged"
    lines = [head, "-" * len(head)]
    for name, k in rows.items():
        if k.get("diverged"):
            lines.append(f"{name:14s} {'--':>9s} {'--':>10s} {'--':>11s} {'--':>9s}  at {k['diverged_at']:.2f} s")
        else:
            lines.append(f"{name:14s} {k['e_p']:9.4f} {k['e_a']:10.3f} {k['u_n']:11.1f} {k['u_e']:9.3f}  no")
        if paper is not None and name in paper:
            p = paper[name]
            if p is None:
                lines.append(f"{'  (paper)':14s} {'--':>9s} {'--':>10s} {'--':>11s} {'--':>9s}  diverged ~42 s")
            else:
                lines.append(f"{'  (paper)':14s} {p['e_p']:9.3f} {p['e_a']:10.3f} {p['u_n']:11.0f} {p['u_e']:9.3f}")
    return "\n".join(lines)
