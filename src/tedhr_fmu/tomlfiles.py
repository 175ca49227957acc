"""Reading the project's TOML files (scenarios, profiles) with errors that name the file."""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: tomli, the package tomllib was made from (a dependency there)
    import tomli as tomllib


MAX_FILE_BYTES = 1 << 20
"""The largest settings file read (1 MiB; the largest real one, a profile with every value written out,
is about 1 KB): a bigger one is refused before it is read."""


def read_text(path: Path, what: str, error: type[Exception]) -> str:
    """The text of a settings file, or ``error`` naming ``what`` (e.g. "profile") and the real cause: no
    such file, not a regular file (a device such as /dev/zero, a folder, a pipe, also behind a
    symlink), larger than :data:`MAX_FILE_BYTES`, unreadable, or not UTF-8."""
    path = Path(path)
    try:
        st = os.stat(path)  # follows a symlink: what would be read
    except FileNotFoundError:
        raise error(f"no such {what} file: {path}") from None
    except OSError as exc:
        raise error(f"cannot read {what} file {path}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        kind = ("a folder" if stat.S_ISDIR(st.st_mode) else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)
                else "a pipe" if stat.S_ISFIFO(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode) else "not a file")
        via = f" (through the symlink to {os.path.realpath(path)})" if path.is_symlink() else ""
        raise error(f"{what} file {path} is {kind}{via}, not a regular file; give a file") from None
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)  # the size again: the file may have grown since stat
    except OSError as exc:
        raise error(f"cannot read {what} file {path}: {exc.strerror or exc}") from None
    if len(data) > MAX_FILE_BYTES:
        raise error(f"{what} file {path} is larger than {MAX_FILE_BYTES} bytes; a {what} file is a few KB") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{what} file {path} is not UTF-8 text (byte {exc.start})") from None


def read_table(path: Path, what: str, error: type[Exception]) -> dict[str, Any]:
    """The parsed file; bad TOML or an unreadable file raises ``error`` naming ``what`` (e.g. "profile")."""
    text = read_text(path, what, error)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:  # its message names the line and column
        raise error(f"bad TOML in {what} file {path}: {exc}") from None
    except RecursionError:
        raise error(f"bad TOML in {what} file {path}: nested too deeply") from None
