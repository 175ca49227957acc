"""A real third-party ground station, MAVProxy, against `tedhr bridge` over UDP on loopback.

MAVProxy detects the vehicle by its heartbeat, decodes PX4's custom modes, fetches the whole
parameter list, sets a gain, arms and takes off (PX4 semantics: the take-off altitude is
AMSL, home is at 488 m, so `takeoff 489` is 1 m above home); the telemetry log MAVProxy
writes shows the vehicle at NED z = -1 m.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

MAVPROXY = Path(sys.executable).parent / "mavproxy.py"
pytestmark = [pytest.mark.skipif(not MAVPROXY.exists() and shutil.which("mavproxy.py") is None,
                                 reason="MAVProxy not installed (pip install MAVProxy)"),
              pytest.mark.timeout(120)]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_mavproxy_params_arm_takeoff(tmp_path):
    port = free_udp_port()
    bridge = subprocess.Popen([sys.executable, "-m", "mavlink_bridge", "--backend", "inprocess",
                               "--endpoint", f"udpout:127.0.0.1:{port}", "--duration", "60",
                               "--params", str(tmp_path / "params.json")],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    script = ("sleep 8; echo 'param set HC_K_PP 30'; sleep 2; echo 'param show HC_K_PP'; sleep 1; "
              "echo 'arm throttle'; sleep 3; echo 'takeoff 489'; sleep 12")
    try:
        feeder = subprocess.Popen(["bash", "-c", script], stdout=subprocess.PIPE)
        mp = subprocess.run([str(MAVPROXY), f"--master=udpin:127.0.0.1:{port}",
                             "--default-modules=param,mode,cmdlong,arm", f"--state-basedir={tmp_path}",
                             f"--logfile={tmp_path / 'mav.tlog'}"], stdin=feeder.stdout,
                            capture_output=True, text=True, timeout=60)
        feeder.wait(timeout=10)
    finally:
        bridge.terminate()
        bridge.wait(timeout=20)
    out = mp.stdout + mp.stderr
    assert "Detected vehicle 1:1" in out and "Mode LOITER" in out      # PX4 AUTO.LOITER decoded
    params = (tmp_path / "mav.parm").read_text().split("\n")
    assert len([p for p in params if p.strip()]) >= 30 and any(p.startswith("MIS_TAKEOFF_ALT") for p in params)
    assert "HC_K_PP          30.0" in out                                 # set, echoed, read back
    assert "COMPONENT_ARM_DISARM: ACCEPTED" in out
    assert "NAV_TAKEOFF: ACCEPTED" in out and "Mode TAKEOFF" in out
    from pymavlink import mavutil
    log = mavutil.mavlink_connection(str(tmp_path / "mav.tlog"))
    z = []
    while (m := log.recv_match(type="LOCAL_POSITION_NED")) is not None:
        z.append(m.z)
    assert min(z) < -0.95 and z[-1] == pytest.approx(-1.0, abs=0.05)
