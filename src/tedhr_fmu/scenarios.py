"""Scenarios as plain data (docs/design.md §6): reference, wind, sensing, timing, vehicle, gains.

A scenario is built from a nested dict whose sections override the defaults of
:mod:`tedhr_fmu.params`; only what differs from the defaults needs to be written. The
built-in scenarios are the TOML files in ``orchestrator/scenarios/`` (one source). Unknown
sections or keys are refused with a message that names them; every value is type-checked and
bounded by :data:`tedhr_fmu.params.BOUNDS` (a string for a number, ``"false"`` for a boolean or
``true`` for a mass are refused, naming the key, the type given and the allowed values).
Every section is a parameter dataclass, so :meth:`Scenario.to_dict` (and with it a campaign's
fingerprint) covers a new section without a list to keep.
A :class:`~tedhr_fmu.profiles.Profile` given to :meth:`Scenario.from_dict`
replaces the defaults of ``[vehicle]``, ``[fc]`` and ``[hc]``; the scenario's own keys still win.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, asdict, dataclass, field, fields, replace
from typing import Any

from .params import (SEED_MAX, FCGains, HCGains, KpiParams, ParameterError, SensorParams, TimingParams,
                     VehicleParams, WindParams, _kind, _Params)
from .references import SCHEDULES, Reference, make_reference


@dataclass(frozen=True)
class ReferenceSpec(_Params):
    """Take-off + circle position reference and an attitude schedule name."""

    attitude: str = "steps"      # 'steps' (A, B), 'ramps' (C), 'level' (hover)
    radius: float = 2.0          # [m]
    height: float = 1.0          # [m]
    period: float = 10.0         # [s]
    t_takeoff: float = 5.0       # [s]

    def __post_init__(self) -> None:
        if self.attitude not in SCHEDULES:
            raise ParameterError(f"reference.attitude = {self.attitude!r}; allowed {sorted(SCHEDULES)}")
        a = 4 * math.pi ** 2 * self.radius / self.period ** 2  # centripetal acceleration of the circle
        if a > CIRCLE_ACCELERATION_MAX:
            raise ParameterError(
                f"radius = {self.radius!r} m at period = {self.period!r} s needs {a:.3g} m/s^2 of centripetal "
                f"acceleration; allowed at most {CIRCLE_ACCELERATION_MAX} m/s^2 (4 pi^2 r / T^2 <= g: more asks "
                "more lateral force than the weight); enlarge the period or shrink the radius")

    def build(self) -> Reference:
        return make_reference(self.attitude, self.radius, self.height, self.period, self.t_takeoff)


@dataclass(frozen=True)
class InitialState(_Params):
    """Start state (docs/design.md §6: parked at the origin, level, at rest)."""

    p: tuple[float, ...] = (0.0, 0.0, 0.0)            # [m], world ENU
    v: tuple[float, ...] = (0.0, 0.0, 0.0)            # [m/s]
    q: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)       # [eta, eps1, eps2, eps3]
    omega: tuple[float, ...] = (0.0, 0.0, 0.0)        # [rad/s], body

    def __post_init__(self) -> None:
        if sum(x * x for x in self.q) == 0:
            raise ParameterError("q is the zero quaternion; give a unit quaternion [eta, eps1, eps2, eps3]")

    def state(self):
        from .dynamics import initial_state
        return initial_state(self.p, self.v, self.q, self.omega)


CIRCLE_ACCELERATION_MAX = 9.81
"""Largest centripetal acceleration 4 pi^2 r / T^2 of the reference circle [m/s^2]."""


@dataclass(frozen=True)
class Scenario:
    name: str = "custom"
    description: str = ""
    reference: ReferenceSpec = field(default_factory=ReferenceSpec)
    initial: InitialState = field(default_factory=InitialState)
    wind: WindParams = field(default_factory=WindParams)
    sensors: SensorParams = field(default_factory=SensorParams)
    timing: TimingParams = field(default_factory=TimingParams)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    kpi: KpiParams = field(default_factory=KpiParams)
    fc: FCGains = field(default_factory=FCGains)   # gains of the FC (a profile's or a scenario file's)
    hc: HCGains = field(default_factory=HCGains)   # gains of HC and HC+ (rate_feedforward: the controller's)

    def gains(self, controller: str) -> FCGains | HCGains:
        """The gains this scenario flies ``controller`` ('fc', 'hc', 'hcplus') with."""
        return self.fc if controller == "fc" else self.hc.replace(rate_feedforward=(controller == "hcplus"))

    @classmethod
    def from_dict(cls, data: dict[str, Any], name: str | None = None, profile=None) -> "Scenario":
        """``profile`` (a :class:`~tedhr_fmu.profiles.Profile`): its sections under the file's."""
        data = dict(data)
        base = profile.sections() if profile is not None else {}
        top = {"name": data.pop("name", name or "custom"), "description": data.pop("description", "")}
        for key, value in top.items():
            if not isinstance(value, str):
                raise ParameterError(f"{key} = {value!r} is {_kind(value)}; allowed a string")
        unknown = sorted(set(data) - set(_SECTIONS))
        if unknown:
            raise ParameterError(f"unknown scenario section(s) {unknown}; known: {sorted(_SECTIONS)}")
        parts = {}
        for key, kind in _SECTIONS.items():
            section = data.get(key, {})
            if not isinstance(section, dict):
                raise ParameterError(f"scenario section [{key}] must be a table of parameters")
            section = {**base.get(key, {}), **section}
            try:
                parts[key] = kind.from_dict(section)
            except ParameterError as exc:
                raise ParameterError(f"[{key}] {exc}") from None
        return cls(**top, **parts)

    def to_dict(self) -> dict[str, Any]:
        """Every field of every section as plain data (vectors as lists): what a results folder
        records and a campaign fingerprints; a new section or field is in it without more code."""
        return _plain(asdict(self))

    def with_seed(self, seed: int) -> "Scenario":
        """The same scenario with noise and turbulence seeds derived from one integer."""
        m = SEED_MAX + 1
        return replace(self, wind=self.wind.replace(seed=(2 * seed) % m),
                       sensors=self.sensors.replace(seed=(2 * seed + 1) % m))


_SECTIONS = {f.name: f.default_factory for f in fields(Scenario) if f.default_factory is not MISSING}
"""The sections of a scenario file and their classes: every parameter-class field of Scenario."""


def value_sources(data: dict[str, Any], name: str, profile=None) -> dict[str, dict[str, str]]:
    """Where each value of ``Scenario.from_dict(data, name, profile)`` comes from, by section and field:
    ``"scenario NAME"`` (the file sets it), ``"profile NAME"`` (:meth:`~tedhr_fmu.profiles.Profile.sources`)
    or ``"default"`` (the parameter class's default); HC's ``rate_feedforward`` is the controller's."""
    by_profile = profile.sources() if profile is not None else {}
    out: dict[str, dict[str, str]] = {}
    for key, kind in _SECTIONS.items():
        own = data.get(key) if isinstance(data.get(key), dict) else {}
        out[key] = {f.name: (f"scenario {name}" if f.name in own else by_profile.get(key, {}).get(f.name, "default"))
                    for f in fields(kind)}
    out["hc"]["rate_feedforward"] = "controller (hc or hcplus)"
    return out


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x
