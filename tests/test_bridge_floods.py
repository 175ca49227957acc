"""Floods at `--speed 1` (issue 24): a 65 KB datagram of 1,477 REQUEST_MESSAGE a hundred times a second, or
about 3,500 PARAM_SET a second with `--params`, sent from the ground station's own address. Before, the
first ran the simulation at 10-20 % of real time, and each copy was answered. Now requests are held for
the step and coalesced (mavlink_bridge/inbox.py): each distinct request is answered once per step, the
last PARAM_SET of a parameter is the one applied, and the ground station's commands are still answered.

Real bridge process (`tedhr bridge`), real UDP; the test is the ground station and the flooder (a thread
writing pre-packed bytes). What is checked: independent of the machine's load, at most one answer per
step to the flooded request; then the bridge's DURATION simulated seconds against the wall time they
took, and every command of the ground station answered, with bounds that leave a loaded machine room
(4x real time) and still fail the previous bridge by far (98 s for 6 s; commands unanswered)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import pytest

sys.path.insert(0, os.path.dirname(__file__))
from test_bridge_helpers import Gcs, M, free_port  # noqa: E402



def _flood(kind: str, g: Gcs, target, stop: threading.Event, sent: list) -> None:
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    if kind == "request":
        one = mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_GPS_RAW_INT,
                                      0, 0, 0, 0, 0, 0).pack(mav)
        frames, rate = [one * (65000 // len(one))], 100.0
    else:
        frames = [mav.param_set_encode(1, 1, b"FC_Q_P", 400.0 + i, M.MAV_PARAM_TYPE_REAL32).pack(mav) for i in range(50)]
        rate = 3500.0
    t0, i = time.perf_counter(), 0
    while not stop.is_set():
        try:
            g.conn.port.sendto(frames[i % len(frames)], target)
        except OSError:
            pass
        i += 1
        sent[0] = i
        wait = t0 + i / rate - time.perf_counter()
        if wait > 0:
            time.sleep(wait)


DURATION = 6.0


@pytest.mark.parametrize("kind", ["request", "param"])
def test_the_loop_holds_real_time_and_answers_under_a_flood(kind, tmp_path):
    port = free_port()
    g = Gcs(port)
    bridge = subprocess.Popen([sys.executable, "-m", "tedhr_fmu.mavlink_bridge", "--backend", "inprocess", "--speed", "1",
                               "--endpoint", f"udpout:127.0.0.1:{port}", "--duration", str(DURATION),
                               "--params", str(tmp_path / "params.json")],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stop, sent = threading.Event(), [0]
    try:
        assert g.wait_heartbeat(timeout=60) is not None  # the loop runs from here
        w0 = time.monotonic()
        (target,) = g.conn.clients  # the bridge's socket, learned from what it sent
        flooder = threading.Thread(target=_flood, args=(kind, g, target, stop, sent), daemon=True)
        flooder.start()
        answers = []
        while bridge.poll() is None and time.monotonic() - w0 < DURATION - 1.0:
            t = time.monotonic()
            g.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
            ack = g.recv("COMMAND_ACK", 1.0, lambda m: m.command == M.MAV_CMD_REQUEST_MESSAGE)
            answers.append(time.monotonic() - t if ack is not None else float("inf"))
            time.sleep(0.2)
        out, err = bridge.communicate(timeout=120)  # the flood goes on until the bridge has flown DURATION
        wall = time.monotonic() - w0
        stop.set()
        flooder.join()
    finally:
        stop.set()
        g.close()
        if bridge.poll() is None:
            bridge.kill()
            bridge.communicate(timeout=60)
    rate = 100.0 if kind == "request" else 3500.0
    assert sent[0] > 0.5 * rate * (DURATION - 1.0), sent  # the flood was sent
    # Machine-independent first: at most one answer a step to the flooded request (below). Then the
    # timings, with room for a loaded machine: the previous bridge took 98 s of wall time for these 6 s and
    # left commands unanswered; here (this 2-core machine) it took 6.02-6.07 s and answered each command in
    # 0.2-9.7 ms, which `pytest -s tests/test_bridge_floods.py` prints. The flood and the bridge keep both
    # cores busy, so anything else the machine runs comes out of the bridge's time: once, in a CI run on a
    # loaded machine, the 6 s took 13.3 s (every step late by 6 ms at the median). 4x real time still fails
    # the previous bridge's 16x.
    print(f"{kind} flood: {DURATION:g} s of simulation in {wall:.2f} s of wall time; command answers "
          f"{1e3 * min(answers):.1f}-{1e3 * max(answers):.1f} ms")
    assert f"{int(DURATION * 100)} steps" in out and wall < 4.0 * DURATION, (wall, out)
    assert len(answers) >= 10 and max(answers) < 1.0, answers  # 1.0: the wait for each answer
    # at most one answer a step to the flooded request (1,477 a datagram before), the stream's own on top
    assert g.counts.get("GPS_RAW_INT", 0) <= 1.2 * 100 * wall + 50, g.counts
