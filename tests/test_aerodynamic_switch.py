"""The aerodynamic-force switch (issue 22, item 1): the paper's reading of scenarios A, ideal and C has
no aerodynamic force at all; ``--aerodynamics on`` (``vehicle.aerodynamic_force``) flies the other one.

Truths: the force law itself (off gives exactly zero whatever the wind), a second computation of the
same physics (the force on with both areas zero must fly bit for bit like the force off), the FMU
flight against the in-process flight, and what run.json says about where the value came from.
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tedhr_fmu.dynamics import aero_force, pack_constants
from tedhr_fmu.orchestrator.options import apply_overrides
from tedhr_fmu.orchestrator.run import fly
from tedhr_fmu.orchestrator.scenarios import load_scenario
from tedhr_fmu.params import VehicleParams

BIN = Path(sys.executable).parent / "tedhr"


def test_off_gives_no_force_whatever_the_wind():
    x = np.zeros(13)
    x[6], x[3:6] = 1.0, (1.0, -2.0, 0.5)
    wind = np.array([8.0, 3.0, -1.0])
    on = aero_force(x, wind, 1.225, pack_constants(VehicleParams()))
    off = aero_force(x, wind, 1.225, pack_constants(VehicleParams(aerodynamic_force=False)))
    assert np.linalg.norm(on) > 0.5 and np.all(off == 0.0)
    # the paper's law: rho A d_w with A = A_l for a wind in the body's xy plane (level body, no vertical part)
    x[5], wind[2] = 0.0, 0.0
    d_w = wind - x[3:6]
    np.testing.assert_allclose(aero_force(x, wind, 1.225, pack_constants(VehicleParams())),
                               1.225 * VehicleParams().area_lateral * d_w, rtol=1e-12)


@pytest.mark.parametrize("name, on", [("A", False), ("ideal", False), ("C", False), ("B", True), ("hover", True)])
def test_builtin_scenarios_read_the_paper(name, on):
    """The paper's unwindy scenarios have no aerodynamic force; B (wind) and hover (no paper scenario) do."""
    assert load_scenario(name).vehicle.aerodynamic_force is on


def test_option_switches_it_both_ways():
    sc = load_scenario("A")
    assert apply_overrides(sc, aerodynamics="on").vehicle.aerodynamic_force is True
    assert apply_overrides(load_scenario("B"), aerodynamics="off").vehicle.aerodynamic_force is False
    assert apply_overrides(sc).vehicle == sc.vehicle


def _short(sc, seconds=12.0):
    return replace(sc, timing=sc.timing.replace(duration=seconds))


@pytest.mark.parametrize("controller", ["fc", "hc"])
def test_force_off_flies_as_zero_areas(controller):
    """Off and on-with-zero-areas are two computations of 'no aerodynamic force': bit for bit the same
    flight; on with the paper's areas is another flight (the drag of its own motion), with f_aero > 0."""
    sc = _short(load_scenario("A").with_seed(1))
    off = fly(controller, sc, "core")
    zero = fly(controller, replace(sc, vehicle=sc.vehicle.replace(aerodynamic_force=True, area_lateral=0.0,
                                                                   area_upper=0.0)), "core")
    drag = fly(controller, apply_overrides(sc, aerodynamics="on"), "core")
    for key in ("p", "q", "u"):
        assert np.array_equal(off.series[key], zero.series[key]), key
    assert np.all(off.series["f_aero"] == 0.0)
    assert np.abs(drag.series["p"] - off.series["p"]).max() > 1e-4
    # flying the 1.26 m/s circle: a few tenths of a newton of drag
    late = drag.series["t"] > 8.0
    assert 0.1 < np.linalg.norm(drag.series["f_aero"][late], axis=1).mean() < 0.5


@pytest.mark.parametrize("aerodynamics", ["on", "off"])
def test_fmu_flight_equals_the_core_flight(aerodynamics):
    """The plant FMU's Boolean parameter carries the switch: the FMU flight is the in-process flight."""
    sc = _short(apply_overrides(load_scenario("A").with_seed(2), aerodynamics=aerodynamics), 6.0)
    core, fmu = fly("hc", sc, "core"), fly("hc", sc, "fmu")
    for key in ("p", "q", "u", "f_aero"):
        assert np.array_equal(core.series[key], fmu.series[key]), key
    assert bool(np.abs(fmu.series["f_aero"]).max() > 0) is (aerodynamics == "on")


def test_run_json_names_the_option(tmp_path):
    out = tmp_path / "r"
    res = subprocess.run([str(BIN), "run", "--backend", "core", "--config", "hc-A", "--duration", "1",
                          "--aerodynamics", "on", "--no-plots", "--quiet", "--out", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    run = json.loads((out / "run.json").read_text())
    assert run["scenarios"]["hc-A"]["vehicle"]["aerodynamic_force"] is True
    assert run["sources"]["hc-A"]["vehicle"]["aerodynamic_force"] == "option --aerodynamics"
    out2 = tmp_path / "r2"
    subprocess.run([str(BIN), "run", "--backend", "core", "--config", "hc-A", "--duration", "1", "--no-plots",
                    "--quiet", "--out", str(out2)], check=True, capture_output=True, timeout=300)
    run = json.loads((out2 / "run.json").read_text())
    assert run["scenarios"]["hc-A"]["vehicle"]["aerodynamic_force"] is False
    assert run["sources"]["hc-A"]["vehicle"]["aerodynamic_force"] == "scenario A"


def test_bad_option_value_is_refused():
    res = subprocess.run([str(BIN), "run", "--aerodynamics", "maybe"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "--aerodynamics" in res.stderr and "'on', 'off'" in res.stderr
