"""Profiles: a named vehicle and its controller gains, as one TOML file.

A profile bundles what describes *the vehicle and its tuning* (a scenario describes *the
experiment*: reference, wind, sensing, timing). Its file has up to three sections whose keys
are the fields of the parameter classes of :mod:`tedhr_fmu.params`, and holds only what differs
from their defaults::

    description = "Hexa-X layout, opposite spins"
    [vehicle]                 # VehicleParams
    rotor_azimuth_offset = 0.5235987755982988
    rotor1_spin = -1
    [fc]                      # FCGains
    q_att = 3581.0
    [hc]                      # HCGains (rate_feedforward is the controller's choice: hc or hcplus)
    k_att = 760.8

Built-in profiles are the files in this package's ``profiles/`` folder, by name
(:func:`builtin_names`); any other argument is read as a path. Layering, from weakest to
strongest: the defaults of :mod:`tedhr_fmu.params`, the profile, a scenario file's own
``[vehicle]``/``[fc]``/``[hc]`` keys, command-line options. Every error (unknown name, bad TOML,
unknown section or key, a value out of its bounds) raises :class:`ProfileError` with a message
that names the profile, the section and the key.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .params import FCGains, HCGains, ParameterError, VehicleParams
from .tomlfiles import read_table

PROFILE_DIR = Path(__file__).with_name("profiles")
DEFAULT_PROFILE = "paper"
"""The profile a command uses without ``--profile``."""

SECTIONS = {"vehicle": VehicleParams, "fc": FCGains, "hc": HCGains}


class ProfileError(ValueError):
    """A profile cannot be loaded; the message names the profile and what is wrong."""


@dataclass(frozen=True)
class Profile:
    """A validated profile; ``vehicle``, ``fc`` and ``hc`` hold only the keys the file sets."""

    name: str
    description: str = ""
    vehicle: dict[str, Any] = field(default_factory=dict)
    fc: dict[str, Any] = field(default_factory=dict)
    hc: dict[str, Any] = field(default_factory=dict)
    source: str = ""

    def vehicle_params(self, base: VehicleParams | None = None) -> VehicleParams:
        return (base or VehicleParams()).replace(**self.vehicle)

    def fc_gains(self, base: FCGains | None = None) -> FCGains:
        return (base or FCGains()).replace(**self.fc)

    def hc_gains(self, base: HCGains | None = None) -> HCGains:
        return (base or HCGains()).replace(**self.hc)

    def sections(self) -> dict[str, dict[str, Any]]:
        return {"vehicle": dict(self.vehicle), "fc": dict(self.fc), "hc": dict(self.hc)}

    def to_dict(self) -> dict[str, Any]:
        """Name, description and every value it resolves to (for run.json and a campaign's fingerprint)."""
        return {"name": self.name, "description": self.description, "vehicle": self.vehicle_params().to_dict(),
                "fc": self.fc_gains().to_dict(), "hc": {k: v for k, v in self.hc_gains().to_dict().items()
                                                        if k != "rate_feedforward"}}


def builtin_names() -> list[str]:
    return sorted(p.stem for p in PROFILE_DIR.glob("*.toml"))


def profile_from_dict(data: dict[str, Any], name: str, source: str = "") -> Profile:
    """A profile from the parsed TOML; refuses unknown sections and keys and out-of-bounds values."""
    where = f"profile {name!r}" + (f" ({source})" if source else "")
    data = dict(data)
    description = data.pop("description", "")
    if not isinstance(description, str):
        raise ProfileError(f"{where}: description must be a string")
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise ProfileError(f"{where}: unknown section(s) {unknown}; a profile has [vehicle], [fc] and [hc] "
                           f"(the experiment's settings belong in a scenario file)")
    parts: dict[str, dict[str, Any]] = {}
    for key, kind in SECTIONS.items():
        section = data.get(key, {})
        if not isinstance(section, dict):
            raise ProfileError(f"{where}: [{key}] must be a table of {kind.__name__} parameters")
        if key == "hc" and "rate_feedforward" in section:
            raise ProfileError(f"{where}: [hc] rate_feedforward is chosen by the controller (hc or hcplus), "
                               "not by a profile; remove it")
        try:
            kind.from_dict(section)
        except ParameterError as exc:
            raise ProfileError(f"{where}: [{key}] {exc}") from None
        except TypeError as exc:  # a wrong type that the dataclass constructor itself refuses
            raise ProfileError(f"{where}: [{key}] {exc}") from None
        parts[key] = dict(section)
    return Profile(name, description, parts["vehicle"], parts["fc"], parts["hc"], source)


def load_profile(name_or_path: str | None = None) -> Profile:
    """A built-in profile by name (:func:`builtin_names`), or a TOML file by path; None: the default."""
    name_or_path = DEFAULT_PROFILE if name_or_path is None else name_or_path
    path = PROFILE_DIR / f"{name_or_path}.toml"
    if not path.is_file():
        path = Path(name_or_path)
        if not path.is_file():
            raise ProfileError(f"unknown profile {name_or_path!r}: not a built-in ({', '.join(builtin_names())}) "
                               "and no such file")
    return profile_from_dict(read_table(path, "profile", ProfileError), path.stem, str(path))


__all__ = ["Profile", "ProfileError", "load_profile", "profile_from_dict", "builtin_names", "DEFAULT_PROFILE",
           "PROFILE_DIR", "SECTIONS"]
