"""Controllers of the paper: FC (flatness-based), HC (hierarchical) and HC+ (HC with rate feed-forward)."""

from __future__ import annotations

from ..params import FCGains, HCGains, VehicleParams
from .base import Controller
from .fc import FlatnessController
from .hc import HierarchicalController

NAMES = ("fc", "hc", "hcplus")


def make_controller(name: str, vehicle: VehicleParams | None = None, gains=None, rate: float = 100.0) -> Controller:
    """Controller by name: 'fc', 'hc' or 'hcplus'."""
    if name == "fc":
        return FlatnessController(vehicle, gains or FCGains(), rate)
    if name in ("hc", "hcplus"):
        g = gains or HCGains()
        return HierarchicalController(vehicle, g.replace(rate_feedforward=(name == "hcplus")), rate)
    raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(NAMES)}")


__all__ = ["Controller", "FlatnessController", "HierarchicalController", "make_controller", "NAMES"]
