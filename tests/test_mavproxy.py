"""MAVProxy against the bridge (issue 23): what a MAVProxy user types for parameters, missions,
fences, rally points and commands, checked through a second, independent ground station.

MAVProxy (the MAVProxy wheel of the test extra, its console driven through stdin as a user types
it) listens on one endpoint of a real bridge on a real UDP socket; a pymavlink ground station on
the bridge's second endpoint downloads what MAVProxy uploaded, so each check reads the vehicle's
answer, not MAVProxy's account of it. Every wait is on a line of MAVProxy's output or on the
vehicle's state, with a time-out: nothing depends on how fast this machine is.

Not tested here: ``mode NAME``, which fails in MAVProxy with every PX4 vehicle (mavlink_bridge/README.md
says why and gives the ``long DO_SET_MODE`` line that works instead, tested below).
"""

from __future__ import annotations

import os
import queue
import re
import shutil
import subprocess
import sys
import threading
import time

import pytest

sys.path.insert(0, os.path.dirname(__file__))
from tedhr_fmu.orchestrator.host.frames import Home
from test_bridge_fences import (
    CIRCLE_EX,
    FENCE,
    MISSION,
    POLY_IN,
    RALLY,
    download,
    item,
    upload,
)
from test_bridge_helpers import BridgeThread, Gcs, M, free_port, write_wpl

MAVPROXY = shutil.which("mavproxy.py", path=os.path.dirname(sys.executable)) or shutil.which("mavproxy.py")
pytestmark = [pytest.mark.timeout(180),
              pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy is not installed (pip install -e '.[test]')")]
HOME = Home()


class MavProxy:
    """MAVProxy's console on a pipe: ``type`` a line, ``expect`` a line of its output (a regex)."""

    def __init__(self, port: int, cwd, *options: str) -> None:
        env = dict(os.environ, HOME=str(cwd))  # no ~/.mavinit.scr of whoever runs the tests
        self.proc = subprocess.Popen(
            [MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--nowait",
             "--default-modules=cmdlong,param,wp,fence,rally,arm,misc,signing", *options],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=cwd, env=env)
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip())

    def type(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout: float = 20.0) -> re.Match:
        """The first output line from now on matching ``pattern``; fails naming what was seen."""
        rx = re.compile(pattern)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                continue
            self.seen.append(line)
            m = rx.search(line)
            if m:
                return m
        raise AssertionError(f"MAVProxy printed no line matching {pattern!r} in {timeout} s; last lines: "
                             f"{self.seen[-15:]}")

    def close(self) -> None:
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        self.proc.kill()
        self.proc.wait(10)


@pytest.fixture
def rig(tmp_path):
    """(bridge, MAVProxy on the bridge's first endpoint, a pymavlink GCS on its second)."""
    mp_port, gcs_port = free_port(), free_port()
    bt = BridgeThread(speed=5.0, params_file=str(tmp_path / "params.json"),
                      endpoints=(f"udpout:127.0.0.1:{mp_port}", f"udpout:127.0.0.1:{gcs_port}")).__enter__()
    mp = MavProxy(mp_port, tmp_path)
    g = Gcs(gcs_port)
    try:
        g.wait_heartbeat()
        mp.expect(r"Received \d+ parameters", 60)  # MAVProxy has the vehicle and its parameter list
        yield bt, mp, g
    finally:
        mp.close()
        g.close()
        bt.__exit__(None, None, None)


def param(g: Gcs, name: str) -> float:
    g.mav.param_request_read_send(1, 1, name.encode(), -1)
    msg = g.recv("PARAM_VALUE", 3, lambda m: m.param_id == name)
    assert msg is not None, name
    return msg.param_value


def wait_count(g: Gcs, mission_type: int, n: int, timeout: float = 20.0) -> list[tuple]:
    """The vehicle's list of ``mission_type`` once it has ``n`` items (downloaded by the second GCS)."""
    end = time.monotonic() + timeout
    while True:
        try:
            items = download(g, mission_type)
        except AssertionError:  # no answer while MAVProxy's own transfer holds the vehicle's mission protocol
            if time.monotonic() > end:
                raise
            items = None
        if items is not None and len(items) == n or time.monotonic() > end:
            return items
        g.pump(0.2)


