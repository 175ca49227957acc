"""HIL lockstep: the core loop driven through a --mode hil bridge over UDP matches the in-process loop.

Measured (float32 on the wire; HC, scenario A with delay and noise, 10 s): max |dp| ~ 1e-8 m,
max |d euler| ~ 2e-8 rad, max |du| ~ 1e-3 Hz^2 (1e-7 relative). Stated tolerances: 1e-6 m,
1e-6 rad, 0.05 Hz^2; KPIs e_p to 1e-6 m, e_a to 1e-4 deg.
"""

from __future__ import annotations

import json
import os
import socket
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from test_bridge_helpers import BridgeThread  # noqa: E402

from tedhr_fmu.orchestrator.host.hil_client import HilController  # noqa: E402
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


class OneByOne:
    """The HIL client behind its ``step`` only: the loop cannot hand it a step ahead."""

    def __init__(self, ctrl):
        self.ctrl, self.rate = ctrl, ctrl.rate

    def reset(self):
        self.ctrl.reset()

    def step(self, t, meas, ref):
        return self.ctrl.step(t, meas, ref)


@pytest.mark.parametrize("delay", [0.0, 0.012, 0.035])
def test_steps_handed_ahead_fly_the_step_by_step_flight(hil_bridge, delay):
    """The loop submits each step to the bridge as soon as its sample is known (t_k - t_f: up to 4
    steps ahead at 35 ms) and collects u at t_k: bit for bit the flight of one blocking step at a
    time, noise and reference included; a run that stops early (divergence, steps still out) leaves
    nothing behind for the next run. The distance rule only: at 35 ms HC tumbles onto the ground at
    1.67 s (the full divergence rule stops it there), and the comparison wants the whole 4 s."""
    from tedhr_fmu.params import KpiParams, SensorParams
    ctrl = HilController(f"udpout:127.0.0.1:{hil_bridge.port}", "hc", "steps", timeout=5.0)
    try:
        ref = make_reference("steps")
        distance_only = KpiParams(ground_height=-1000.0, diverge_attitude_deg=180.0)
        kw = dict(timing=TimingParams(duration=4.0, delay=delay), sensors=SensorParams(seed=2))
        ahead = simulate(ctrl, ref, **kw, kpi=distance_only)
        one = simulate(OneByOne(ctrl), ref, **kw, kpi=distance_only)
        assert ctrl.round_trips == len(ahead.series["t"]) + len(one.series["t"]) == 800
        assert ahead.kpis == one.kpis and np.array_equal(ahead.table().view(np.uint64), one.table().view(np.uint64))
        stopped = simulate(ctrl, ref, **kw, kpi=distance_only.replace(diverge_distance=0.003))
        assert stopped.kpis.diverged and len(stopped.series["t"]) < 400
        again = simulate(ctrl, ref, **kw, kpi=distance_only)
        assert again.kpis == ahead.kpis and np.array_equal(again.table().view(np.uint64), ahead.table().view(np.uint64))
    finally:
        ctrl.close()


def test_fmu_master_hands_the_hil_bridge_its_steps_ahead(hil_bridge):
    """`tedhr run --hil-bridge`'s path: the FMU master submits each step as its sample is known (the
    sensors and reference FMUs step at t_k then) and collects u at t_k: bit for bit the flight of one
    blocking step at a time."""
    from tedhr_fmu.orchestrator.host.system import FmuSystem
    from tedhr_fmu.orchestrator.run import apply_overrides
    from tedhr_fmu.orchestrator.scenarios import load_scenario
    sc = apply_overrides(load_scenario("A"), seed=4, duration=3.0, delay=0.025)
    url = f"udpout:127.0.0.1:{hil_bridge.port}"
    runs = []
    for wrap in (False, True):
        ctrl = HilController(url, "hc", sc.reference.attitude, vehicle=sc.vehicle, timeout=5.0)
        system = FmuSystem("hc", external=OneByOne(ctrl) if wrap else ctrl)
        try:
            assert system.control_side.pipelined is not wrap
            runs.append(system.fly(sc))
        finally:
            system.close()
            ctrl.close()
    a, b = runs
    assert a.kpis == b.kpis and len(a.series["t"]) == 300
    assert np.array_equal(a.table().view(np.uint64), b.table().view(np.uint64))


