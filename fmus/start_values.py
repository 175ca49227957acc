"""The start values of the FMUs' parameters: the core's defaults, a profile's values the FMU was built
with, and per-variable values (an SSP export's bindings), from ``resources/tedhr_start_values.json``;
and each parameter's description from the comment beside its field in the core's dataclass."""

from __future__ import annotations

import dataclasses
import functools
import inspect
import json
import re
from pathlib import Path
from typing import Any

from .errors import FmuError

_FIELD_COMMENT = re.compile(r"^\s+(\w+)\s*:[^=#]+=[^#]*#\s*(.+?)\s*$")


def field_descriptions(cls: type) -> dict[str, str]:
    """Descriptions of a params dataclass's fields, from the comments after them in the core source.

    Read once per class and process (``inspect.getsource`` parses the whole module: about 8 ms per
    class, paid by every fmi2Instantiate and fmi2Reset before); a copy, so a caller may change it."""
    return dict(_field_descriptions(cls))


@functools.lru_cache(maxsize=None)
def _field_descriptions(cls: type) -> dict[str, str]:
    out: dict[str, str] = {}
    try:
        lines = inspect.getsource(cls).splitlines()
    except (OSError, TypeError):
        return out
    for line in lines:
        m = _FIELD_COMMENT.match(line)
        if m:
            out[m.group(1)] = m.group(2)
    return out


START_VALUES_FILE = "tedhr_start_values.json"
"""In the resources of an FMU built with start values other than the core's defaults (``tedhr build-fmus
--profile``, the FMUs ``tedhr export-ssp`` packs): ``{class name: {field: value}}``, a profile's values
by params dataclass, which replace the core's defaults as the parameters' start values, and
:data:`START_VARIABLES` ``{slave class name: {variable name: value}}``, start values by FMU variable
name (a vector's scalars as ``name[i]``), which win over both: the SSP's parameter bindings."""
START_VARIABLES = "variables"
"""The key of the per-variable start values in :data:`START_VALUES_FILE` (no params class has this name)."""


def read_start_values(resources: str | None) -> dict[str, dict[str, Any]]:
    """The profile values an FMU was built with, from its own resources folder (the importer passes it to
    each instance; not from ``__file__``: all pythonfmu FMUs of a process share one ``fmus`` module). The
    builder instantiates the slave with the staging folder as ``resources``, where the file is too."""
    if resources is None:
        return {}
    path = Path(resources) / START_VALUES_FILE
    return json.loads(path.read_text()) if path.is_file() else {}


def start_values(cls: type, given: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The start values of a params dataclass's fields: the core's defaults, or the profile's ``given``."""
    mine = {k: tuple(v) if isinstance(v, list) else v for k, v in given.get(cls.__name__, {}).items()}
    return {**field_defaults(cls), **mine}


def _start_value(model: str, vname: str, kind: type, value: Any) -> Any:
    """A per-variable start value of :data:`START_VARIABLES` as the variable's type (no silent conversion:
    1.5 is no Integer, "true" no Boolean)."""
    ok = (isinstance(value, bool) if kind is bool else
          isinstance(value, int) and not isinstance(value, bool) if kind is int else
          isinstance(value, (int, float)) and not isinstance(value, bool) if kind is float else
          isinstance(value, str))
    if not ok:
        what = {bool: "a Boolean", int: "an Integer", float: "a Real", str: "a String"}[kind]
        raise FmuError(f"{model}: start value {vname} = {value!r} in {START_VALUES_FILE} is not {what}")
    return kind(value)


def field_defaults(cls: type) -> dict[str, Any]:
    """The core's defaults of a params dataclass, by field name."""
    out = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            out[f.name] = f.default_factory()  # type: ignore[misc]
    return out
