"""Offboard flight with pymavlink against the TedHR bridge (or any PX4 vehicle).

    python -m tedhr_fmu.mavlink_bridge --speed 1 &          # sends to udp 14550 and 14540
    python mavlink_bridge/examples/offboard.py    # listens on udp 14540 (MAVSDK's port)

Arms, takes off to MIS_TAKEOFF_ALT, streams LOCAL_NED position set-points at 20 Hz
(a 1 m square, yaw following), then a tilted attitude held while hovering (the TedHR is
fully actuated: attitude and position are independent), and lands. NED frame: x North,
y East, z Down; yaw from North, clockwise.
"""

import math
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

M = mavutil.mavlink
URL = sys.argv[1] if len(sys.argv) > 1 else "udpin:0.0.0.0:14540"

g = mavutil.mavlink_connection(URL, source_system=255, source_component=190)
print("waiting for a heartbeat on", URL)
hb = g.wait_heartbeat(timeout=30)
if hb is None:
    sys.exit("no vehicle")
tgt = (g.target_system, g.target_component)
print("vehicle", tgt, "type", hb.type, "autopilot", hb.autopilot)
last_hb = 0.0


def tick():
    global last_hb
    if time.monotonic() - last_hb > 0.5:
        g.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        last_hb = time.monotonic()


def command(cmd, *p):
    p = list(p) + [0.0] * (7 - len(p))
    g.mav.command_long_send(*tgt, cmd, 0, *p)
    ack = g.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
    print(f"command {cmd}: {'no ack' if ack is None else ack.result}")
    return ack is not None and ack.result == M.MAV_RESULT_ACCEPTED


def position(x, y, z, yaw):
    mask = 0b100111111000  # use position and yaw; ignore velocity, acceleration, yaw rate
    g.mav.set_position_target_local_ned_send(0, *tgt, M.MAV_FRAME_LOCAL_NED, mask, x, y, z, 0, 0, 0, 0, 0, 0,
                                             yaw, 0)


def attitude(roll, pitch, yaw):
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    q = [cy * cp * cr + sy * sp * sr, cy * cp * sr - sy * sp * cr, cy * sp * cr + sy * cp * sr,
         sy * cp * cr - cy * sp * sr]
    g.mav.set_attitude_target_send(0, *tgt, 0b00000111, q, 0, 0, 0, 0.5)  # rates ignored; thrust unused


def fly(seconds, send):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        tick()
        send()
        m = g.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.05)
        if m is not None and int(time.monotonic() * 2) % 4 == 0:
            print(f"  NED x {m.x:6.2f} y {m.y:6.2f} z {m.z:6.2f}", end="\r")
    print()


command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)  # NaN: MIS_TAKEOFF_ALT
fly(6, lambda: None)
fly(0.5, lambda: position(0, 0, -1, 0))                        # stream before switching (PX4 rule)
command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6)  # PX4 main mode 6: OFFBOARD
for x, y in ((1, 0), (1, 1), (0, 1), (0, 0)):
    fly(4, lambda: position(x, y, -1, math.atan2(y, x)))
fly(5, lambda: (position(0, 0, -1, 0), attitude(math.radians(5), math.radians(-3), 0)))
command(M.MAV_CMD_NAV_LAND)
fly(8, lambda: None)
print("done")
