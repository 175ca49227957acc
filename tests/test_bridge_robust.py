"""Hostile-but-realistic inputs to the bridge (issue 13), each over a real UDP socket on loopback.

Every test here failed before its fix (the reason is in each docstring): the bridge exited, a
foreign host was obeyed, a bad value was saved, or a message timed out instead of a refusal.
"""

from __future__ import annotations

import json
import math
import os
import socket
import stat
import subprocess
import sys
import time

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from test_bridge_helpers import HOME_ALT, BridgeThread, Gcs, M, bridge_gcs, free_port  # noqa: E402,F401

from tedhr_fmu.mavlink_bridge import flight as fl  # noqa: E402
from tedhr_fmu.mavlink_bridge.bridge import Bridge, BridgeConfig  # noqa: E402
from tedhr_fmu.orchestrator.host.frames import Home  # noqa: E402
from tedhr_fmu.mavlink_bridge.link import clamp_fields  # noqa: E402
from tedhr_fmu.mavlink_bridge.parameters import ParamStore  # noqa: E402
from tedhr_fmu.params import FCGains, HCGains  # noqa: E402

pytestmark = pytest.mark.timeout(120)


def _takeoff(g, alt=1.0):
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, HOME_ALT + alt) == \
        M.MAV_RESULT_ACCEPTED
    assert g.wait_mode(fl.MAIN_AUTO, fl.SUB_LOITER, 20) is not None
    assert g.wait_position(lambda m: abs(m.z + alt) < 0.03 and abs(m.vz) < 0.03, 15) is not None


def _param_set(g, name: str, value: float):
    g.texts.clear()
    g.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    return g.recv("PARAM_VALUE", 5, lambda m: m.param_id == name)


# ---------------------------------------------------------------- High 1: atomic PARAM_SET
def test_singular_fc_weight_in_flight_is_refused_and_not_saved(bridge_gcs, tmp_path):
    """Before: FC_R_F = 1e-45 in flight was stored and saved first, then the FC FMU failed to
    initialise and the next doStep killed the bridge (StageFailed); the saved file stopped the
    next start. Now: refused (PARAM_VALUE of the old value + STATUSTEXT), nothing saved, the FC
    keeps flying, and the file still starts a bridge."""
    bt, g = bridge_gcs(backend="fmu", controller="fc")
    g.wait_heartbeat()
    _takeoff(g)
    pv = _param_set(g, "FC_R_F", 1e-45)
    assert pv is not None and pv.param_value == pytest.approx(FCGains().r_f)
    g.pump(0.5)
    assert any("FC_R_F refused" in t for t in g.texts), g.texts
    assert bt.bridge.params["FC_R_F"] == FCGains().r_f and bt.bridge.controller.gains.r_f == FCGains().r_f
    # still hovering at 1 m under the FC FMU, the loop alive
    assert g.wait_position(lambda m: abs(m.z + 1.0) < 0.03, 5) is not None and bt.thread.is_alive()
    pv = _param_set(g, "FC_Q_P", 500.0)  # a good value is still applied and saved
    assert pv.param_value == 500.0 and bt.bridge.controller.gains.q_p == 500.0
    assert bt.bridge.params.flush()
    saved = json.loads((tmp_path / "params.json").read_text())
    assert "FC_R_F" not in saved and saved["FC_Q_P"] == 500.0
    Bridge(BridgeConfig(endpoints=(f"udpout:127.0.0.1:{free_port()}",), params_file=str(tmp_path / "params.json"),
                        controller="fc")).close()


