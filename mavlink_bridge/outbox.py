"""What the bridge sends: one message to one link or to all, STATUSTEXT and COMMAND_ACK.

Every service answers through an :class:`Outbox` over the bridge's links, so that a reply goes
back on the link the request came in on, and broadcasts (telemetry, HEARTBEAT, a changed
PARAM_VALUE) go out on every endpoint.
"""

from __future__ import annotations

from .link import Link, mavlink as M


class Outbox:
    """Sends on ``links`` (the bridge's list, shared: endpoints opened later are included)."""

    def __init__(self, links: list[Link]) -> None:
        self.links = links

    def send(self, msg, link: Link | None = None) -> None:
        """``msg`` on ``link``, or on every link when ``link`` is None."""
        for lk in ([link] if link is not None else self.links):
            lk.send(msg)

    def statustext(self, severity: int, text: str, link: Link | None = None) -> None:
        """STATUSTEXT: MAVLink's text field is 50 ASCII characters, longer texts are cut (no chunking)."""
        self.send(M.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:50]), link)

    def ack(self, link: Link, m, command: int, result: int) -> None:
        """COMMAND_ACK of ``command`` with ``result``, addressed to the sender of ``m``."""
        self.send(M.MAVLink_command_ack_message(command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()),
                  link)
