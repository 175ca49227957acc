"""Offboard flight with MAVSDK 4.x (``pip install "mavsdk>=4,<5"``, tested with 4.1.0) against the
TedHR bridge (or any PX4 vehicle).

    tedhr bridge &                                    # sends to udp 14550 and 14540
    python mavlink_bridge/examples/mavsdk_offboard.py [udpin://0.0.0.0:14540]

mavsdk 4.x is the native MAVSDK library (no mavsdk_server, no gRPC); ``mavsdk`` is its
synchronous API (blocking calls, callbacks), ``mavsdk.asyncio`` the same with ``await``. A
``System`` is not constructed: a ``Mavsdk`` instance discovers it (``first_autopilot``) and the
plugins take it (``Action(system)``, ``Telemetry(system)``, ...).

Arms, takes off to 1 m, flies a 1 m square in OFFBOARD (NED: north, east, down; yaw from North),
holds a tilted attitude while hovering (the TedHR is fully actuated), and lands.
"""

from __future__ import annotations

import math
import sys
import time

from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import Attitude, Offboard, PositionNedYaw
from mavsdk.plugins.telemetry import LandedState, Telemetry


def wait_for(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            sys.exit(f"timed out waiting for {what}")
        time.sleep(0.02)


def main(url: str = "udpin://0.0.0.0:14540") -> None:
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    if sdk.add_any_connection(url) != ConnectionResult.SUCCESS:
        sys.exit(f"cannot listen on {url}")
    print("waiting for a vehicle on", url, flush=True)
    system = sdk.first_autopilot(60.0)
    if system is None:
        sys.exit("no vehicle")
    action, telemetry, offboard = Action(system), Telemetry(system), Offboard(system)

    def at(n: float, e: float, d: float, tol: float = 0.05) -> bool:
        p = telemetry.position_velocity_ned().position
        return abs(p.north_m - n) < tol and abs(p.east_m - e) < tol and abs(p.down_m - d) < tol

    wait_for(lambda: telemetry.health().is_armable, 30, "the vehicle to be armable")
    action.set_takeoff_altitude(1.0)  # MIS_TAKEOFF_ALT
    action.arm()
    action.takeoff()
    wait_for(lambda: at(0.0, 0.0, -1.0), 60, "take-off")
    print("hovering at 1 m", flush=True)

    offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -1.0, 0.0))  # a set-point before start (PX4 rule)
    offboard.start()
    for n, e in ((1.0, 0.0), (1.0, 1.0), (0.0, 1.0), (0.0, 0.0)):
        yaw = math.degrees(math.atan2(e, n)) if (n, e) != (0.0, 0.0) else 0.0
        offboard.set_position_ned(PositionNedYaw(n, e, -1.0, yaw))
        wait_for(lambda: at(n, e, -1.0, 0.03), 60, f"corner ({n}, {e})")
        print(f"corner north {n} east {e}", flush=True)

    offboard.set_attitude(Attitude(5.0, -4.0, 30.0, 0.5))  # roll, pitch, yaw [deg]; thrust ignored
    wait_for(lambda: abs(telemetry.attitude_euler().roll_deg - 5.0) < 0.5, 60, "the tilted attitude")
    print("holding roll 5, pitch -4, yaw 30 deg at the same position", flush=True)
    offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.5))
    wait_for(lambda: abs(telemetry.attitude_euler().roll_deg) < 0.5, 60, "level")
    offboard.stop()

    action.land()
    wait_for(lambda: telemetry.landed_state() == LandedState.ON_GROUND, 60, "touch-down")
    wait_for(lambda: not telemetry.armed(), 30, "auto-disarm")
    print("landed and disarmed", flush=True)
    sdk.destroy()


if __name__ == "__main__":
    main(*sys.argv[1:2])
