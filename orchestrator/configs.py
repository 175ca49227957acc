"""Configuration names: ``<controller>-<scenario>``, as in the paper's table (fc-A, hc-B, ...).

``fc-ideal`` is the paper's FC-ideal column (scenario ``ideal``). The scenario part may also
be a path to a TOML file.
"""

from __future__ import annotations

from dataclasses import dataclass

from tedhr_fmu.controllers import NAMES as CONTROLLERS

DEFAULT_RUN = ("fc-ideal", "fc-A", "hc-A")
PAPER_CONFIGS = ("fc-ideal", "fc-A", "hc-A", "fc-B", "hc-B")

# The paper's Table kpis (means over 500 runs); None where the paper reports "--" (diverged).
PAPER_TABLE = {
    "fc-ideal": {"e_p": 0.010, "e_a": 0.466, "u_n": 4011, "u_e": 0.722},
    "fc-A": {"e_p": 0.042, "e_a": 0.556, "u_n": 4007, "u_e": 2.052},
    "hc-A": {"e_p": 0.041, "e_a": 0.439, "u_n": 4012, "u_e": 0.118},
    "fc-B": None,
    "hc-B": {"e_p": 0.064, "e_a": 1.352, "u_n": 4012, "u_e": 0.120},
}


@dataclass(frozen=True)
class Config:
    name: str
    controller: str
    scenario: str


def parse_config(name: str) -> Config:
    controller, sep, scenario = name.partition("-")
    if not sep or controller not in CONTROLLERS or not scenario:
        raise ValueError(f"bad configuration {name!r}: write <controller>-<scenario> with controller in "
                         f"{', '.join(CONTROLLERS)} (e.g. fc-ideal, hc-A, hcplus-C)")
    return Config(name, controller, scenario)
