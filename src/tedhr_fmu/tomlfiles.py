"""Reading the project's TOML files (scenarios, profiles) with errors that name the file."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def read_table(path: Path, what: str, error: type[Exception]) -> dict[str, Any]:
    """The parsed file; bad TOML or an unreadable file raises ``error`` naming ``what`` (e.g. "profile")."""
    try:
        return tomllib.loads(Path(path).read_text())
    except tomllib.TOMLDecodeError as exc:
        raise error(f"bad TOML in {what} file {path}: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"cannot read {what} file {path}: {exc}") from None
