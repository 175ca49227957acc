"""Result files, written atomically: a failed run leaves no half file and earlier results intact.

A results folder is written whole (:func:`staged_folder`): into a hidden sibling
``.<name>.part-<pid>`` that replaces the folder only when complete. A killed run leaves
only that hidden folder, recognisable by its name and swept by the next run into the same
parent; a reused folder holds exactly the last run's files, never stale ones of another.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from tedhr_fmu.atomic_files import atomic_write  # noqa: F401 - the results' writer, re-exported


_TEMPORARY = re.compile(r"^\..+\.(\d+)-[^.]+\.tmp$")


def sweep_temporaries(folder: Path) -> list[Path]:
    """Remove the temporary files of :func:`atomic_write` left in ``folder`` by killed processes."""
    removed = []
    try:
        entries = list(Path(folder).iterdir())
    except OSError:
        return removed
    for p in entries:
        m = _TEMPORARY.match(p.name)
        if m and p.is_file() and not _alive(int(m.group(1))):
            try:
                p.unlink()
                removed.append(p)
            except OSError:
                pass
    return removed


class ResultsFolderError(OSError):
    """--out cannot be used as a results folder; the message says why and what to do."""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def check_results_folder(out: Path, marker: str) -> Path:
    """``out`` as an absolute path if :func:`staged_folder` may replace it (missing, empty or holding
    ``marker``), else :class:`ResultsFolderError`: checked before the flights, not after them."""
    out = Path(os.path.abspath(out))
    if out.exists() and not out.is_dir():
        raise ResultsFolderError(f"--out {out} is a file, not a folder; choose a folder path")
    if out.is_dir() and any(out.iterdir()) and not (out / marker).is_file():
        raise ResultsFolderError(f"--out {out} is a folder of other files (no {marker}); results replace the "
                                 "folder as a whole, so choose a new or empty folder")
    return out


@contextmanager
def staged_folder(out: Path, marker: str) -> Iterator[Path]:
    """A fresh hidden folder to write results into; on success it replaces ``out`` as a whole.

    ``out`` may be missing, empty or an earlier results folder (it holds ``marker``); anything
    else (a file, a folder of other files) is refused, never replaced. On an exception the
    staged folder is removed and ``out`` stays as it was.
    """
    out = check_results_folder(out, marker)
    parent = out.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ResultsFolderError(f"cannot create the results folder {out}: {exc.strerror or exc}") from None
    pattern = re.compile(rf"^\.{re.escape(out.name)}\.(part|old)-(\d+)$")
    for p in parent.iterdir():  # leftovers of killed runs
        m = pattern.match(p.name)
        if m and not _alive(int(m.group(2))):
            shutil.rmtree(p, ignore_errors=True)
    stage = parent / f".{out.name}.part-{os.getpid()}"
    try:
        stage.mkdir(mode=0o777)
    except FileExistsError:
        shutil.rmtree(stage)
        stage.mkdir(mode=0o777)
    except OSError as exc:
        raise ResultsFolderError(f"cannot write the results folder {out}: {exc.strerror or exc}") from None
    try:
        yield stage
        if out.is_dir():
            old = parent / f".{out.name}.old-{os.getpid()}"
            os.replace(out, old)
            os.replace(stage, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(stage, out)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise


def file_name(name: str) -> str:
    """A configuration name as a file name inside the results folder: path separators and other
    characters that could leave the folder (``/``, ``..``, a leading dot) become ``_``."""
    safe = re.sub(r"[^A-Za-z0-9_.+=-]", "_", name).lstrip(".")
    return safe.replace("..", "__") or "_"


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


_CSV_BLOCK_ROWS = 512
"""Rows formatted at a time by :func:`write_series_csv`: a block's text (about 0.5 MB) stays in the CPU's
cache while its commas are turned into line ends and it is written (a 600 s flight: 87 ms in blocks of
512 rows against 140 ms for the whole table at once; benchmarks/bench_series.py)."""


def _csv_rows(block: np.ndarray) -> bytes | memoryview:
    """The CSV lines of the rows of ``block`` (2-D, float64, C order), each ending in a line end."""
    import orjson
    m = block.shape[1]
    text = bytearray(orjson.dumps(block.ravel(), option=orjson.OPT_SERIALIZE_NUMPY))
    chars = np.frombuffer(text, dtype=np.uint8)
    chars[np.flatnonzero(chars == ord(","))[m - 1::m]] = ord("\n")  # the commas between rows
    text[-1:] = b"\n"  # the closing bracket: the last line's end
    body: bytes | memoryview = memoryview(text)[1:]  # without the opening bracket, not copied
    if np.isnan(block).any():
        body = bytes(body).replace(b"null", b"nan")
    infinite = np.flatnonzero(np.isinf(block).any(axis=1))
    if infinite.size:  # rare (a flight stopped on a non-finite value): those rows by repr
        lines = bytes(body).split(b"\n")
        for i in infinite:
            lines[i] = ",".join(map(repr, block[i].tolist())).encode()
        body = b"\n".join(lines)
    return body


def write_series_csv(path: Path, columns: list[str], table: np.ndarray) -> None:
    """Time series as CSV: one header row of column names with units, then one row per sample, each
    value the shortest decimal that reads back as the same double (the file holds the flight's values
    exactly; before, ``%.10g`` roundings).

    The values are orjson's serialisation of each block of rows flattened (``OPT_SERIALIZE_NUMPY``: the
    floats formatted in compiled code by the shortest round-trip algorithm), every m-th comma turned
    into a line end (m columns; numbers hold no commas): a 60 s flight's 6000 x 58 table in about
    10 ms, against 58 ms for numpy's ``savetxt`` (benchmarks/README.md), so writing is no slower than
    the flight. JSON has no NaN or infinity (orjson writes ``null``): NaN is written ``nan``, as
    ``savetxt`` did (``numpy.loadtxt``, pandas and MATLAB read it); a row that holds an infinity is
    written with Python's ``repr`` (``inf``, ``-inf``)."""
    table = np.ascontiguousarray(table, dtype=np.float64)
    if table.ndim == 1:
        table = table.reshape(-1, 1)

    def write(f):
        f.write((",".join(columns) + "\n").encode())
        if table.size == 0:
            return
        for i in range(0, len(table), _CSV_BLOCK_ROWS):
            f.write(_csv_rows(table[i:i + _CSV_BLOCK_ROWS]))
    atomic_write(path, write, mode="wb")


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
            cause = f" ({k['diverged_cause']})" if k.get("diverged_cause") else ""
            lines.append(f"{name:14s} {'--':>9s} {'--':>10s} {'--':>11s} {'--':>9s}  at {k['diverged_at']:.2f} s{cause}")
        else:
            lines.append(f"{name:14s} {k['e_p']:9.4f} {k['e_a']:10.3f} {k['u_n']:11.1f} {k['u_e']:9.3f}  no")
        if paper is not None and name in paper:
            p = paper[name]
            if p is None:
                lines.append(f"{'  (paper)':14s} {'--':>9s} {'--':>10s} {'--':>11s} {'--':>9s}  diverged ~42 s")
            else:
                lines.append(f"{'  (paper)':14s} {p['e_p']:9.3f} {p['e_a']:10.3f} {p['u_n']:11.0f} {p['u_e']:9.3f}")
    return "\n".join(lines)
