"""MAVLink 2 signing as the spec defines it (issue 24): one replay state for the vehicle, whatever
socket a frame arrives on, and a far-future timestamp that cannot lock the real clock out.

Over real UDP: a bridge with two endpoints and a signed GCS on each; the frames are packed and
signed by pymavlink (the GCS side), the bridge's answer is what it does (armed or not, COMMAND_ACK).
"""

from __future__ import annotations

import os
import sys
import time

import pytest

sys.path.insert(0, os.path.dirname(__file__))
from test_bridge_helpers import BridgeThread, Gcs, M, free_port  # noqa: E402

from tedhr_fmu.mavlink_bridge.link import MAVLINK_EPOCH, ONE_MINUTE, ReplayGuard  # noqa: E402

KEY = bytes(range(32))


def _arm_frame(g: Gcs, arm: int = 1) -> bytes:
    return g.mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, arm, 0, 0, 0, 0, 0, 0).pack(g.mav)


def _until(cond, timeout: float = 20.0) -> None:
    """Wait (polling) until the bridge has done what ``cond`` checks; fail after ``timeout``."""
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "the bridge did not get there"
        time.sleep(0.01)


def _send_until_ack(g: Gcs, frame_for) -> object:
    """A fresh signed frame per try (UDP may drop one on a loaded machine); the ACK or None."""
    for _ in range(3):
        g.conn.write(frame_for())
        ack = g.recv("COMMAND_ACK", 3, lambda m: m.command == M.MAV_CMD_COMPONENT_ARM_DISARM)
        if ack is not None:
            return ack
    return None


@pytest.fixture
def two_links(tmp_path):
    p1, p2 = free_port(), free_port()
    bt = BridgeThread(speed=5.0, signing_key=KEY, params_file=str(tmp_path / "params.json"),
                      endpoints=(f"udpout:127.0.0.1:{p1}", f"udpout:127.0.0.1:{p2}")).__enter__()
    g1, g2 = Gcs(p1, key=KEY), Gcs(p2, key=KEY)
    try:
        yield bt, g1, g2
    finally:
        g1.close()
        g2.close()
        bt.__exit__(None, None, None)


def test_a_signed_arm_captured_on_one_endpoint_is_refused_on_the_other(two_links):
    """Before: each link kept its own replay state, so the captured ARM re-armed through endpoint 2."""
    bt, g1, g2 = two_links
    assert g1.wait_heartbeat() is not None and g2.wait_heartbeat() is not None
    captured = []

    def arm():
        captured.append(_arm_frame(g1))
        return captured[-1]
    ack = _send_until_ack(g1, arm)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED and bt.bridge.flight.armed
    assert g1.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED and not bt.bridge.flight.armed
    refused = bt.bridge.links[1].mav.signing
    before = refused.badsig_count
    for frame in captured:  # the attacker replays what it captured into the other socket
        g2.conn.write(frame)
    _until(lambda: refused.badsig_count >= before + len(captured))  # the bridge read and refused every copy
    assert not bt.bridge.flight.armed
    # the legitimate GCS on endpoint 2, with its own fresh frames, is heard
    ack = _send_until_ack(g2, lambda: _arm_frame(g2))
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED and bt.bridge.flight.armed


def test_a_far_future_frame_does_not_lock_out_the_real_clock(two_links):
    """Before: a validly signed frame stamped far ahead moved the vehicle's clock, and every new stream
    at the correct time was refused as 'more than a minute old' from then on."""
    bt, g1, g2 = two_links
    assert g1.wait_heartbeat() is not None
    g1.conn.mav.signing.timestamp += 3600 * 100_000  # this GCS's clock an hour ahead
    replay = bt.bridge.links[0].mav.tedhr_replay
    g1.conn.write(_arm_frame(g1))
    _until(lambda: replay.future >= 1)  # read and refused: over a minute ahead
    assert not bt.bridge.flight.armed
    # a GCS at the correct time, a stream the vehicle has not heard yet (another link id), is heard
    g2.conn.setup_signing(KEY, sign_outgoing=True, link_id=9)
    ack = _send_until_ack(g2, lambda: _arm_frame(g2))
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED and bt.bridge.flight.armed
    assert bt.bridge.links[0].mav.tedhr_replay is bt.bridge.links[1].mav.tedhr_replay