def test_bridge_refuses_to_start_on_a_params_file_without_a_working_controller(tmp_path):
    """A file written by an old bridge (FC_R_F = 1e-45): a message naming the file, no traceback."""
    path = tmp_path / "old.json"
    path.write_text(json.dumps({"TEDHR_CTRL": 0, "FC_R_F": 1e-45}))
    r = subprocess.run([sys.executable, "-m", "tedhr_fmu.mavlink_bridge", "--backend", "inprocess", "--params", str(path),
                        "--endpoint", f"udpout:127.0.0.1:{free_port()}", "--duration", "0.1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    # refused by the core's bound on r_f (before the bounds: by the singular LQR weight matrix)
    assert str(path) in r.stderr and "FC_R_F" in r.stderr and "out of range" in r.stderr


def test_fmu_controller_is_restarted_with_the_old_gains_when_configure_fails():
    """Before: a failed fmi2ExitInitializationMode left the FC FMU uninitialised; every later
    doStep returned fmi2Error. Now the old configuration is started again."""
    from tedhr_fmu.mavlink_bridge.fmu_backends import FmuController
    from tedhr_fmu.references import make_reference
    from tedhr_fmu.sensors import exact_measurement
    c = FmuController("fc")
    try:
        ref = make_reference("steps").sample(0.0)
        m = exact_measurement(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3))
        u0 = c.step(0.0, m, ref)
        with pytest.raises(Exception):
            c.configure("fc", FCGains(r_f=1e-45), HCGains())
        assert c.gains == FCGains()
        u1 = c.step(0.01, m, ref)
        np.testing.assert_allclose(u1, u0, rtol=1e-9)  # same gains, same state and reference: same u
    finally:
        c.close()


def test_controller_failure_in_flight_fails_safe(bridge_gcs):
    """A controller that fails at run time (here: a gain of 1e300 forced into the running HC,
    past validation, so its output overflows). Before: motors stopped at once and the vehicle
    fell. Now: STATUSTEXT, the controller re-configured from the stored parameters, hold for
    TEDHR_FS_HOLD, then land and disarm under control; the bridge keeps running."""
    bt, g = bridge_gcs(param_overrides={"TEDHR_FS_HOLD": 2.0})
    g.wait_heartbeat()
    _takeoff(g)
    with bt.bridge._lock:  # fault injection into the running HC, past every validation: the next step overflows
        bt.bridge.controller.impl._gains[0] = 1e300  # k_pp
    fs = g.recv("STATUSTEXT", 10, lambda m: "Failsafe: controller failure" in m.text)
    assert fs is not None and any("controller failed" in t for t in g.texts)
    assert bt.bridge.controller.gains.k_pp == HCGains().k_pp  # restored from the parameter store
    assert bt.bridge.flight.armed and bt.bridge.flight.mode == fl.HOLD
    assert g.wait_position(lambda m: abs(m.z + 1.0) < 0.05, 5) is not None  # holding, not falling
    assert g.wait_mode(fl.MAIN_AUTO, fl.SUB_LAND, 15) is not None
    assert g.wait_armed(False, 30) is not None
    lp = g.recv("LOCAL_POSITION_NED", 3)
    assert abs(lp.z) < 0.02 and abs(lp.vz) < 0.05 and bt.thread.is_alive()  # landed, not crashed


def test_gain_that_would_destabilise_is_refused_in_flight(bridge_gcs):
    """Before: HC_K_PP = HC_K_ATT = 3e38 were accepted in flight and saved; the vehicle fell.
    Now refused, whether by the core's bounds (params.py) or by the in-flight probe (the new
    controller stepped once at the current state must stay within 10 u_max)."""
    bt, g = bridge_gcs()
    g.wait_heartbeat()
    _takeoff(g)
    for name in ("HC_K_PP", "HC_K_ATT"):
        old = bt.bridge.params[name]
        pv = _param_set(g, name, 3e38)
        assert pv is not None and pv.param_value == pytest.approx(old), name
        g.pump(0.3)
        assert any(f"{name} refused" in t for t in g.texts), (name, g.texts)
    assert g.wait_position(lambda m: abs(m.z + 1.0) < 0.03, 5) is not None
    assert bt.bridge.params["HC_K_PP"] == HCGains().k_pp and bt.bridge.controller.gains.k_att == HCGains().k_att
    assert bt.bridge.params.flush() and not bt.bridge.params.path.exists()  # nothing was saved


# ---------------------------------------------------------------- High 2: clamped packing
def test_diverged_state_is_sent_clamped_not_crashing(bridge_gcs):
    """Before: a position of 1.8e26 m (WIND_GUST_E = 1e30) raised struct.error packing
    GLOBAL_POSITION_INT and the bridge exited. Now every field is clamped to its wire type."""
    bt, g = bridge_gcs()
    g.wait_heartbeat()
    with bt.bridge._lock:
        bt.bridge.world.plant.x[0] = 1.8e26   # diverged: 1.8e26 m East
        bt.bridge.world.plant.x[4] = math.inf  # and an infinite velocity
    gp = g.recv("GLOBAL_POSITION_INT", 5, lambda m: m.lon == 2 ** 31 - 1)
    assert gp is not None and gp.vx == 2 ** 15 - 1  # NED x = North = ENU y
    assert g.recv("LOCAL_POSITION_NED", 3) is not None and bt.thread.is_alive()


def test_every_telemetry_message_packs_from_any_state():
    """Each message the bridge builds packs from NaN, huge and infinite states."""
    b = Bridge(BridgeConfig(endpoints=(f"udpout:127.0.0.1:{free_port()}",)))
    try:
        mids = list(b.intervals) + [M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION]
        for value in (math.nan, 1e300, -1e300, math.inf, -math.inf, 3e38):
            b.x = np.full(13, value)
            b.u = np.full(6, value)
            for mid in mids:
                msg = b._build(mid, value if math.isfinite(value) and abs(value) < 1e10 else 5.0)
                clamp_fields(msg)
                msg.pack(b.links[0].mav)
    finally:
        b.close()


# ---------------------------------------------------------------- High 3: who is heard
def test_only_the_configured_peer_is_obeyed(bridge_gcs):
    """Before: the udpout socket sat on 0.0.0.0:<ephemeral>, unconnected: any host could arm
    it. Now it is bound to 127.0.0.1 and connected to the endpoint: an ARM from 127.0.0.2 (or
    from another port of 127.0.0.1) never reaches the bridge."""
    bt, g = bridge_gcs()
    g.wait_heartbeat()
    sock = bt.bridge.links[0].conn.port
    assert sock.getsockname()[0] == "127.0.0.1" and sock.getpeername() == ("127.0.0.1", bt.gcs_port)
    bridge_addr = ("127.0.0.1", sock.getsockname()[1])
    arm = g.mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(g.mav)
    pset = g.mav.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 3.0, M.MAV_PARAM_TYPE_REAL32).pack(g.mav)
    for src_ip in ("127.0.0.2", "127.0.0.1"):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as foreign:
            foreign.bind((src_ip, 0))
            for _ in range(20):
                foreign.sendto(arm, bridge_addr)
                foreign.sendto(pset, bridge_addr)
    handled = bt.bridge.stats.handled
    assert g.recv("COMMAND_ACK", 1.5) is None
    assert not bt.bridge.flight.armed and bt.bridge.params["MIS_TAKEOFF_ALT"] == 1.0
    # the configured peer still is: the same frames from its socket
    g.conn.port.sendto(arm, bridge_addr)
    ack = g.recv("COMMAND_ACK", 5, lambda m: m.command == M.MAV_CMD_COMPONENT_ARM_DISARM)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED and bt.bridge.flight.armed
    assert bt.bridge.stats.handled > handled


