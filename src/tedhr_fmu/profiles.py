"""Profiles: a named vehicle and its controller gains, as one TOML file.

A profile bundles what describes *the vehicle and its tuning* (a scenario describes *the
experiment*: reference, wind, sensing, timing). Its file has up to three sections whose keys
are the fields of the parameter classes of :mod:`tedhr_fmu.params`, and holds only what it
changes::

    description = "Hexa-X layout, opposite spins"
    extends = "legacy-design"   # optional: the profile it changes (default: the default profile)
    [vehicle]                 # VehicleParams
    rotor1_spin = 1
    [fc]                      # FCGains
    q_att = 358.1
    [hc]                      # HCGains (rate_feedforward is the controller's choice: hc or hcplus)
    k_att = 760.8

The parameter classes' defaults *are* the default profile (``paper``, the vehicle and gains
calibrated to the paper's table): a profile without ``extends`` changes only the keys it names on
top of them; with ``extends`` (a built-in name, or a path relative to the file) on top of that
profile, which may extend another. ``legacy-design`` is such a profile, every value written out.

Built-in profiles are the files in this package's ``profiles/`` folder, by name
(:func:`builtin_names`); any other argument is read as a path. Layering, from weakest to
strongest: the defaults of :mod:`tedhr_fmu.params`, the profiles of the ``extends`` chain, the
profile, a scenario file's own ``[vehicle]``/``[fc]``/``[hc]`` keys, command-line options.
:attr:`Profile.origin` says which profile set each key. Every error (unknown name, bad TOML,
unknown section or key, a value out of its bounds, an ``extends`` cycle) raises
:class:`ProfileError` with a message that names the profile, the section and the key.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from .params import FCGains, HCGains, ParameterError, VehicleParams
from .tomlfiles import read_table

PROFILE_DIR = Path(__file__).with_name("profiles")
DEFAULT_PROFILE = "paper"
"""The profile a command uses without ``--profile``: its file sets nothing, the parameter classes'
defaults are its values."""

DEFAULT_SOURCE = "default"
"""The origin (:attr:`Profile.origin`) of a value no profile sets: the parameter classes' default."""

MAX_EXTENDS = 16
"""Longest ``extends`` chain: deeper is a mistake, not a design."""

SECTIONS = {"vehicle": VehicleParams, "fc": FCGains, "hc": HCGains}


class ProfileError(ValueError):
    """A profile cannot be loaded; the message names the profile and what is wrong."""


@dataclass(frozen=True)
class Profile:
    """A validated profile; ``vehicle``, ``fc`` and ``hc`` hold only the keys it and the profiles it
    extends set (the rest are the parameter classes' defaults); ``origin`` names, for each of those
    keys as ``"section.key"``, the profile that set it."""

    name: str
    description: str = ""
    vehicle: dict[str, Any] = field(default_factory=dict)
    fc: dict[str, Any] = field(default_factory=dict)
    hc: dict[str, Any] = field(default_factory=dict)
    source: str = ""
    extends: tuple[str, ...] = ()
    origin: dict[str, str] = field(default_factory=dict)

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

    def sources(self) -> dict[str, dict[str, str]]:
        """Where each value of each section comes from: ``"profile NAME"`` or :data:`DEFAULT_SOURCE`."""
        out: dict[str, dict[str, str]] = {}
        for key, kind in SECTIONS.items():
            names = [f.name for f in fields(kind) if not (key == "hc" and f.name == "rate_feedforward")]
            out[key] = {n: (f"profile {self.origin[f'{key}.{n}']}" if f"{key}.{n}" in self.origin
                            else DEFAULT_SOURCE) for n in names}
        return out


def builtin_names() -> list[str]:
    return sorted(p.stem for p in PROFILE_DIR.glob("*.toml"))


