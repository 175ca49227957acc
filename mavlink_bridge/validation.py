"""What the command, mission and offboard services refuse, and how they say it.

A refused command, set-point or mission item raises :class:`Refused` with a text for the
STATUSTEXT; each service turns it into its protocol's answer (COMMAND_ACK DENIED, MISSION_ACK
with the refusal's code, or a STATUSTEXT plus a COMMAND_ACK on the message id for set-points). The
uploaded fence's checks are :mod:`.fence`'s.
"""

from __future__ import annotations

import math

import numpy as np

from .link import mavlink as M
from .parameters import ParamStore

# altitude frames: above home, or above mean sea level (home.alt AMSL is 0 m above home)
RELATIVE_FRAMES = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
AMSL_FRAMES = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)


class Refused(Exception):
    """A command or set-point refused; the text goes out as STATUSTEXT. ``code``: the MAV_MISSION_RESULT
    a mission upload answers with (None: the service's default)."""

    def __init__(self, text: str, code: int | None = None) -> None:
        super().__init__(text)
        self.code = code


def finite(x) -> bool:
    """True for a finite number; False for NaN, inf and anything that is not a number."""
    try:
        return math.isfinite(float(x))
    except (TypeError, ValueError):
        return False


def check_geofence(params: ParamStore, p_enu: np.ndarray) -> None:
    """Refused unless ``p_enu`` (above home) is within PX4's cylindrical geofence: at most
    GF_MAX_HOR_DIST from home horizontally, between 0 and GF_MAX_VER_DIST in height."""
    if np.hypot(p_enu[0], p_enu[1]) > params["GF_MAX_HOR_DIST"]:
        raise Refused(f"set-point {np.hypot(p_enu[0], p_enu[1]):.0f} m from home > GF_MAX_HOR_DIST")
    if not (0.0 <= p_enu[2] <= params["GF_MAX_VER_DIST"]):
        raise Refused(f"set-point altitude {p_enu[2]:.1f} m outside [0, GF_MAX_VER_DIST]")
