"""PX4's flight modes and MAVLink's landed states: the words the flight logic and the wire share.

The flight logic (:mod:`.flight`) keeps its mode as PX4's (main, sub) pair; HEARTBEAT carries it
as ``custom_mode`` (:func:`custom_mode`) and MAV_CMD_DO_SET_MODE asks for one the same way
(:func:`decode_custom_mode`). :mod:`.flight` re-exports every name here.
"""

from __future__ import annotations

# PX4 custom modes (px4_custom_mode.h): main mode in byte 2, sub mode in byte 3.
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 5, 6, 7
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6
HOLD = (MAIN_AUTO, SUB_LOITER)
MODE_NAMES = {(MAIN_MANUAL, 0): "MANUAL", (MAIN_ALTCTL, 0): "ALTCTL", (MAIN_POSCTL, 0): "POSCTL",
              (MAIN_ACRO, 0): "ACRO", (MAIN_OFFBOARD, 0): "OFFBOARD", (MAIN_STABILIZED, 0): "STABILIZED",
              (MAIN_AUTO, SUB_READY): "AUTO.READY", (MAIN_AUTO, SUB_TAKEOFF): "AUTO.TAKEOFF",
              (MAIN_AUTO, SUB_LOITER): "AUTO.LOITER", (MAIN_AUTO, SUB_MISSION): "AUTO.MISSION",
              (MAIN_AUTO, SUB_RTL): "AUTO.RTL", (MAIN_AUTO, SUB_LAND): "AUTO.LAND"}

# MAV_LANDED_STATE
LANDED_UNDEFINED, ON_GROUND, IN_AIR, TAKING_OFF, LANDING = 0, 1, 2, 3, 4
FORCE_DISARM_MAGIC = 21196


def custom_mode(main: int, sub: int = 0) -> int:
    return ((main & 0xFF) << 16) | ((sub & 0xFF) << 24)


def decode_custom_mode(cm: int) -> tuple[int, int]:
    return (int(cm) >> 16) & 0xFF, (int(cm) >> 24) & 0xFF


def mode_name(mode: tuple[int, int]) -> str:
    return MODE_NAMES.get(mode, MODE_NAMES.get((mode[0], 0), f"{mode}"))