def profile_from_dict(data: dict[str, Any], name: str, source: str = "", _chain: tuple[str, ...] = ()) -> Profile:
    """A profile from the parsed TOML, on top of the profile it ``extends`` (default: the parameter
    classes' defaults); refuses unknown sections and keys, out-of-bounds values and ``extends`` cycles."""
    where = f"profile {name!r}" + (f" ({source})" if source else "")
    data = dict(data)
    description = data.pop("description", "")
    if not isinstance(description, str):
        raise ProfileError(f"{where}: description must be a string")
    base = _base_profile(data.pop("extends", None), where, source, (*_chain, source or name))
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise ProfileError(f"{where}: unknown section(s) {unknown}; a profile has description, extends, [vehicle], "
                           f"[fc] and [hc] (the experiment's settings belong in a scenario file)")
    parts: dict[str, dict[str, Any]] = {}
    origin = dict(base.origin) if base is not None else {}
    for key, kind in SECTIONS.items():
        section = data.get(key, {})
        if not isinstance(section, dict):
            raise ProfileError(f"{where}: [{key}] must be a table of {kind.__name__} parameters")
        if key == "hc" and "rate_feedforward" in section:
            raise ProfileError(f"{where}: [hc] rate_feedforward is chosen by the controller (hc or hcplus), "
                               "not by a profile; remove it")
        merged = {**(getattr(base, key) if base is not None else {}), **section}
        try:
            kind.from_dict(merged)
        except ParameterError as exc:
            raise ProfileError(f"{where}: [{key}] {exc}") from None
        except TypeError as exc:  # a wrong type that the dataclass constructor itself refuses
            raise ProfileError(f"{where}: [{key}] {exc}") from None
        parts[key] = merged
        origin.update({f"{key}.{k}": name for k in section})
    extends = ((base.name, *base.extends) if base is not None else ())
    return Profile(name, description, parts["vehicle"], parts["fc"], parts["hc"], source, extends, origin)


def _base_profile(extends: Any, where: str, source: str, chain: tuple[str, ...]) -> Profile | None:
    """The profile named by ``extends`` (a built-in, or a path relative to the extending file's folder)."""
    if extends is None:
        return None
    if not isinstance(extends, str) or not extends:
        raise ProfileError(f"{where}: extends = {extends!r} must name a profile (a built-in name or a file)")
    if len(chain) > MAX_EXTENDS:
        raise ProfileError(f"{where}: the extends chain is longer than {MAX_EXTENDS} profiles")
    path = _profile_path(extends, Path(source).parent if source else Path.cwd())
    if path is None:
        raise ProfileError(f"{where}: extends {extends!r}, which is not a built-in ({', '.join(builtin_names())}) "
                           "and no such file")
    if str(path) in chain:
        raise ProfileError(f"{where}: extends {extends!r}, which extends it again (a cycle: "
                           + " -> ".join(chain + (str(path),)) + ")")
    return profile_from_dict(read_table(path, "profile", ProfileError), path.stem, str(path), chain)


def _profile_path(name_or_path: str, folder: Path) -> Path | None:
    """A built-in profile's file by name, else the file at that path (relative to ``folder``)."""
    path = PROFILE_DIR / f"{name_or_path}.toml"
    if "/" not in name_or_path and path.is_file():
        return path
    path = Path(name_or_path)
    path = path if path.is_absolute() else folder / path
    # anything there is read (read_table names a device or a folder as such, not as "no such file")
    return path if path.exists() else None


def load_profile(name_or_path: str | None = None) -> Profile:
    """A built-in profile by name (:func:`builtin_names`), or a TOML file by path; None: the default."""
    name_or_path = DEFAULT_PROFILE if name_or_path is None else name_or_path
    path = _profile_path(name_or_path, Path.cwd())
    if path is None:
        raise ProfileError(f"unknown profile {name_or_path!r}: not a built-in ({', '.join(builtin_names())}) "
                           "and no such file")
    return profile_from_dict(read_table(path, "profile", ProfileError), path.stem, str(path))


__all__ = ["Profile", "ProfileError", "load_profile", "profile_from_dict", "builtin_names", "DEFAULT_PROFILE",
           "PROFILE_DIR", "SECTIONS", "DEFAULT_SOURCE"]
