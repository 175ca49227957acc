"""TIMESYNC (mavlink.io "Time Synchronization"): requests are answered, the vehicle asks nothing.

A request has tc1 = 0; the answer carries tc1 = the vehicle's time [ns] (here sim time, the
clock every message is stamped with) and ts1 echoed, so that the requester can estimate the
round trip and the offset between the clocks. Answers (tc1 != 0) are ignored.
"""

from __future__ import annotations

from .link import mavlink as M
from .ports import Clock, Sender


class Timesync:
    """Answers TIMESYNC requests on ``out`` with the sim time of ``clock``."""

    def __init__(self, out: Sender, clock: Clock) -> None:
        self.out = out
        self.clock = clock

    def on_timesync(self, link, m, wall) -> None:
        if m.tc1 == 0:
            self.out.send(M.MAVLink_timesync_message(int(self.clock() * 1e9), m.ts1), link)
