"""Scenarios as plain data (DESIGN.md section 6): reference, wind, sensing, timing, vehicle.

A scenario is built from a nested dict whose sections override the defaults of
:mod:`tedhr_fmu.params`; only what differs from the defaults needs to be written. The
built-in scenarios are the TOML files in ``orchestrator/scenarios/`` (one source). Unknown sections or keys are refused with a
message that names them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

from .params import KpiParams, ParameterError, SensorParams, TimingParams, VehicleParams, WindParams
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


_SECTIONS = {"reference": ReferenceSpec, "wind": WindParams, "sensors": SensorParams,
             "timing": TimingParams, "vehicle": VehicleParams, "kpi": KpiParams}


@dataclass(frozen=True)
class Scenario:
    name: str = "custom"
    description: str = ""
    reference: ReferenceSpec = field(default_factory=ReferenceSpec)
    wind: WindParams = field(default_factory=WindParams)
    sensors: SensorParams = field(default_factory=SensorParams)
    timing: TimingParams = field(default_factory=TimingParams)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    kpi: KpiParams = field(default_factory=KpiParams)

    @classmethod
    def from_dict(cls, data: dict[str, Any], name: str | None = None) -> "Scenario":
        data = dict(data)
        top = {"name": data.pop("name", name or "custom"), "description": data.pop("description", "")}
        unknown = sorted(set(data) - set(_SECTIONS))
        if unknown:
            raise ParameterError(f"unknown scenario section(s) {unknown}; known: {sorted(_SECTIONS)}")
        parts = {}
        for key, kind in _SECTIONS.items():
            section = data.get(key, {})
            if not isinstance(section, dict):
                raise ParameterError(f"scenario section [{key}] must be a table of parameters")
            try:
                parts[key] = _from_section(kind, section)
            except TypeError as exc:  # wrong keyword from a dataclass constructor
                raise ParameterError(f"[{key}]: {exc}") from None
            except ParameterError as exc:
                raise ParameterError(f"[{key}] {exc}") from None
        return cls(**top, **parts)

    def with_seed(self, seed: int) -> "Scenario":
        """The same scenario with noise and turbulence seeds derived from one integer."""
        return replace(self, wind=self.wind.replace(seed=(2 * seed) % 2 ** 63),
                       sensors=self.sensors.replace(seed=(2 * seed + 1) % 2 ** 63))


def _from_section(kind, section: dict[str, Any]):
    if kind is ReferenceSpec:
        names = set(ReferenceSpec.__dataclass_fields__)
        unknown = sorted(set(section) - names)
        if unknown:
            raise ParameterError(f"unknown reference parameter(s) {unknown}; known: {sorted(names)}")
        return ReferenceSpec(**section)
    return kind.from_dict(section)
