"""What every command that flies or analyses a scenario shares: ``--profile`` and the overrides of a
scenario's seed, delay, duration, noise and wind (with the record of which values they set)."""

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


OVERRIDDEN = {"seed": (("wind", "seed"), ("sensors", "seed")), "delay": (("timing", "delay"),),
              "duration": (("timing", "duration"),), "no_noise": (("sensors", "enabled"),),
              "no_wind": (("wind", "w20"), ("wind", "gust_amplitude"))}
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
                    duration: float | None = None, no_noise: bool = False, no_wind: bool = False) -> Scenario:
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
    return sc
