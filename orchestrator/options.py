"""What every command that flies or analyses a scenario shares: ``--profile`` and the overrides of a
scenario's seed, delay, duration, noise, wind and aerodynamic force (with the record of which values
they set)."""

from __future__ import annotations

import argparse
from dataclasses import replace
from typing import Any

from tedhr_fmu.profiles import DEFAULT_PROFILE
from tedhr_fmu.profiles import builtin_names as profile_names
from tedhr_fmu.scenarios import Scenario


def add_profile_argument(p: argparse.ArgumentParser) -> None:
    """``--profile NAME|FILE``, the same on every command that builds a vehicle."""
    p.add_argument("--profile", default=None, metavar="NAME|FILE",
                   help=f"vehicle and gains: a built-in profile ({', '.join(profile_names())}) or a TOML file "
                        f"(default {DEFAULT_PROFILE})")


def add_aerodynamics_argument(p: argparse.ArgumentParser) -> None:
    """``--aerodynamics on|off``: the airframe's aerodynamic force, whatever the scenario says (the built-in
    A, ideal and C have none, the paper's reading; ``on`` flies them with the drag of the vehicle's own
    motion, docs/design.md §3.6)."""
    p.add_argument("--aerodynamics", default=None, choices=("on", "off"),
                   help="aerodynamic force on the airframe (default: the scenario's; A, ideal and C: off, "
                        "B: on); 'on' in A adds the drag of the vehicle's own motion")


OVERRIDDEN = {"seed": (("wind", "seed"), ("sensors", "seed")), "delay": (("timing", "delay"),),
              "duration": (("timing", "duration"),), "no_noise": (("sensors", "enabled"),),
              "no_wind": (("wind", "w20"), ("wind", "gust_amplitude")),
              "aerodynamics": (("vehicle", "aerodynamic_force"),)}
"""The scenario values each option of :func:`apply_overrides` sets (for run.json's sources)."""


def override_sources(sources: dict[str, dict[str, str]], overrides: dict[str, Any]) -> dict[str, dict[str, str]]:
    """``sources`` (:func:`~tedhr_fmu.orchestrator.scenarios.scenario_sources`) with the values that
    ``overrides`` set named after the option, e.g. ``"option --seed"``."""
    out = {section: dict(keys) for section, keys in sources.items()}
    for option, value in overrides.items():
        if value is not None and value is not False:
            for section, key in OVERRIDDEN[option]:
                out[section][key] = f"option --{option.replace('_', '-')}"
    return out


def apply_overrides(sc: Scenario, seed: int | None = None, delay: float | None = None,
                    duration: float | None = None, no_noise: bool = False, no_wind: bool = False,
                    aerodynamics: str | None = None) -> Scenario:
    """``sc`` with the options of a command applied (``aerodynamics``: "on", "off" or None, the scenario's)."""
    if seed is not None:
        sc = sc.with_seed(seed)
    timing = sc.timing
    if delay is not None:
        timing = timing.replace(delay=delay)
    if duration is not None:
        timing = timing.replace(duration=duration)
    sc = replace(sc, timing=timing)
    if no_noise:
        sc = replace(sc, sensors=sc.sensors.replace(enabled=False))
    if no_wind:
        sc = replace(sc, wind=sc.wind.replace(w20=0.0, gust_amplitude=(0.0, 0.0, 0.0)))
    if aerodynamics is not None:
        sc = replace(sc, vehicle=sc.vehicle.replace(aerodynamic_force=(aerodynamics == "on")))
    return sc
