"""The MAVLink wire as the HIL lockstep speaks it, shared by the bridge and the HIL client.

What both ends of a lockstep need and nothing of the bridge's services: MAVLink 2 (``MAVLINK20=1``
before pymavlink is imported, the common dialect), endpoint URLs (:func:`parse_endpoint`), a
datagram's messages (:func:`frames_of`, :func:`decode_datagram` with a
:class:`~tedhr_fmu.orchestrator.host.table_decoder.TableDecoder`), the wait for a lockstep peer
(:class:`LockstepWait`), and PX4's byte-wise encoding of integer parameters in PARAM_VALUE /
PARAM_SET (:func:`encode_value`, :func:`decode_value`) with the controller and scenario names the
bridge's ``TEDHR_CTRL`` and ``TEDHR_SCEN`` parameters index.
"""

from __future__ import annotations

import os
import select
import socket
import struct
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from .table_decoder import TableDecoder  # noqa: E402

mavlink = mavutil.mavlink

CONTROLLERS = ("fc", "hc", "hcplus")
"""The controllers by the index of the ``TEDHR_CTRL`` parameter."""
SCENARIOS = ("steps", "ramps", "level")
"""The attitude schedules by the index of the ``TEDHR_SCEN`` parameter."""

# MAV_PARAM_TYPE values (common.xml) and the struct format of each integer type
PARAM_TYPE_REAL32 = 9
PARAM_TYPE_INT32 = 6
_INT_FORMATS = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}  # UINT8 .. INT32


def encode_value(value: float, param_type: int) -> float:
    """The float carried in PARAM_VALUE.param_value: byte-wise for integer types (as PX4)."""
    if param_type == PARAM_TYPE_REAL32:
        return float(value)
    fmt = _INT_FORMATS[param_type]
    raw = struct.pack(fmt, int(value)).ljust(4, b"\0")
    return struct.unpack("<f", raw)[0]


def decode_value(wire: float, param_type: int) -> float:
    """The value a PARAM_SET carries: byte-wise integer types decoded, REAL32 (and unknown) as is."""
    fmt = _INT_FORMATS.get(int(param_type))
    if fmt is None:
        return float(wire)
    raw = struct.pack("<f", wire)[:struct.calcsize(fmt)]
    return float(struct.unpack(fmt, raw)[0])