def test_param_show_and_set(rig):
    bt, mp, g = rig
    mp.type("param show TEDHR_CTRL")
    assert mp.expect(r"TEDHR_CTRL\s+(\S+)").group(1) == "1"  # an integer parameter reads as an integer
    mp.type("param set MPC_XY_CRUISE 3.5")
    end = time.monotonic() + 10
    while param(g, "MPC_XY_CRUISE") != 3.5 and time.monotonic() < end:
        g.pump(0.1)
    assert param(g, "MPC_XY_CRUISE") == 3.5 and bt.bridge.params["MPC_XY_CRUISE"] == 3.5
    mp.type("param set MPC_XY_CRUISE 1000")  # beyond its bound (10 m/s): the vehicle keeps its value
    g.pump(1.0)
    assert param(g, "MPC_XY_CRUISE") == 3.5


def test_fence_rally_and_wp_each_on_its_own(rig, tmp_path):
    """`fence addpoly` / `fence addcircle` / `rally add` at a `click` position, `wp load` of a QGC WPL
    file, then `fence clear` and `rally clear`: each list changes alone, as the second GCS sees it."""
    _bt, mp, g = rig
    path = tmp_path / "m.waypoints"
    write_wpl(path, HOME)
    mp.type(f"wp load {path}")
    mp.expect(r"Sent all 4 waypoints")
    assert [it[1] for it in wait_count(g, MISSION, 4)] == [16, 22, 16, 21]

    mp.type("fence list")
    mp.expect(r"Requesting 0 fence items")
    mp.type(f"click {HOME.lat:.7f} {HOME.lon:.7f}")
    mp.type("fence addpoly inc 50 4")  # a square-ish inclusion polygon of radius 50 m around home
    fence = wait_count(g, FENCE, 4)
    assert [it[1] for it in fence] == [POLY_IN] * 4 and all(it[2] == 4 for it in fence)
    ex_lat, ex_lon, _ = HOME.enu_to_geodetic([20.0, 0.0, 0.0])
    mp.type(f"click {ex_lat:.7f} {ex_lon:.7f}")
    mp.type("fence addcircle exc 5")
    fence = wait_count(g, FENCE, 5)
    assert fence[4][1] == CIRCLE_EX and fence[4][2] == 5.0
    assert abs(fence[4][6] - round(ex_lat * 1e7)) <= 1 and abs(fence[4][7] - round(ex_lon * 1e7)) <= 1

    mp.type("rally list")
    mp.expect(r"Requesting 0 rally items")
    r_lat, r_lon, _ = HOME.enu_to_geodetic([0.0, 10.0, 0.0])
    mp.type(f"click {r_lat:.7f} {r_lon:.7f}")
    mp.type("rally add 10")
    rally = wait_count(g, RALLY, 1)
    assert len(rally) == 1 and rally[0][1] == M.MAV_CMD_NAV_RALLY_POINT and rally[0][8] == 10.0

    # the vehicle enforces MAVProxy's fence: a mission with a waypoint in the exclusion circle is refused at
    # upload (and the mission MAVProxy loaded is kept)
    ack, _ = upload(g, [item(M.MAV_CMD_NAV_TAKEOFF, z=1.0), item(M.MAV_CMD_NAV_WAYPOINT, 20.0, 0.0, 1.0)])
    assert ack.type == M.MAV_MISSION_INVALID and len(download(g, MISSION)) == 4
    ack, _ = upload(g, [item(M.MAV_CMD_NAV_TAKEOFF, z=1.0), item(M.MAV_CMD_NAV_WAYPOINT, 20.0, 8.0, 1.0)])
    assert ack.type == M.MAV_MISSION_ACCEPTED  # beside it: accepted (the test's own upload, then MAVProxy's again)
    mp.type(f"wp load {path}")
    mp.expect(r"Sent all 4 waypoints")
    assert len(wait_count(g, MISSION, 4)) == 4

    mp.type("fence clear")
    mp.expect(r"MISSION_ACK: TYPE_FENCE: ACCEPTED")  # the ACK carries the request's mission type
    assert wait_count(g, FENCE, 0) == []
    assert len(download(g, RALLY)) == 1 and len(download(g, MISSION)) == 4
    mp.type("rally clear")
    mp.expect(r"MISSION_ACK: TYPE_RALLY: ACCEPTED")
    assert wait_count(g, RALLY, 0) == [] and len(download(g, MISSION)) == 4

    mp.type("wp list")  # MAVProxy downloads the mission it uploaded, untouched by the clears
    mp.expect(r"Requesting 4 waypoints")


