"""HIL sessions against another local user (issue 24): between two lockstep runs the simulator may
pause longer than the endpoint's idle time; a PARAM_SET from another port must not make the next run
fly another controller unnoticed, and a stray datagram must not cost the simulator its next state.

Real UDP: a `--mode hil` bridge in a thread, the project's HIL client (HilController), and an
"attacker" socket on another local port. The endpoint's idle time is shortened (link.PEER_IDLE) so
that the pause is short; the pause only needs to be at least that long."""

from __future__ import annotations

import os
import socket
import sys
import time

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from test_bridge_helpers import BridgeThread, Gcs, M, free_port  # noqa: E402

from tedhr_fmu.controllers import make_controller  # noqa: E402
from tedhr_fmu.loop import simulate  # noqa: E402
from tedhr_fmu.mavlink_bridge import link as link_module  # noqa: E402
from tedhr_fmu.orchestrator.host.hil_client import HilController, HilMismatch  # noqa: E402
from tedhr_fmu.orchestrator.host.wire import PARAM_TYPE_INT32, encode_value  # noqa: E402
from tedhr_fmu.params import TimingParams  # noqa: E402
from tedhr_fmu.references import make_reference  # noqa: E402

IDLE = 0.3


@pytest.fixture
def hil(monkeypatch):
    monkeypatch.setattr(link_module, "PEER_IDLE", IDLE)
    port, gcs_port = free_port(), free_port()
    bt = BridgeThread(mode="hil", endpoints=(f"udpin:127.0.0.1:{port}", f"udpout:127.0.0.1:{gcs_port}")).__enter__()
    client = HilController(f"udpout:127.0.0.1:{port}", "hc", "steps", timeout=5.0)
    try:
        yield bt, client, port, gcs_port
    finally:
        client.close()
        bt.__exit__(None, None, None)


def _run(client) -> np.ndarray:
    return simulate(client, make_reference("steps"), timing=TimingParams(duration=0.5)).series["u"]


def _until(cond, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "the bridge did not get there"
        time.sleep(0.01)


def _attacker_param_set(bt, port: int, name: str, value: int) -> None:
    """Another local port sets ``name``, until the bridge has it (plain UDP lets it through the idle slot)."""
    a = Gcs(0, url=f"udpout:127.0.0.1:{port}", sysid=200)
    try:
        def sent_and_taken():
            a.mav.param_set_send(1, 1, name.encode(), encode_value(value, PARAM_TYPE_INT32), PARAM_TYPE_INT32)
            return bt.bridge.params[name] == value
        _until(sent_and_taken)
    finally:
        a.close()


def test_param_set_from_another_port_between_runs_is_caught(hil):
    """Before: the next run silently flew FC and was reported as HC. Now the client checks the bridge's
    controller before each run and refuses to fly it under the wrong name."""
    bt, client, port, _ = hil
    u_hc = _run(client)
    time.sleep(IDLE * 1.5)                        # the simulator pauses longer than the idle time
    _attacker_param_set(bt, port, "TEDHR_CTRL", 0)  # FC, through the idle endpoint (plain UDP cannot stop it)
    assert bt.bridge.params.controller() == "fc"
    with pytest.raises(HilMismatch, match="TEDHR_CTRL is 0"):
        _run(client)                              # the client says so instead of flying FC as HC
    ref = simulate(make_controller("hc"), make_reference("steps"), timing=TimingParams(duration=0.5)).series["u"]
    assert np.abs(u_hc - ref).max() < 0.05        # the first run was HC's (float32 wire)


def test_controller_parameters_from_another_link_are_refused_while_attached(hil):
    bt, client, port, gcs_port = hil
    _run(client)                                  # attached
    g = Gcs(gcs_port)
    try:
        assert g.wait_heartbeat() is not None
        g.mav.param_set_send(1, 1, b"TEDHR_CTRL", encode_value(0, PARAM_TYPE_INT32), PARAM_TYPE_INT32)
        pv = g.recv("PARAM_VALUE", 3, lambda m: m.param_id.rstrip("\x00") == "TEDHR_CTRL")
        assert pv is not None and bt.bridge.params.controller() == "hc"
        assert any("refused: a HIL client is attached" in t for t in g.texts) or \
            g.recv("STATUSTEXT", 2, lambda m: "HIL client is attached" in m.text) is not None
        # a parameter that does not change what the run flies is still taken (the GCS's own business)
        g.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 2.0, M.MAV_PARAM_TYPE_REAL32)
        pv = g.recv("PARAM_VALUE", 3, lambda m: m.param_id.rstrip("\x00") == "MIS_TAKEOFF_ALT")
        assert pv is not None and pv.param_value == 2.0 and bt.bridge.params["MIS_TAKEOFF_ALT"] == 2.0
    finally:
        g.close()
    assert np.isfinite(_run(client)).all()        # the client's next run is unaffected


def test_a_stray_datagram_in_the_pause_does_not_cost_the_next_state(hil):
    """Before: any datagram from another port during the pause took the endpoint's peer slot, the bridge
    answered the stray source, and the client's next state timed out (HilTimeout)."""
    bt, client, port, _ = hil
    u1 = _run(client)
    time.sleep(IDLE * 1.5)
    link = bt.bridge.links[0]
    simulator = link.peer
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(b"\xfd garbage that is no MAVLink frame", ("127.0.0.1", port))   # never takes the slot
        _until(lambda: link.foreign >= 1)
        assert link.peer == simulator
    a = Gcs(0, url=f"udpout:127.0.0.1:{port}", sysid=200)
    try:
        def taken():
            a.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # a valid frame: takes it
            return link.peer != simulator
        _until(taken)
    finally:
        a.close()
    u2 = _run(client)  # the client's state takes its place back at once
    assert np.array_equal(u1, u2)
    assert bt.bridge.links[0].foreign >= 1
