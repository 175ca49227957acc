"""The MAVLink parameter protocol (mavlink.io "Parameter Protocol") over the :class:`ParamStore`.

- PARAM_REQUEST_LIST: every parameter as PARAM_VALUE (param_index, param_count), paced by the
  loop (:meth:`ParamService.send_queued`, 12 per call) so that a full list never costs a step;
  a new request from a link restarts that link's list.
- PARAM_REQUEST_READ: by param_index when it is valid, else by name; an unknown name gets a
  STATUSTEXT.
- PARAM_SET: stored only when the store accepts it (validation, controller probe and
  re-configuration, :meth:`ParamStore.set`); in every case the parameter's PARAM_VALUE goes out
  on all links, the unchanged value when refused (mavlink.io: the current value when a write
  fails), plus a STATUSTEXT naming the reason. Integer parameters travel byte-wise (PX4,
  MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); an integer sent as a whole REAL32 is accepted,
  a REAL32 parameter sent as another type is refused.

The store itself (the table, bounds, atomic sets, the writer thread) is :mod:`.parameters`.
"""

from __future__ import annotations

from typing import Callable

from tedhr_fmu.params import ParameterError

from .link import Link, mavlink as M
from .parameters import PARAM_TYPE_REAL32, ParamStore, decode_value
from .ports import Sender

PARAMS_PER_CALL = 12
"""PARAM_VALUEs of a list sent per :meth:`ParamService.send_queued` (once per loop step)."""


def param_name(raw) -> str:
    """A param_id field (16 chars, NUL-padded when shorter) as a name."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0].strip()


class ParamService:
    """PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET against ``params``, answered on ``out``."""

    RUN_GROUPS = frozenset({"ctrl", "fc", "hc", "vehicle"})
    RUN_NAMES = frozenset({"TEDHR_SCENARIO"})
    """Parameters that change what a HIL run flies: the controller, its gains, the vehicle it models (the
    groups) and the reference (TEDHR_SCENARIO, in the bridge group)."""

    def __init__(self, params: ParamStore, out: Sender, lockstep_link: Callable[[], Link | None] | None = None) -> None:
        self.params = params
        self.out = out
        self.queue: list[tuple[Link, int]] = []   # (link, index) of the lists still to send
        self.lockstep_link = lockstep_link or (lambda: None)  # the HIL simulator's link, once attached

    def value(self, i: int):
        """PARAM_VALUE of parameter ``i`` (its wire value: integers byte-wise)."""
        d = self.params.defs[i]
        return M.MAVLink_param_value_message(d.name.encode(), self.params.wire_value(d.name), d.mav_type,
                                             len(self.params.defs), i)

    def on_request_list(self, link, m, wall) -> None:
        self.queue = [e for e in self.queue if e[0] is not link]
        self.queue += [(link, i) for i in range(len(self.params.defs))]

    def on_request_read(self, link, m, wall) -> None:
        name = param_name(m.param_id)
        if 0 <= m.param_index < len(self.params.defs):
            self.out.send(self.value(m.param_index), link)
        elif name in self.params.index:
            self.out.send(self.value(self.params.index[name]), link)
        else:
            self.out.statustext(M.MAV_SEVERITY_WARNING, f"unknown parameter {name}"[:50], link)

    def on_set(self, link, m, wall) -> None:
        name = param_name(m.param_id)
        if name not in self.params.index:
            self.out.statustext(M.MAV_SEVERITY_WARNING, f"PARAM_SET: unknown parameter {name}"[:50], link)
            return
        d = self.params.by_name[name]
        ptype = int(m.param_type)
        value = decode_value(m.param_value, ptype)  # byte-wise integers (PX4); REAL32 as is
        sim = self.lockstep_link()
        if sim is not None and link is not sim and (d.group in self.RUN_GROUPS or name in self.RUN_NAMES):
            # a HIL client is attached: what it flies changes only on its own link (its peer alone is heard
            # there), so a run it reports as HC cannot silently fly FC
            self.out.statustext(M.MAV_SEVERITY_WARNING, f"{name} refused: a HIL client is attached"[:50], link)
            self.out.send(self.value(self.params.index[name]), link)
            return
        try:
            if not d.integer and ptype != PARAM_TYPE_REAL32:
                raise ParameterError(f"{name} is a REAL32 parameter, sent as type {ptype}")
            self.params.set(name, value)
        except ParameterError as e:  # refused: nothing stored, nothing applied
            self.out.statustext(M.MAV_SEVERITY_WARNING, f"{name} refused: {e}"[:50], link)
            if len(str(e)) > 40:
                self.out.statustext(M.MAV_SEVERITY_INFO, str(e)[-50:], link)
        self.out.send(self.value(self.params.index[name]))

    def send_queued(self) -> None:
        """The next PARAMS_PER_CALL PARAM_VALUEs of the pending lists, each on its link."""
        for _ in range(min(len(self.queue), PARAMS_PER_CALL)):
            link, i = self.queue.pop(0)
            self.out.send(self.value(i), link)

    def report_save_error(self) -> None:
        """The writer thread failed to save the file: say so once (the values stay applied)."""
        if self.params.save_error is not None:
            self.out.statustext(M.MAV_SEVERITY_WARNING, f"params file: {self.params.save_error}"[:50])
            self.params.save_error = None