@pytest.fixture
def hc_steps(hil_bridge):
    """A HIL client of the bridge's HC on the steps scenario."""
    ctrl = HilController(f"udpout:127.0.0.1:{hil_bridge.port}", "hc", "steps", timeout=5.0)
    yield ctrl
    ctrl.close()


def test_collect_refuses_a_step_not_submitted(hc_steps):
    with pytest.raises(ValueError, match="not the oldest submitted"):
        hc_steps.collect(0.0)


def test_hil_reference_mismatch_is_detected(hc_steps):
    with pytest.raises(ValueError, match="reference mismatch"):
        simulate(hc_steps, make_reference("ramps"), timing=TimingParams(duration=15.0))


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


class Relay:
    """A UDP relay between a hil client and a bridge that hands every datagram, each way, to a fresh
    pymavlink parser of its own (non-robust: a stray byte, a bad CRC or a cut frame raises)."""

    def __init__(self, bridge_port: int) -> None:
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the client's side
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)   # the bridge's side
        self.back.connect(("127.0.0.1", bridge_port))
        for s in (self.front, self.back):
            s.settimeout(0.05)
        self.port = self.front.getsockname()[1]
        self.parsers = {"client": mavutil.mavlink.MAVLink(None), "bridge": mavutil.mavlink.MAVLink(None)}
        self.frames: dict[str, list] = {"client": [], "bridge": []}
        self.errors: list[str] = []
        self.client_addr = None
        self.stop = threading.Event()
        self.threads = [threading.Thread(target=self._pump, args=(self.front, "client"), daemon=True),
                        threading.Thread(target=self._pump, args=(self.back, "bridge"), daemon=True)]
        for t in self.threads:
            t.start()

    def _pump(self, sock: socket.socket, who: str) -> None:
        parser = self.parsers[who]
        while not self.stop.is_set():
            try:
                data, addr = sock.recvfrom(65535)
            except (socket.timeout, ConnectionRefusedError):
                continue
            try:
                msgs = parser.parse_buffer(data) or []
                if parser.buf_len():
                    raise ValueError(f"{parser.buf_len()} bytes left over")
                n = 0
                at = 0
                for m in msgs:  # every frame MAVLink 2, back to back, nothing between
                    raw = bytes(m.get_msgbuf())
                    if raw[0] != 0xFD or data[at:at + len(raw)] != raw:
                        raise ValueError(f"not a MAVLink 2 frame at byte {at}")
                    at += len(raw)
                    n += 1
                if at != len(data) or n == 0:
                    raise ValueError("datagram is not whole frames")
                self.frames[who].extend(msgs)
            except Exception as e:  # noqa: BLE001 - recorded, the test asserts there is none
                self.errors.append(f"{who}: {type(e).__name__}: {e} in {data.hex()}")
            if who == "client":
                self.client_addr = addr
                self.back.send(data)
            elif self.client_addr is not None:
                self.front.sendto(data, self.client_addr)

    def close(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(2.0)
        self.front.close()
        self.back.close()


def test_every_frame_on_the_wire_parses_with_a_fresh_pymavlink_parser():
    """Through a real UDP relay: every datagram of the client and of the bridge -- set-up, lockstep,
    telemetry -- is whole, valid MAVLink 2 frames for an independent pymavlink parser, and the
    lockstep's three messages per step are there with the values the two sides used. (A bridge of
    its own: the relay becomes that bridge's peer.)"""
    with _hil() as bt:
        _through_relay(bt)


def _through_relay(hil_bridge) -> None:
    relay = Relay(hil_bridge.port)
    try:
        ctrl = HilController(f"udpout:127.0.0.1:{relay.port}", "hc", "steps", timeout=5.0)
        try:
            r = simulate(ctrl, make_reference("steps"), timing=TimingParams(duration=1.0))
        finally:
            ctrl.close()
        n = len(r.series["t"])
        assert n == 100
    finally:
        relay.close()
    # the relay records a datagram before it passes it on: all the client got back is recorded
    got = {who: {} for who in relay.frames}
    for who, msgs in relay.frames.items():
        for m in msgs:
            got[who].setdefault(m.get_type(), []).append(m)
    assert not relay.errors, relay.errors[:3]
    assert len(got["client"]["HIL_STATE_QUATERNION"]) == len(got["client"]["LOCAL_POSITION_NED"]) == n
    assert {"HEARTBEAT", "PARAM_SET"} <= set(got["client"])
    assert len(got["bridge"]["HIL_ACTUATOR_CONTROLS"]) == n
    assert {"HEARTBEAT", "PARAM_VALUE"} <= set(got["bridge"])
    # the values on the wire are the ones flown: the decoded controls give the recorded commands
    u_max = hil_bridge.bridge.u_max
    u_wire = np.array([(np.array(m.controls[:6]) + np.array(m.controls[6:12])) * u_max
                       for m in got["bridge"]["HIL_ACTUATOR_CONTROLS"]])
    assert np.array_equal(u_wire, r.series["u"])
    states = got["client"]["HIL_STATE_QUATERNION"]
    assert [m.time_usec for m in states] == [round(t * 1e6) for t in r.series["t"]]
    for m in states:
        assert abs(np.linalg.norm(m.attitude_quaternion) - 1.0) < 1e-6


def test_golden_hc_a_flight_through_the_hil_bridge(hil_bridge):
    """The golden hc-A flight (tests/fixtures/golden_flights.json, seed 1) on the default profile
    (paper) -- the parameter classes' defaults, which this module's bridge flies: the FMU master with the
    bridge's controller over MAVLink in place of the controller FMU reproduces its KPIs to the
    float32 limit of the wire (the same number of samples, not diverged).

    How far float32 carries here. This flight's first step (90 deg at 10 s) drives rotors onto their
    bounds, and for about a second the clipped loop amplifies the wire's rounding (q apart by 3e-5 at
    11 s, u by 9 Hz^2) before it converges again (1e-8 from 15 s on). The same flight in process with
    the controller's inputs and output rounded to float32 (``_Float32Wire``) moves e_p by 7.7e-6 m,
    e_a by 2.3e-4 deg and u_n by 3.5e-6 relative; the HIL flight moves them by 7.8e-6, 2.4e-4 and
    3.6e-6. (The former gains, without that transient, moved them by 1e-9.) A flight started 1e-7 m
    apart ends 2e-9 m apart in e_p: the amplification is the clipping's, not an unstable loop. The
    tolerances are 4x that rounding: e_p 3e-5 m, e_a 1e-3 deg, u_n 1.5e-5 relative, u_e 1e-6 Hz; any
    other gain or controller is far further (seed 2 instead of 1 moves e_a by 0.14 deg, e_p by 4.9e-3 m)."""
    from tedhr_fmu.orchestrator.configs import parse_config
    from tedhr_fmu.orchestrator.run import apply_overrides, fly
    from tedhr_fmu.orchestrator.scenarios import load_scenario
    from tedhr_fmu.params import HCGains, VehicleParams
    from tedhr_fmu.profiles import load_profile
    profile = load_profile("paper")
    assert profile.vehicle_params() == VehicleParams() and profile.hc_gains() == HCGains()  # the bridge's
    fixture = json.loads((Path(__file__).parent / "fixtures" / "golden_flights.json").read_text())
    golden = fixture["flights"]["paper"]["hc-A"]["kpis"]
    c = parse_config("hc-A")
    sc = apply_overrides(load_scenario(c.scenario, profile), seed=fixture["seed"])
    k = fly(c.controller, sc, "fmu", hil=f"udpout:127.0.0.1:{hil_bridge.port}", record=False).kpis.to_dict()
    assert k["samples"] == golden["samples"] and k["diverged"] is golden["diverged"] is False
    tol = {"e_p": 3e-5, "e_a": 1e-3, "u_n": 1.5e-5 * golden["u_n"], "u_e": 1e-6}
    # the mechanism, in process: float32 rounding on the controller's side moves the KPIs as far
    wired = make_controller("hc", sc.vehicle, profile.hc_gains(), rate=sc.timing.rate)
    k32 = simulate(_Float32Wire(wired), sc.reference.build(), vehicle=sc.vehicle, wind=sc.wind,
                   sensors=sc.sensors, timing=sc.timing, kpi=sc.kpi, x0=sc.initial.state(), record=False).kpis
    for name, limit in tol.items():
        assert abs(k[name] - golden[name]) <= limit, (name, k[name], golden[name])
        assert abs(getattr(k32, name) - golden[name]) <= limit, (name, getattr(k32, name), golden[name])


class _Float32Wire:
    """A controller whose measurement, reference and output pass through float32, as on the HIL wire."""

    def __init__(self, controller) -> None:
        self.controller, self.rate = controller, controller.rate

    def reset(self) -> None:
        self.controller.reset()

    def step(self, t, meas, ref):
        def f32(x):
            return np.asarray(x, dtype=np.float32).astype(np.float64)
        u = self.controller.step(t, type(meas)(*map(f32, meas)), type(ref)(*map(f32, ref)))
        return f32(u)

    def get_state(self):
        return self.controller.get_state()

    def set_state(self, state) -> None:
        self.controller.set_state(state)


def test_lockstep_wait_polls_on_a_free_core_and_backs_off_when_the_core_is_wanted():
    """LockstepWait through a real socket pair: data waiting is returned by the poll; a poll that finds
    the core wanted (here: lost_max < 0, every poll) makes the next 1, 2, 4, ... waits sleep in select
    -- which still return the data that comes -- and a clean catch ends the back-off."""
    from tedhr_fmu.orchestrator.host.wire import LockstepWait
    rx, tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.bind(("127.0.0.1", 0))
        tx.connect(rx.getsockname())

        def one(w: LockstepWait) -> list:
            tx.send(b"x")
            got = w.wait([rx], 5.0)
            rx.recv(16)
            return got

        w = LockstepWait(lost_max=1.0)  # the core counts as free whatever the machine's load
        assert one(w) == [rx] and (w.caught, w.contended, w.slept) == (1, 0, 0)
        assert w.wait([rx], 0.01) == [] and w.sleeps == 0  # nothing came: no back-off for a quiet wait
        wanted = LockstepWait(lost_max=-1.0)
        pattern = []
        for _ in range(12):
            before = wanted.slept
            assert one(wanted) == [rx]
            pattern.append("s" if wanted.slept > before else "p")
        assert "".join(pattern) == "pspsspssssps"  # a poll, then 1, 2, 4 sleeps between polls
        wanted.lost_max = 1.0  # the core free again: the next poll that catches ends the back-off
        while wanted.sleeps:
            one(wanted)
        assert one(wanted) == [rx] and wanted.backoff == 1
    finally:
        rx.close()
        tx.close()


def test_bad_hil_states_are_refused_with_a_status_text_and_no_step():
    """A state whose quaternion is not a rotation (norm 0, NaN) or whose rates are not finite is refused
    (STATUSTEXT, no HIL_ACTUATOR_CONTROLS, no step); a good one after it is answered."""
    from test_bridge_helpers import Gcs
    with _hil() as bt:
        g = Gcs(0, url=f"udpout:127.0.0.1:{bt.port}")
        try:
            g.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            assert g.wait_heartbeat() is not None
            nan = float("nan")
            for q, w, why in (([0.0, 0, 0, 0], 0.0, "bad quaternion"), ([nan, 0, 0, 0], 0.0, "bad quaternion"),
                              ([1.0, 0, 0, 0], nan, "not finite"), ([1.0, 0, 0, 0], float("inf"), "not finite")):
                g.mav.hil_state_quaternion_send(10000, q, w, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
                st = g.recv("STATUSTEXT", 3.0, lambda m: "HIL state refused" in m.text)
                assert st is not None and why in st.text, why
            assert bt.bridge.stats.hil_steps == 0
            g.mav.hil_state_quaternion_send(10000, [1.0, 0, 0, 0], 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
            ans = g.recv("HIL_ACTUATOR_CONTROLS", 3.0, lambda m: m.time_usec == 10000)
            assert ans is not None and all(np.isfinite(ans.controls))
        finally:
            g.close()
