"""Scenarios as plain data (DESIGN.md section 6): reference, wind, sensing, timing, vehicle, gains.

A scenario is built from a nested dict whose sections override the defaults of
:mod:`tedhr_fmu.params`; only what differs from the defaults needs to be written. The
built-in scenarios are the TOML files in ``orchestrator/scenarios/`` (one source). Unknown sections or keys are refused with a
message that names them. A :class:`~tedhr_fmu.profiles.Profile` given to :meth:`Scenario.from_dict`
replaces the defaults of ``[vehicle]``, ``[fc]`` and ``[hc]``; the scenario's own keys still win.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

from .params import (SEED_MAX, FCGains, HCGains, KpiParams, ParameterError, SensorParams, TimingParams,
                     VehicleParams, WindParams)
from .references import SCHEDULES, Reference, make_reference


@dataclass(frozen=True)
class ReferenceSpec:
    """Take-off + circle position reference and an attitude schedule name."""

    attitude: str = "steps"      # 'steps' (A, B), 'ramps' (C), 'level' (hover)
    radius: float = 2.0          # [m]
    height: float = 1.0          # [m]
    period: float = 10.0         # [s]
    t_takeoff: float = 5.0       # [s]

    def __post_init__(self) -> None:
        if self.attitude not in SCHEDULES:
            raise ParameterError(f"reference.attitude = {self.attitude!r}; allowed {sorted(SCHEDULES)}")

    def build(self) -> Reference:
        return make_reference(self.attitude, self.radius, self.height, self.period, self.t_takeoff)


@dataclass(frozen=True)
class InitialState:
    """Start state (DESIGN.md section 6: parked at the origin, level, at rest)."""

    p: tuple[float, ...] = (0.0, 0.0, 0.0)            # [m], world ENU
    v: tuple[float, ...] = (0.0, 0.0, 0.0)            # [m/s]
    q: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0)       # [eta, eps1, eps2, eps3]
    omega: tuple[float, ...] = (0.0, 0.0, 0.0)        # [rad/s], body

    def __post_init__(self) -> None:
        for name, n in (("p", 3), ("v", 3), ("q", 4), ("omega", 3)):
            object.__setattr__(self, name, _vector(f"initial.{name}", getattr(self, name), n))

    def state(self):
        from .dynamics import initial_state
        return initial_state(self.p, self.v, self.q, self.omega)


def _vector(name: str, value: Any, n: int) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} = {value!r}; allowed {n} numbers") from None
    if len(vals) != n or not all(math.isfinite(x) for x in vals):
        raise ParameterError(f"{name} = {list(vals)}; allowed {n} finite numbers")
    if n == 4 and sum(x * x for x in vals) == 0:
        raise ParameterError(f"{name} is the zero quaternion; give a unit quaternion [eta, eps1, eps2, eps3]")
    return vals


_SECTIONS = {"reference": ReferenceSpec, "initial": InitialState, "wind": WindParams, "sensors": SensorParams,
             "timing": TimingParams, "vehicle": VehicleParams, "kpi": KpiParams, "fc": FCGains, "hc": HCGains}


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
                parts[key] = _from_section(kind, section)
            except TypeError as exc:  # wrong keyword from a dataclass constructor
                raise ParameterError(f"[{key}]: {exc}") from None
            except ParameterError as exc:
                raise ParameterError(f"[{key}] {exc}") from None
        return cls(**top, **parts)

    def with_seed(self, seed: int) -> "Scenario":
        """The same scenario with noise and turbulence seeds derived from one integer."""
        m = SEED_MAX + 1
        return replace(self, wind=self.wind.replace(seed=(2 * seed) % m),
                       sensors=self.sensors.replace(seed=(2 * seed + 1) % m))


def _from_section(kind, section: dict[str, Any]):
    if kind in (ReferenceSpec, InitialState):
        names = set(kind.__dataclass_fields__)
        unknown = sorted(set(section) - names)
        if unknown:
            raise ParameterError(f"unknown parameter(s) {unknown}; known: {sorted(names)}")
        return kind(**section)
    return kind.from_dict(section)
