"""Requests held for the step, coalesced: what keeps a flood from taking the control loop's time.

A ground station may repeat a request (a retransmission, a script in a loop, a 65 KB datagram of
1,477 REQUEST_MESSAGE): answering each copy costs the loop a reply each, and the steps fall behind
real time. Idempotent requests are therefore held in an :class:`Inbox` instead of handled at once,
one entry per request (the link, the sender, the request and its arguments): a copy that arrives while
an entry waits replaces it, so each distinct request is answered once per step, and a PARAM_SET is
applied with the last value sent for that parameter. At the end of each step's serving window the
loop hands what is held to its handlers, oldest first, for ``DRAIN_BUDGET`` of wall time (and at least
``MIN_PER_STEP`` entries, so nothing starves); what is left waits for the next step, nothing is
dropped until ``MAX_HELD`` distinct requests wait.
Everything else (commands that act, set-points, missions, HIL states, heartbeats) is handled at once,
after what its sender asked before it (so a PARAM_SET still precedes the TAKEOFF sent after it).
"""

from __future__ import annotations

import time
from typing import Any, Callable

from .link import mavlink as M
from .param_service import param_name

DRAIN_BUDGET = 0.002
"""[s] wall time a step gives the held requests after its serving window (a fifth of a 100 Hz step)."""
MIN_PER_STEP = 8
"""Held requests handed on every step even past the deadline, so that a loop always behind still answers."""
MAX_HELD = 4096
"""Distinct held requests; a new one beyond this is dropped (counted in ``dropped``)."""

_IDEMPOTENT_COMMANDS = frozenset({M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                                  M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAV_CMD_SET_MESSAGE_INTERVAL,
                                  M.MAV_CMD_REQUEST_PROTOCOL_VERSION})


_HELD = frozenset({"COMMAND_LONG", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "PARAM_SET"})


def _sender(link: Any, m) -> tuple:
    return id(link), m.get_srcSystem(), m.get_srcComponent()


def request_key(link: Any, m) -> tuple | None:
    """The entry of a request that may be held and coalesced, or None for a message handled at once
    (decided on the type first: the lockstep's two messages a step cost one set lookup)."""
    kind = m.get_type()
    if kind not in _HELD:
        return None
    if kind == "COMMAND_LONG":
        if m.command not in _IDEMPOTENT_COMMANDS:
            return None
        return (*_sender(link, m), kind, m.command, m.param1, m.param2, m.param3, m.param4, m.param5, m.param6,
                m.param7)
    if kind == "PARAM_REQUEST_READ":
        return (*_sender(link, m), kind, param_name(m.param_id), m.param_index)
    # PARAM_SET: one entry per parameter, the last value sent is the one applied; PARAM_REQUEST_LIST: one
    return (*_sender(link, m), kind, param_name(m.param_id)) if kind == "PARAM_SET" else (*_sender(link, m), kind)


class Inbox:
    """The held requests of the bridge's links (module docstring)."""

    def __init__(self) -> None:
        self.held: dict[tuple, tuple[Any, Any]] = {}
        self.coalesced = 0   # copies that replaced a waiting entry (answered once instead)
        self.dropped = 0     # distinct requests beyond MAX_HELD

    def hold(self, link: Any, m) -> bool:
        """Keep ``m`` for :meth:`drain` when it is a request that may wait; False: handle it now."""
        key = request_key(link, m)
        if key is None:
            return False
        if key in self.held:
            self.coalesced += 1
            self.held[key] = (link, m)  # keeps its place in the order, with the newest copy
        elif len(self.held) < MAX_HELD:
            self.held[key] = (link, m)
        else:
            self.dropped += 1
        return True

    def drain_sender(self, link: Any, m, handle: Callable[[Any, Any], None]) -> None:
        """Before ``m`` is handled at once: hand on what its sender asked earlier, so that a PARAM_SET
        still comes before the TAKEOFF that follows it (order per sender is kept; copies stay coalesced)."""
        if not self.held:
            return
        sender = _sender(link, m)
        for key in [k for k in self.held if k[:3] == sender]:
            handle(*self.held.pop(key))

    def drain(self, handle: Callable[[Any, Any], None], deadline: float) -> None:
        """Hand held requests to ``handle(link, m)``, oldest first, until ``deadline`` (perf_counter)
        and at least MIN_PER_STEP of them."""
        n = 0
        while self.held and (n < MIN_PER_STEP or time.perf_counter() < deadline):
            key = next(iter(self.held))
            link, m = self.held.pop(key)
            handle(link, m)
            n += 1