def test_listen_any_hears_other_hosts(bridge_gcs):
    """The documented opt-in (--listen-any): the old behaviour, a foreign socket is heard."""
    bt, g = bridge_gcs(listen_any=True)
    g.wait_heartbeat()
    sock = bt.bridge.links[0].conn.port
    assert sock.getsockname()[0] == "0.0.0.0"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as foreign:
        foreign.bind(("127.0.0.2", 0))
        foreign.settimeout(0.2)
        pset = g.mav.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 3.0, M.MAV_PARAM_TYPE_REAL32).pack(g.mav)
        deadline = time.monotonic() + 10
        while bt.bridge.params["MIS_TAKEOFF_ALT"] != 3.0 and time.monotonic() < deadline:
            foreign.sendto(pset, ("127.0.0.1", sock.getsockname()[1]))
            g.pump(0.1)
    assert bt.bridge.params["MIS_TAKEOFF_ALT"] == 3.0


def _eventually(pred, timeout: float = 10.0) -> bool:
    """``pred()`` became true before ``timeout`` (a condition with a generous deadline, not a sleep)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.005)
    return pred()


def test_hil_second_client_cannot_reset_the_lockstep_controller():
    """Before: any local socket sending a HIL_STATE_QUATERNION with an earlier time_usec reset
    the lockstep controller of the running simulation. Now an udpin endpoint stays with its peer."""
    port = free_port()
    with BridgeThread(mode="hil", endpoints=(f"udpin:127.0.0.1:{port}",)) as bt:
        from tedhr_fmu.orchestrator.host.hil_client import HilController
        from tedhr_fmu.references import make_reference
        from tedhr_fmu.sensors import exact_measurement
        ctrl = HilController(f"udpout:127.0.0.1:{port}", "hc", "steps", timeout=5.0)
        intruder = Gcs(0, url=f"udpout:127.0.0.1:{port}", sysid=200)
        try:
            ref = make_reference("steps")
            m = exact_measurement(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3))
            for k in range(20):
                ctrl.step(k * 0.01, m, ref.sample(k * 0.01))
            # the bridge counts a step after it has answered it: wait for the count, do not race it
            assert _eventually(lambda: bt.bridge.stats.hil_steps == 20), bt.bridge.stats
            for _ in range(10):  # time 0 again: would start a new run (controller reset)
                intruder.mav.hil_state_quaternion_send(0, [1.0, 0, 0, 0], 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
            assert intruder.recv("HIL_ACTUATOR_CONTROLS", 1.0) is None
            ctrl.step(0.20, m, ref.sample(0.20))  # the peer's run goes on: no reset in between
            assert _eventually(lambda: bt.bridge.stats.hil_steps == 21), bt.bridge.stats
            assert bt.bridge.hil_lockstep.control.t_last == pytest.approx(0.20)
            assert bt.bridge.links[0].foreign >= 10
        finally:
            intruder.close()
            ctrl.close()


# ---------------------------------------------------------------- Medium 5: the fence everywhere
def test_geofence_on_land_items_commands_and_offboard_velocity(bridge_gcs):
    """Before: a NAV_LAND item 1 km away was accepted and flown (fence: waypoints/loiters only);
    an offboard velocity set-point could fly out. Now the item is refused (MISSION_ACK INVALID),
    and a velocity set-point towards the fence takes GF_ACTION before the boundary (here 5, land;
    the default, hold: tests/test_bridge_fences.py)."""
    bt, g = bridge_gcs(param_overrides={"GF_MAX_HOR_DIST": 3.0, "TEDHR_FS_HOLD": 1.0, "GF_ACTION": 5})
    g.wait_heartbeat()
    lat, lon, _ = Home().enu_to_geodetic([0.0, 1000.0, 0.0])
    g.mav.mission_count_send(1, 1, 2)
    assert g.recv("MISSION_REQUEST_INT", 3, lambda m: m.seq == 0) is not None
    g.mav.mission_item_int_send(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_TAKEOFF, 0, 1,
                                0, 0, 0, math.nan, 0, 0, 1.0)
    assert g.recv("MISSION_REQUEST_INT", 3, lambda m: m.seq == 1) is not None
    g.mav.mission_item_int_send(1, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_LAND, 0, 1,
                                0, 0, 0, math.nan, int(lat * 1e7), int(lon * 1e7), 0.0)
    ack = g.recv("MISSION_ACK", 3)
    assert ack is not None and ack.type == M.MAV_MISSION_INVALID and not bt.bridge.flight.mission
    _takeoff(g)
    # NAV_LAND and DO_REPOSITION commands outside the fence: denied
    assert g.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, lat, lon, 0) == M.MAV_RESULT_DENIED
    assert g.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.nan, lat, lon, HOME_ALT + 1) == M.MAV_RESULT_DENIED
    # offboard velocity North at 1 m/s: leaves the 3 m fence
    g.stream = lambda: g.position_target(vx=1.0, vy=0.0, vz=0.0)
    g.pump(0.3)
    assert g.set_mode(fl.MAIN_OFFBOARD) == M.MAV_RESULT_ACCEPTED
    fs = g.recv("STATUSTEXT", 20, lambda m: "geofence" in m.text)
    assert fs is not None
    g.stream = None
    assert g.wait_mode(fl.MAIN_AUTO, fl.SUB_LAND, 15) is not None
    assert np.hypot(*bt.bridge.x[:2]) < 3.0  # stopped inside the fence (GF_PREDICT)


# ---------------------------------------------------------------- Medium 8, 11: the params file
def _flood(bt, g, count: int = 2000) -> tuple[int, int, int]:
    """``count`` PARAM_SETs at up to about 1,000/s (a fixed number, however loaded the machine is):
    (sets sent, loop steps, missed steps)."""
    g.wait_heartbeat()
    s0, m0 = bt.bridge.stats.steps, bt.bridge.stats.missed
    n = 0
    while n < count:
        for _ in range(10):
            g.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 1.0 + (n % 50) * 0.01, M.MAV_PARAM_TYPE_REAL32)
            n += 1
        g.pump(0.01)
    g.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 2.5, M.MAV_PARAM_TYPE_REAL32)
    assert g.recv("PARAM_VALUE", 5, lambda m: m.param_id == "MIS_TAKEOFF_ALT" and m.param_value == 2.5)
    return n, bt.bridge.stats.steps - s0, bt.bridge.stats.missed - m0


def test_param_flood_does_not_stall_the_loop(bridge_gcs, tmp_path):
    """Before: with --params every PARAM_SET rewrote the file inside the 100 Hz loop: 1,085 of
    1,129 steps missed under a flood, against 17 without --params. Now the writes are coalesced
    on a writer thread: 2,000 accepted sets become at most one write per WRITE_INTERVAL (counted,
    not timed: the machine's load does not enter), none of them in the loop, and the last value
    is the one on disk."""
    from tedhr_fmu.mavlink_bridge.parameters import WRITE_INTERVAL
    bt, g = bridge_gcs(speed=1.0)
    t0 = time.monotonic()
    n, steps, _ = _flood(bt, g)
    assert bt.bridge.params.flush()
    elapsed = time.monotonic() - t0
    writes = bt.bridge.params.writes
    assert n == 2000 and steps > 0
    assert 1 <= writes <= elapsed / WRITE_INTERVAL + 2, (writes, elapsed)
    assert json.loads((tmp_path / "params.json").read_text())["MIS_TAKEOFF_ALT"] == 2.5


def test_params_file_honours_umask_and_symlinks(tmp_path):
    """Before: the file was written 0600 (mkstemp's mode) and a symlink was replaced by a file."""
    old = os.umask(0o022)
    try:
        st = ParamStore(tmp_path / "new.json")
        st.set("MIS_TAKEOFF_ALT", 2.0)
        assert st.flush()
        assert stat.S_IMODE(os.stat(tmp_path / "new.json").st_mode) == 0o644
        target = tmp_path / "real" / "p.json"
        target.parent.mkdir()
        target.write_text("{}")
        os.chmod(target, 0o640)
        link = tmp_path / "link.json"
        link.symlink_to(target)
        st2 = ParamStore(link)
        st2.set("MIS_TAKEOFF_ALT", 3.0)
        assert st2.flush()
        assert link.is_symlink() and json.loads(target.read_text()) == {"MIS_TAKEOFF_ALT": 3.0}
        assert stat.S_IMODE(os.stat(target).st_mode) == 0o640
        assert not [p for p in target.parent.iterdir() if p.name.endswith(".tmp")]
        st.close()
        st2.close()
    finally:
        os.umask(old)


def test_params_toml_without_tomllib(tmp_path):
    """Python 3.10 has no tomllib (the project supports 3.10): before, --params x.toml failed
    there with ModuleNotFoundError. Run with tomllib hidden and the same parser importable as
    tomli (the 3.10 dependency; tomllib is tomli, vendored)."""
    path = tmp_path / "p.toml"
    path.write_text("HC_K_PP = 33.0\nTEDHR_CTRL = 0\n")
    code = ("import sys, importlib; real = importlib.import_module('tomllib'); sys.modules['tomli'] = real; "
            "sys.modules['tomllib'] = None; "
            "from tedhr_fmu.mavlink_bridge.parameters import ParamStore; "
            f"s = ParamStore({str(path)!r}); print(s.hc_gains().k_pp, s.controller())")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["33.0", "fc"]


# ---------------------------------------------------------------- Low: messages
def test_cli_messages_for_bad_duration_and_endpoint():
    """Before: --duration -1 exited 0 at once; a bad port said "invalid literal for int()"."""
    base = [sys.executable, "-m", "tedhr_fmu.mavlink_bridge", "--backend", "inprocess"]
    r = subprocess.run(base + ["--duration", "-1", "--endpoint", f"udpout:127.0.0.1:{free_port()}"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--duration -1" in r.stderr and "positive" in r.stderr
    r = subprocess.run(base + ["--endpoint", "udpout:127.0.0.1:abc", "--duration", "1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "port 'abc' is not a number" in r.stderr and "invalid literal" not in r.stderr
    assert "Traceback" not in r.stderr


def test_hil_client_to_nothing_says_it_waits_and_times_out(capfd):
    """Before: `tedhr run --hil-bridge URL` with no bridge waited 55 s silently."""
    from tedhr_fmu.orchestrator.host.hil_client import HilController, HilTimeout
    t0 = time.monotonic()
    with pytest.raises(HilTimeout, match="no hil bridge answered at udpout:127.0.0.1:.* within 2 s: start"):
        HilController(f"udpout:127.0.0.1:{free_port()}", connect_timeout=2.0)
    assert time.monotonic() - t0 < 10
    assert "waiting up to 2 s for a hil bridge" in capfd.readouterr().err


def test_nan_mission_item_is_refused_with_invalid(bridge_gcs):
    """Before: a MISSION_ITEM with a NaN latitude raised inside the handler: no MISSION_ACK,
    the client timed out. Now MISSION_ACK INVALID at once."""
    bt, g = bridge_gcs()
    g.wait_heartbeat()
    for field in ("x", "z"):
        g.mav.mission_count_send(1, 1, 1)
        assert g.recv(["MISSION_REQUEST", "MISSION_REQUEST_INT"], 3) is not None
        vals = {"x": Home().lat, "y": Home().lon, "z": 2.0}
        vals[field] = math.nan
        g.mav.mission_item_send(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                0, 0, 0, math.nan, vals["x"], vals["y"], vals["z"])
        ack = g.recv("MISSION_ACK", 3)
        assert ack is not None and ack.type == M.MAV_MISSION_INVALID, field


def test_command_with_nan_integer_parameter_is_denied(bridge_gcs):
    """Same class as the NaN mission item: a NaN where a command needs an integer (a message id,
    a base mode) raised inside the handler, so no COMMAND_ACK came and the client timed out."""
    bt, g = bridge_gcs()
    g.wait_heartbeat()
    for cmd in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_GET_MESSAGE_INTERVAL,
                M.MAV_CMD_DO_SET_MODE):
        assert g.command(cmd, math.nan, 1e6, 0) == M.MAV_RESULT_DENIED, cmd
    assert g.command(M.MAV_CMD_DO_SET_MODE, 1e30, 4, 3) == M.MAV_RESULT_DENIED