def test_replay_guard_rules_against_a_fixed_clock():
    """The spec's rules, one by one, against a clock the test holds still."""
    t0 = time.time()
    g = ReplayGuard(clock=lambda: t0)
    now = int((t0 - MAVLINK_EPOCH) * 100_000)
    a, b = (0, 255, 190), (1, 255, 190)
    assert g.accept(a, now) and not g.accept(a, now) and not g.accept(a, now - 1) and g.accept(a, now + 1)
    assert not g.accept(b, now - ONE_MINUTE - 1)          # a new stream more than a minute old
    assert g.accept(b, now - ONE_MINUTE + 100)             # within the minute: heard
    assert not g.accept((2, 1, 1), now + ONE_MINUTE + 1)   # more than a minute ahead: refused, not recorded
    assert (2, 1, 1) not in g.streams and g.future == 1
    assert g.accept((2, 1, 1), now)                        # the same stream at the right time: heard


def test_create_key_gives_a_0600_file_and_a_recipe_that_flies(tmp_path):
    """`tedhr bridge --signing-key FILE --create-key`: FILE created 0600, the printed pymavlink line gives
    the GCS the same key (it arms the vehicle), and an unsigned GCS is refused; an unsigned bridge warns."""
    import hashlib
    import re
    import signal
    import stat
    import subprocess
    key_file, port = tmp_path / "tedhr.key", free_port()
    proc = subprocess.Popen([sys.executable, "-m", "tedhr_fmu.mavlink_bridge", "--backend", "inprocess",
                             "--signing-key", str(key_file), "--create-key", "--endpoint", f"udpout:127.0.0.1:{port}",
                             "--duration", "120", "--params", str(tmp_path / "p.json")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = [proc.stderr.readline() for _ in range(5)]
        assert "created the signing key file" in lines[0] and "signing key " in lines[1], lines
        assert "MAVSDK" in lines[3] and "--source-system=245" in lines[4], lines  # tested: tests/test_mavproxy.py
        phrase = re.search(r'sha256\(b"([^"]+)"\)', lines[2]).group(1)
        assert stat.S_IMODE(key_file.stat().st_mode) == 0o600
        g = Gcs(port)
        assert g.wait_heartbeat() is not None  # the bridge's signed heartbeats reach an unsigned GCS
        g.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)  # unsigned
        assert g.recv("COMMAND_ACK", 1.5) is None
        g.conn.setup_signing(hashlib.sha256(phrase.encode()).digest(), sign_outgoing=True)  # the printed recipe
        ack = _send_until_ack(g, lambda: _arm_frame(g))
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        g.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=60)
    # an existing file is used, never overwritten
    before = key_file.read_bytes()
    r = subprocess.run([sys.executable, "-m", "tedhr_fmu.mavlink_bridge", "--backend", "inprocess", "--signing-key",
                        str(key_file), "--create-key", "--endpoint", f"udpout:127.0.0.1:{free_port()}", "--duration",
                        "0.1"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "using the existing key file" in r.stderr and key_file.read_bytes() == before
    r = subprocess.run([sys.executable, "-m", "tedhr_fmu.mavlink_bridge", "--backend", "inprocess", "--endpoint",
                        f"udpout:127.0.0.1:{free_port()}", "--duration", "0.1"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "not signed: any local user" in r.stderr


def test_a_second_local_user_sharing_the_gcs_port_cannot_command_a_signed_bridge(tmp_path):
    """The High row: another local user binds the GCS's UDP port with SO_REUSEADDR while a pymavlink
    `udpin` GCS holds it (pymavlink sets that option); the kernel now hands the bridge's datagrams to the
    newcomer, and what it sends comes from the GCS's address. Plain UDP cannot tell them apart
    (docs/security.md says so, and an unsigned bridge says so at start); with signing its frames are
    refused, and the GCS's signed ARM, from the same address, is what arms the vehicle."""
    import socket as _socket
    port = free_port()
    bt = BridgeThread(speed=5.0, signing_key=KEY, params_file=str(tmp_path / "params.json"),
                      endpoints=(f"udpout:127.0.0.1:{port}",)).__enter__()
    g = Gcs(port, key=KEY)
    hijack = _socket.socket(_socket.AF_INET, _socket.SOCK_DGRAM)
    try:
        assert g.wait_heartbeat() is not None
        hijack.setsockopt(_socket.SOL_SOCKET, _socket.SO_REUSEADDR, 1)
        hijack.bind(("127.0.0.1", port))  # shares the GCS's port, as the row describes
        bridge_addr = bt.bridge.links[0].conn.port.getsockname()
        signing = bt.bridge.links[0].mav.signing
        before = signing.unsigned_count + signing.reject_count
        evil = M.MAVLink(None, srcSystem=255, srcComponent=190)  # no key: unsigned
        deadline = time.monotonic() + 20
        while signing.unsigned_count + signing.reject_count == before and time.monotonic() < deadline:
            hijack.sendto(evil.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0,
                                                   0).pack(evil), bridge_addr)
            time.sleep(0.05)
        assert signing.unsigned_count + signing.reject_count > before and not bt.bridge.flight.armed
        deadline = time.monotonic() + 20  # the GCS hears nothing now (the kernel delivers to the hijacker)
        while not bt.bridge.flight.armed and time.monotonic() < deadline:
            g.conn.write(_arm_frame(g))
            time.sleep(0.05)
        assert bt.bridge.flight.armed
    finally:
        hijack.close()
        g.close()
        bt.__exit__(None, None, None)


def test_require_signing_and_the_one_unsigned_message_the_spec_allows(tmp_path):
    """`--require-signing` without a key refuses to start (exit 2, the reason); with a key every unsigned
    frame is refused except RADIO_STATUS, which a radio injects without the key."""
    import subprocess
    r = subprocess.run([sys.executable, "-m", "tedhr_fmu.mavlink_bridge", "--backend", "inprocess", "--require-signing",
                        "--endpoint", f"udpout:127.0.0.1:{free_port()}", "--duration", "0.1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--require-signing needs --signing-key FILE" in r.stderr and "Traceback" not in r.stderr
    from tedhr_fmu.mavlink_bridge.link import _refuse_unsigned
    assert _refuse_unsigned(None, M.MAVLINK_MSG_ID_RADIO_STATUS)
    assert not any(_refuse_unsigned(None, i) for i in (M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_PARAM_SET,
                                                      M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED))
    # over UDP: an unsigned RADIO_STATUS is taken by a signed bridge, an unsigned ARM is not
    port = free_port()
    bt = BridgeThread(speed=5.0, signing_key=KEY, params_file=str(tmp_path / "p.json"),
                      endpoints=(f"udpout:127.0.0.1:{port}",)).__enter__()
    g = Gcs(port)  # no key
    try:
        assert g.wait_heartbeat() is not None
        link = bt.bridge.links[0]
        before = link.received
        deadline = time.monotonic() + 20
        while link.received == before and time.monotonic() < deadline:
            g.mav.radio_status_send(200, 180, 90, 40, 30, 0, 0)
            time.sleep(0.05)
        assert link.received > before
        signing = link.mav.signing
        before = signing.reject_count
        _until(lambda: g.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
               or signing.reject_count > before)  # the unsigned ARM read and refused
        assert not bt.bridge.flight.armed
    finally:
        g.close()
        bt.__exit__(None, None, None)
