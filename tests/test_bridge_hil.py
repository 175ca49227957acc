"""HIL lockstep: the core loop driven through a --mode hil bridge over UDP matches the in-process loop.

Measured (float32 on the wire; HC, scenario A with delay and noise, 10 s): max |dp| ~ 1e-8 m,
max |d euler| ~ 2e-8 rad, max |du| ~ 1e-3 Hz^2 (1e-7 relative). Stated tolerances: 1e-6 m,
1e-6 rad, 0.05 Hz^2; KPIs e_p to 1e-6 m, e_a to 1e-4 deg.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from test_bridge_helpers import BridgeThread  # noqa: E402

from tedhr_fmu.mavlink_bridge.hil_client import HilController  # noqa: E402
from tedhr_fmu.controllers import make_controller  # noqa: E402
from tedhr_fmu.loop import simulate  # noqa: E402
from tedhr_fmu.params import TimingParams  # noqa: E402
from tedhr_fmu.references import make_reference  # noqa: E402

pytestmark = pytest.mark.timeout(120)
TOL_P, TOL_E, TOL_U = 1e-6, 1e-6, 0.05


@pytest.fixture(scope="module")
def hil_bridge():
    with _hil() as bt:
        yield bt


def _hil():
    from test_bridge_helpers import free_port
    port = free_port()
    bt = BridgeThread(mode="hil", endpoints=(f"udpin:127.0.0.1:{port}",))
    bt.port = port
    return bt


@pytest.mark.parametrize("name,scenario", [("hc", "steps"), ("fc", "ramps"), ("hcplus", "ramps")])
def test_hil_lockstep_matches_in_process(hil_bridge, name, scenario):
    ctrl = HilController(f"udpout:127.0.0.1:{hil_bridge.port}", name, scenario, timeout=5.0)
    try:
        timing = TimingParams(duration=8.0 if name == "hc" else 4.0)
        ref = make_reference(scenario)
        r_hil = simulate(ctrl, ref, timing=timing)
        r_in = simulate(make_controller(name), ref, timing=timing)
        assert ctrl.round_trips == len(r_in.series["t"])
        assert hil_bridge.bridge.controller.name == name
        for key, tol in (("p", TOL_P), ("euler", TOL_E), ("u", TOL_U)):
            err = np.abs(r_hil.series[key] - r_in.series[key]).max()
            assert err < tol, (key, err)
        assert r_hil.kpis.e_p == pytest.approx(r_in.kpis.e_p, abs=1e-6)  # m
        assert r_hil.kpis.e_a == pytest.approx(r_in.kpis.e_a, abs=1e-4)  # deg (float32 quaternions)
        # a second run on the same bridge: time goes back to 0, the bridge resets its controller
        r2 = simulate(ctrl, ref, timing=timing.replace(duration=1.0))
        assert np.abs(r2.series["p"] - r_in.series["p"][:100]).max() < TOL_P
    finally:
        ctrl.close()


def test_hil_reference_mismatch_is_detected(hil_bridge):
    ctrl = HilController(f"udpout:127.0.0.1:{hil_bridge.port}", "hc", "steps", timeout=5.0)
    try:
        with pytest.raises(ValueError, match="reference mismatch"):
            simulate(ctrl, make_reference("ramps"), timing=TimingParams(duration=15.0))
    finally:
        ctrl.close()


def test_hil_actuator_encoding_is_lossless(hil_bridge):
    """controls[i] + controls[6 + i] reconstructs u / u_max beyond float32 precision."""
    b = hil_bridge.bridge
    u = np.array([4011.123456789, 0.0, -12.5, 6972.25, 9000.0, 1e-3])
    c = u / b.u_max
    hi = c.astype(np.float32)
    lo = (c - hi.astype(np.float64)).astype(np.float32)
    back = (hi.astype(np.float64) + lo.astype(np.float64)) * b.u_max
    assert np.abs(back - u).max() < 1e-9
    assert np.abs(hi.astype(np.float64) * b.u_max - u).max() > 1e-5  # float32 alone would not do


def test_orchestrator_with_hil_bridge_in_place_of_controller_fmu(hil_bridge):
    """`tedhr run --hil-bridge URL`: the FMU master with the bridge's controller over MAVLink
    matches the master with the controller FMU (tolerances of this file: float32 on the wire)."""
    from tedhr_fmu.orchestrator.run import apply_overrides, fly
    from tedhr_fmu.orchestrator.scenarios import load_scenario
    sc = apply_overrides(load_scenario("A"), seed=4, duration=6.0)
    r_fmu = fly("hc", sc, "fmu")
    r_hil = fly("hc", sc, "fmu", hil=f"udpout:127.0.0.1:{hil_bridge.port}")
    for key, tol in (("p", TOL_P), ("euler", TOL_E), ("u", TOL_U)):
        err = np.abs(r_hil.series[key] - r_fmu.series[key]).max()
        assert err < tol, (key, err)
    assert r_hil.kpis.e_p == pytest.approx(r_fmu.kpis.e_p, abs=1e-6)
