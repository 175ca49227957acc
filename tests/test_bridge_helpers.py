"""Test helpers for the MAVLink bridge: a pymavlink ground station and a bridge in a thread.

Everything on 127.0.0.1, free ports, bounded waits (no test can hang).
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from tedhr_fmu.mavlink_bridge.bridge import Bridge, BridgeConfig  # noqa: E402
from tedhr_fmu.mavlink_bridge.flight import custom_mode, decode_custom_mode  # noqa: E402

M = mavutil.mavlink
HOME_ALT = 488.0


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class BridgeThread:
    """A Bridge serving ``udpout:127.0.0.1:<gcs port>`` in a daemon thread."""

    def __init__(self, speed: float = 5.0, wall_limit: float = 120.0, **cfg) -> None:
        self.gcs_port = free_port()
        endpoints = cfg.pop("endpoints", (f"udpout:127.0.0.1:{self.gcs_port}",))
        self.bridge = Bridge(BridgeConfig(endpoints=endpoints, speed=speed, **cfg))
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.bridge.run, kwargs={"stop": self.stop, "wall_limit": wall_limit},
                                       daemon=True)

    def __enter__(self) -> "BridgeThread":
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(5.0)
        self.bridge.close()
        assert not self.thread.is_alive()


class Gcs:
    """A minimal ground station: heartbeats, waits, commands, set-point streaming."""

    def __init__(self, port: int, key: bytes | None = None, sysid: int = 255, compid: int = 190,
                 url: str | None = None) -> None:
        self.conn = mavutil.mavlink_connection(url or f"udpin:127.0.0.1:{port}", source_system=sysid,
                                               source_component=compid)
        self.conn.mav.robust_parsing = True
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)
        self.mav = self.conn.mav
        self.last: dict[str, object] = {}
        self.counts: dict[str, int] = {}  # messages received per type
        self.texts: list[str] = []
        self.stream = None          # callable sending the current set-point, called at ~20 Hz
        self.heartbeats = True
        self._next_hb = 0.0
        self._next_sp = 0.0

    def close(self) -> None:
        self.conn.close()

    def _tick(self) -> None:
        now = time.monotonic()
        if self.heartbeats and now >= self._next_hb:
            self._next_hb = now + 0.25
            self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if self.stream is not None and now >= self._next_sp:
            self._next_sp = now + 0.05
            self.stream()

    def recv(self, types=None, timeout: float = 5.0, cond=None):
        """The next message of ``types`` (str or list) satisfying ``cond``, else None."""
        if isinstance(types, str):
            types = [types]
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self._tick()
            m = self.conn.recv_match(blocking=True, timeout=0.02)
            if m is None:
                continue
            t = m.get_type()
            if t == "BAD_DATA":
                continue
            self.last[t] = m
            self.counts[t] = self.counts.get(t, 0) + 1
            if t == "STATUSTEXT":
                self.texts.append(m.text)
            if (types is None or t in types) and (cond is None or cond(m)):
                return m
        return None

    def pump(self, seconds: float) -> None:
        self.recv("__none__", timeout=seconds)

    def wait_heartbeat(self, timeout: float = 10.0):
        return self.recv("HEARTBEAT", timeout, lambda m: m.get_srcSystem() == 1)

    def command(self, cmd: int, *params: float, timeout: float = 3.0, target: int = 1):
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(target, 1, cmd, 0, *p)
        ack = self.recv("COMMAND_ACK", timeout, lambda m: m.command == cmd)
        return None if ack is None else ack.result

    def command_int(self, cmd: int, frame: int, p1=0.0, p2=0.0, p3=0.0, p4=0.0, x=0, y=0, z=0.0, timeout=3.0):
        self.mav.command_int_send(1, 1, frame, cmd, 0, 0, p1, p2, p3, p4, x, y, z)
        ack = self.recv("COMMAND_ACK", timeout, lambda m: m.command == cmd)
        return None if ack is None else ack.result

    def set_mode(self, main: int, sub: int = 0):
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def wait_mode(self, main: int, sub: int = 0, timeout: float = 10.0):
        cm = custom_mode(main, sub)
        return self.recv("HEARTBEAT", timeout, lambda m: m.get_srcSystem() == 1 and m.custom_mode == cm)

    def wait_armed(self, armed: bool, timeout: float = 10.0):
        return self.recv("HEARTBEAT", timeout, lambda m: m.get_srcSystem() == 1 and
                         bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) == armed)

    def wait_position(self, cond, timeout: float = 15.0):
        return self.recv("LOCAL_POSITION_NED", timeout, cond)

    def position_target(self, x=math.nan, y=math.nan, z=math.nan, yaw=math.nan, vx=math.nan, vy=math.nan,
                        vz=math.nan):
        """SET_POSITION_TARGET_LOCAL_NED with the type_mask derived from which fields are NaN."""
        mask = 0
        vals = [x, y, z, vx, vy, vz, 0.0, 0.0, 0.0]
        for i, v in enumerate(vals[:6]):
            if not math.isfinite(v):
                mask |= 1 << i
                vals[i] = 0.0
        mask |= 64 | 128 | 256
        if not math.isfinite(yaw):
            mask |= 1024
            yaw = 0.0
        mask |= 2048
        self.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, *vals, yaw, 0.0)


def write_wpl(path, home) -> None:
    """A QGC WPL 110 file as MAVProxy's `wp save` writes it: row 0 home (frame 0, AMSL), then a take-off
    to 1 m, a waypoint 1 m East and 1 m North of home at 1 m, a landing."""
    lat, lon, _ = home.enu_to_geodetic([1.0, 1.0, 0.0])
    path.write_text("QGC WPL 110\n"
                    f"0\t1\t0\t16\t0\t0\t0\t0\t{home.lat:.8f}\t{home.lon:.8f}\t{home.alt:.6f}\t1\n"
                    f"1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t1.000000\t1\n"
                    f"2\t0\t3\t16\t0\t0\t0\t0\t{lat:.8f}\t{lon:.8f}\t1.000000\t1\n"
                    f"3\t0\t3\t21\t0\t0\t0\t0\t0\t0\t0\t1\n")


def mode_of(hb) -> tuple[int, int]:
    return decode_custom_mode(hb.custom_mode)


@pytest.fixture
def bridge_gcs(tmp_path):
    """``make(speed=5, key=None, gcs_key=None, **BridgeConfig fields) -> (BridgeThread, Gcs)``: a
    running bridge (parameter file in tmp_path unless given) and a GCS on its endpoint, both
    closed after the test. Test modules import this fixture."""
    made = []

    def make(speed=5.0, key=None, gcs_key=None, **cfg):
        cfg.setdefault("params_file", str(tmp_path / "params.json"))
        bt = BridgeThread(speed=speed, signing_key=key, **cfg).__enter__()
        g = Gcs(bt.gcs_port, key=gcs_key)
        made.append((bt, g))
        return bt, g

    yield make
    for bt, g in made:
        g.close()
        bt.__exit__(None, None, None)


__all__ = ["BridgeThread", "Gcs", "free_port", "mode_of", "write_wpl", "M", "HOME_ALT", "bridge_gcs"]
