"""TIMESYNC (mavlink.io "Time Synchronization"): requests are answered, the vehicle asks nothing.

A request has tc1 = 0; the answer carries tc1 = the vehicle's time [ns] (here sim time, the
clock every message is stamped with) and ts1 echoed, so that the requester can estimate the
round trip and the offset between the clocks. Answers (tc1 != 0) are ignored.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .link import mavlink as M

if TYPE_CHECKING:  # annotations only: the bridge imports this module
    from .bridge import Bridge


class Timesync:
    """Answers TIMESYNC requests with ``bridge``'s sim time."""

    def __init__(self, bridge: Bridge) -> None:
        self.bridge = bridge

    def on_timesync(self, link, m, wall) -> None:
        if m.tc1 == 0:
            self.bridge.out.send(M.MAVLink_timesync_message(int(self.bridge.t * 1e9), m.ts1), link)