def test_long_commands_arm_and_modes(rig):
    """`long DO_SET_MODE 1 4 3` (the line mavlink_bridge/README.md gives for `mode NAME`), `arm throttle`,
    `long NAV_TAKEOFF` and `long DO_SET_MODE 1 4 6` (land): the vehicle does each."""
    _bt, mp, g = rig
    mp.type("long DO_SET_MODE 1 4 3")
    mp.expect(r"COMMAND_ACK: DO_SET_MODE: ACCEPTED")
    mp.type("arm throttle")
    assert g.wait_armed(True, 20) is not None
    mp.type(f"long NAV_TAKEOFF 0 0 0 nan nan nan {HOME.alt + 2.0}")
    mp.expect(r"COMMAND_ACK: NAV_TAKEOFF: ACCEPTED")
    assert g.wait_position(lambda p: -p.z > 1.8, 30) is not None  # LOCAL_POSITION_NED: 2 m up
    mp.type("long DO_SET_MODE 1 4 6")
    mp.expect(r"COMMAND_ACK: DO_SET_MODE: ACCEPTED")
    assert g.wait_armed(False, 60) is not None  # landed and auto-disarmed


def test_signed_bridge_through_the_printed_mavproxy_line_and_mavsdk_behind_it(tmp_path):
    """`tedhr bridge --signing-key FILE --create-key --require-signing` prints `signing key PASSPHRASE`
    for MAVProxy: before it MAVProxy's `arm throttle` is refused (unanswered), after it the vehicle arms;
    a MAVSDK 4.x script on MAVProxy's unsigned `--out` port (MAVSDK has no signing call) flies through
    it, MAVProxy signing what it forwards (docs/security.md)."""
    import re
    import signal
    mavsdk = pytest.importorskip("mavsdk", minversion="4")
    from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.telemetry import Telemetry
    assert mavsdk
    key, port, sdk_port = tmp_path / "tedhr.key", free_port(), free_port()
    bridge = subprocess.Popen([sys.executable, "-m", "tedhr_fmu.mavlink_bridge", "--backend", "inprocess",
                               "--signing-key", str(key), "--create-key", "--require-signing", "--speed", "4",
                               "--endpoint", f"udpout:127.0.0.1:{port}", "--params", str(tmp_path / "p.json")],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    mp = m = None
    try:
        lines = [bridge.stderr.readline() for _ in range(2)]
        phrase = re.search(r"MAVProxy:\s+signing key (\S+)", lines[1]).group(1)
        mp = MavProxy(port, tmp_path, f"--out=udpout:127.0.0.1:{sdk_port}", "--source-system=245",
                      "--source-component=190")  # MAVSDK's ids: it takes only the answers addressed to it
        mp.expect(r"Detected vehicle 1:1", 60)  # the bridge's signed frames are readable without the key
        mp.type("arm throttle")
        with pytest.raises(AssertionError):
            mp.expect(r"COMMAND_ACK: COMPONENT_ARM_DISARM", 3)  # unsigned: refused, never answered
        mp.type(f"signing key {phrase}")  # the printed line
        mp.expect(r"Setup signing key")
        mp.type("arm throttle")
        mp.expect(r"COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED")
        mp.type("disarm")
        mp.expect(r"COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED")
        m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        assert m.add_any_connection(f"udpin://127.0.0.1:{sdk_port}") == ConnectionResult.SUCCESS
        system = m.first_autopilot(60.0)
        assert system is not None
        action, telemetry = Action(system), Telemetry(system)
        end = time.monotonic() + 30
        while not telemetry.health().is_armable and time.monotonic() < end:
            time.sleep(0.05)  # polling telemetry, not waiting for an event
        action.arm()  # raises unless the vehicle answers ACCEPTED
        end = time.monotonic() + 20
        while not telemetry.armed() and time.monotonic() < end:
            time.sleep(0.05)
        assert telemetry.armed()
        action.disarm()
    finally:
        if m is not None:
            m.destroy()
        if mp is not None:
            mp.close()
        bridge.send_signal(signal.SIGINT)
        bridge.communicate(timeout=60)
