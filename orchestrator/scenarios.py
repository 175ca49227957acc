"""Scenario files: the built-in TOML files next to this module, or a user's own file.

A scenario file holds only what differs from the defaults of ``tedhr_fmu.params``, in
sections ``[reference]``, ``[wind]``, ``[sensors]``, ``[timing]``, ``[vehicle]``, ``[kpi]``, ``[fc]``, ``[hc]``
(see ``orchestrator/scenarios/B.toml`` for an example).
"""

from __future__ import annotations

from pathlib import Path

from tedhr_fmu.params import ParameterError
from tedhr_fmu.profiles import Profile
from tedhr_fmu.scenarios import Scenario, value_sources
from tedhr_fmu.tomlfiles import read_table

SCENARIO_DIR = Path(__file__).with_name("scenarios")


class ScenarioError(ValueError):
    """A scenario cannot be loaded; the message says which and why."""


def builtin_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str, profile: Profile | None = None) -> Scenario:
    """A built-in scenario by name (hover, A, B, C, ideal) or a TOML file by path, on the vehicle and
    gains of ``profile`` (:mod:`tedhr_fmu.profiles`; the scenario file's own keys win). Without a
    profile the parameter classes' defaults apply, which are the default profile's (``paper``)."""
    path, data = _read(name_or_path)
    try:
        return Scenario.from_dict(data, name=path.stem, profile=profile)
    except ParameterError as exc:
        raise ScenarioError(f"scenario file {path}: {exc}") from None


def scenario_sources(name_or_path: str, profile: Profile | None = None) -> dict[str, dict[str, str]]:
    """Where each value of ``load_scenario(name_or_path, profile)`` comes from
    (:func:`tedhr_fmu.scenarios.value_sources`): the scenario file, the profile, or the default."""
    path, data = _read(name_or_path)
    return value_sources(data, path.stem, profile)


def _read(name_or_path: str) -> tuple[Path, dict]:
    path = SCENARIO_DIR / f"{name_or_path}.toml"
    if not path.is_file():
        path = Path(name_or_path)
        if not path.exists():  # a device or a folder is named as such by read_table
            raise ScenarioError(f"unknown scenario {name_or_path!r}: not a built-in "
                                f"({', '.join(builtin_names())}) and no such file")
    return path, read_table(path, "scenario", ScenarioError)