def parse_endpoint(url: str) -> tuple[str, str, int] | None:
    """(kind, host, port) of an ``udpout:``/``udpin:``/``udp:`` URL, None for other pymavlink
    strings; ValueError naming the problem for a malformed UDP one."""
    kind, sep, rest = url.partition(":")
    if not sep:
        raise ValueError(f"endpoint {url!r}: expected udpout:HOST:PORT or udpin:HOST:PORT "
                         f"(e.g. udpout:127.0.0.1:14550)")
    if kind not in ("udpout", "udpin", "udp"):
        return None
    host, sep, port = rest.rpartition(":")
    if not sep or not host:
        raise ValueError(f"endpoint {url!r}: expected {kind}:HOST:PORT (e.g. {kind}:127.0.0.1:14550)")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"endpoint {url!r}: port {port!r} is not a number; expected {kind}:HOST:PORT "
                         f"(e.g. {kind}:127.0.0.1:14550)") from None
    if not 0 < p < 65536:
        raise ValueError(f"endpoint {url!r}: port {p} outside 1..65535")
    try:
        socket.getaddrinfo(host, p, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as e:
        raise ValueError(f"endpoint {url!r}: host {host!r} not found ({e.strerror})") from None
    return ("udpin" if kind in ("udpin", "udp") else "udpout"), host, p


_V1, _V2 = mavlink.PROTOCOL_MARKER_V1, mavlink.PROTOCOL_MARKER_V2
_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
_SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
_MAVError, _BadData = mavlink.MAVError, mavlink.MAVLink_bad_data


def frames_of(data: bytes) -> list[bytearray] | None:
    """The frames of a datagram that is whole MAVLink frames back to back (each length from its
    header: MAVLink 2 ``10 + len + 2`` and ``+ 13`` when signed, MAVLink 1 ``6 + len + 2``), or None
    when it is anything else (a stray byte, a truncated or over-long frame, an unknown
    incompatibility flag)."""
    frames = []
    i, n = 0, len(data)
    while i < n:
        if n - i < 3:
            return None
        magic = data[i]
        if magic == _V2:
            flags = data[i + 2]
            if flags & ~_SIGNED:
                return None
            end = i + data[i + 1] + (25 if flags else 12)  # header 10 + CRC 2, and a 13-byte signature
        elif magic == _V1:
            end = i + data[i + 1] + 8
        else:
            return None
        if end > n:
            return None
        frames.append(bytearray(data[i:end]))
        i = end
    return frames


def decode_datagram(decoder: TableDecoder, data: bytes) -> list:
    """The messages of one UDP datagram; what is not a valid frame comes back as BAD_DATA.

    MAVLink frames never span UDP datagrams, so a datagram of whole frames (:func:`frames_of`, the
    lockstep's case) is decoded frame by frame as pymavlink's ``MAVLink.decode`` does
    (``decoder``: a :class:`~.table_decoder.TableDecoder` of the link's ``MAVLink``), checking the
    length, the CRC (with the message's CRC extra) and the signature, as its byte-wise parser
    (``parse_buffer``) would after finding the same frame boundaries -- without stepping that state
    machine once per frame. Anything else goes through ``parse_buffer`` (the ``MAVLink`` parses
    robustly, as every :class:`Link`'s does), started empty for the datagram, so a truncated frame
    cannot swallow the bytes of the next (good) datagram.
    """
    mav = decoder.mav
    frames = frames_of(data)
    if frames is not None:
        out = []
        for f in frames:
            try:
                out.append(decoder.decode(f))
            except _MAVError as e:  # bad CRC, length or signature: what parse_buffer reports too
                mav.total_receive_errors += 1
                out.append(_BadData(f, e.message))
            except Exception as e:  # noqa: BLE001 - nothing a peer sends may raise into the loop
                mav.total_receive_errors += 1
                out.append(_BadData(f, f"{type(e).__name__}: {e}"))
        mav.total_packets_received += len(frames)
        mav.total_bytes_received += len(data)
        return out
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink.HEADER_LEN_V1 + 2  # the parser's initial state
    try:
        msgs = mav.parse_buffer(data) or []
    except Exception as e:  # noqa: BLE001 - whatever the parser raises, the datagram is bad data
        msgs = [_BadData(bytearray(data), f"{type(e).__name__}: {e}")]
    if mav.buf_len() > 0:  # a frame cut short at the end of the datagram
        msgs.append(_BadData(mav.buf[mav.buf_index:], "truncated frame"))
    mav.buf = bytearray()
    mav.buf_index = 0
    return msgs


def wait_readable(fds, timeout: float) -> list:
    """``select`` for reading: the fds readable within ``timeout`` seconds ([] when none)."""
    return select.select(fds, [], [], timeout)[0]


def _poll(fds, spin: float, lost_max: float) -> tuple[list, bool]:
    """(the fds readable within ``spin`` seconds of polling, whether others ran on this core for more
    than ``lost_max`` s of it). The polls (``select`` with no timeout) yield the core between them:
    where the peer waits to run on this core, a plain spin burnt its whole length every step (HIL
    lockstep 1.5-2.9x real time with the machine's two cores loaded, 5-19x yielding)."""
    w0, c0 = time.perf_counter(), time.thread_time()
    end = w0 + spin
    while True:
        ready = select.select(fds, [], [], 0.0)[0]
        now = time.perf_counter()
        lost = (now - w0) - (time.thread_time() - c0)  # wall time this thread did not run
        if ready or now >= end or lost > lost_max:
            return ready, lost > lost_max
        os.sched_yield()


class LockstepWait:
    """Waits for a lockstep peer's next datagram, polling while polling pays and sleeping (``select``)
    while it does not.

    On a quiet machine each of the two lockstep processes has a core and the answer comes within
    about a hundred microseconds: a poll catches it without a scheduler wake-up, which costs more
    than the step itself here (hil lockstep 46-58x real time polling up to 2 ms, 16-20x sleeping;
    10 s flights, load average 0.5). Where the cores are wanted by other work, a poller is a
    runnable process the scheduler time-slices like the others, so the two lockstep processes are
    rarely on a core at the same time: 2.6-4.2x polling, yielding or not, against 20-21x sleeping
    with two busy loops beside (a woken sleeper runs at once). So a wait polls for up to ``spin``
    seconds and then sleeps; when others ran on this core for more than ``lost_max`` seconds of a
    poll (wall time less this thread's CPU time: the core is wanted), the poll ends there and the
    next waits sleep at once -- 1, 2, 4, ... up to ``backoff_max`` of them -- before polling is
    tried again; a poll that catches the datagram on a core of its own ends the back-off.
    ``lost_max`` 300 us, measured per 10 s HC flight against polling alone (us per step): quiet
    155-237 against 154-225, one busy loop beside 293-377 against 383-639, two busy loops 666-765
    against 2767-3876 (50 us: 189-254, 221-241, 595-615).
    """

    def __init__(self, spin: float = 0.002, lost_max: float = 300e-6, backoff_max: int = 1024) -> None:
        self.spin = spin
        self.lost_max = lost_max
        self.backoff_max = backoff_max
        self.sleeps = 0      # waits left that sleep without polling
        self.backoff = 1     # the sleeps after the next poll that finds the core wanted
        self.caught = self.contended = self.slept = 0  # counts: polls that caught, that backed off; sleeps

    def wait(self, fds, timeout: float) -> list:
        """The fds readable within ``timeout`` seconds ([] when none)."""
        if self.sleeps > 0:
            self.sleeps -= 1
            self.slept += 1
            return select.select(fds, [], [], timeout)[0]
        t0 = time.perf_counter()
        ready, wanted = _poll(fds, min(self.spin, timeout), self.lost_max)
        if wanted:
            self.contended += 1
            self.sleeps = self.backoff
            self.backoff = min(2 * self.backoff, self.backoff_max)
        elif ready:
            self.caught += 1
            self.backoff = 1
        if ready:
            return ready
        return select.select(fds, [], [], max(timeout - (time.perf_counter() - t0), 0.0))[0]
