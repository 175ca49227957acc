"""MAVLink links: pymavlink connections with robust parsing, bounded reads and signing.

MAVLink 2 is forced (``MAVLINK20=1`` before pymavlink is imported) with the common dialect.
Every link parses robustly: garbage, truncated frames, bad CRCs, unknown message ids and
refused signatures come back as BAD_DATA and are counted, never raised into the loop.

Signing (``--signing-key FILE``): the file holds the 32-byte secret key as 64 hex digits,
or as 32 raw bytes; anything else is taken as a passphrase and hashed with SHA-256 (as
MAVProxy's ``signing setup PASSPHRASE`` does). Outgoing frames are signed; incoming
frames must carry a valid signature -- unsigned frames are refused (no exception list).
pymavlink's ``check_signature`` records a stream's timestamp before it checks the
signature, so one forged frame with a far-future timestamp would lock the real GCS out;
links here use :func:`safe_check_signature`, which checks the signature first and only
then enforces the per-stream (link id, system, component) monotonic timestamp that stops
replays.

Who is heard (docs/security.md): an ``udpout:HOST:PORT`` endpoint's socket is bound to the
local address of the interface that reaches HOST (127.0.0.1 for the loopback default) and
connected to HOST:PORT, so the kernel delivers only datagrams from that peer; an
``udpin:ADDR:PORT`` endpoint listens on ADDR and talks to the first peer it hears, ignoring
every other source until that peer has been silent for ``PEER_IDLE`` s. ``listen_any=True``
(``tedhr bridge --listen-any``) restores pymavlink's behaviour: udpout unbound (all
interfaces, an ephemeral port) and unconnected, any source heard and answered -- anyone who
can reach the machine can then fly the vehicle unless signing is on.

Outgoing messages never fail to pack: a field out of its wire type's range (a diverged
simulation, a huge parameter) is clamped to it (:func:`clamp_fields`), NaN in an integer
field becomes 0.
"""

from __future__ import annotations

import hashlib
import math
import os
import socket
import select
import struct
import time
import types
from pathlib import Path

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from .table_decoder import TableDecoder  # noqa: E402

mavlink = mavutil.mavlink
mavlink2 = mavlink  # the common dialect, MAVLink 2


def load_key(path: str | os.PathLike) -> bytes:
    """The 32-byte signing key of a key file (hex, raw, or passphrase -> SHA-256)."""
    raw = Path(path).read_bytes()
    text = raw.strip()
    try:
        s = text.decode("ascii")
        if len(s) == 64:
            return bytes.fromhex(s)
    except (UnicodeDecodeError, ValueError):
        pass
    if len(raw) == 32:
        return raw
    if not text:
        raise ValueError(f"signing key file {path} is empty")
    return hashlib.sha256(text).digest()


def safe_check_signature(self, msgbuf, srcSystem, srcComponent) -> bool:
    """pymavlink's check, reordered: signature first, then the replay (timestamp) rule."""
    timestamp_buf = msgbuf[-12:-6]
    link_id = msgbuf[-13]
    tlow, thigh = self.mav_sign_unpacker.unpack(timestamp_buf)
    timestamp = tlow + (thigh << 32)
    h = hashlib.new("sha256")
    h.update(self.signing.secret_key)
    h.update(msgbuf[:-6])
    if h.digest()[:6] != bytes(msgbuf[-6:]):
        return False
    key = (link_id, srcSystem, srcComponent)
    last = self.signing.stream_timestamps.get(key)
    if last is not None:
        if timestamp <= last:
            return False
    elif timestamp + 6000 * 1000 < self.signing.timestamp:  # new stream more than 1 min old
        return False
    self.signing.stream_timestamps[key] = timestamp
    self.signing.timestamp = max(self.signing.timestamp, timestamp)
    return True


PEER_IDLE = 3.0
"""[s] an udpin endpoint stays with its peer until the peer has been silent this long."""

_INT_RANGES = {"int8_t": (-2 ** 7, 2 ** 7 - 1), "uint8_t": (0, 2 ** 8 - 1), "int16_t": (-2 ** 15, 2 ** 15 - 1),
               "uint16_t": (0, 2 ** 16 - 1), "int32_t": (-2 ** 31, 2 ** 31 - 1), "uint32_t": (0, 2 ** 32 - 1),
               "int64_t": (-2 ** 63, 2 ** 63 - 1), "uint64_t": (0, 2 ** 64 - 1)}
_F32_MAX = 3.4028234663852886e38


def _clamp(value, ftype: str):
    rng = _INT_RANGES.get(ftype)
    if rng is not None:
        try:
            v = float(value)
        except (TypeError, ValueError):
            return 0
        if not math.isfinite(v):
            return rng[1] if v > 0 else (rng[0] if v < 0 else 0)
        return int(max(rng[0], min(rng[1], round(v))))
    if ftype == "float":
        v = float(value)
        return v if not math.isfinite(v) else max(-_F32_MAX, min(_F32_MAX, v))
    return value


def clamp_fields(msg) -> None:
    """Clamp every numeric field of a pymavlink message into its wire type's range, in place."""
    types_ = dict(zip(msg.fieldnames, msg.fieldtypes))       # fieldtypes follow fieldnames,
    for name, n in zip(msg.ordered_fieldnames, msg.array_lengths):  # array_lengths the wire order
        value = getattr(msg, name)
        ftype = types_[name]
        if ftype == "char":
            continue
        if n:
            setattr(msg, name, [_clamp(v, ftype) for v in value])
        else:
            setattr(msg, name, _clamp(value, ftype))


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


def local_address_for(host: str, port: int) -> str:
    """The local IPv4 address the kernel would send from to reach ``host``:``port``."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.connect((host, port))  # UDP connect sends nothing: it only picks the route
        return probe.getsockname()[0]


class Link:
    """One endpoint (a pymavlink connection string)."""

    def __init__(self, url: str, sysid: int, compid: int, key: bytes | None = None, link_id: int = 0,
                 listen_any: bool = False) -> None:
        self.url = url
        ep = parse_endpoint(url)
        try:
            self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid,
                                                   robust_parsing=True)
        except (OSError, ValueError) as e:
            raise ValueError(f"endpoint {url!r}: {e}") from None
        self.mav = self.conn.mav
        self.mav.robust_parsing = True
        self.decoder = TableDecoder(self.mav)
        self.bad = 0
        self.received = 0
        self.foreign = 0            # datagrams from a source other than the peer, dropped
        self.listen_any = listen_any
        self.peer: tuple[str, int] | None = None
        self._peer_seen = 0.0
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=_refuse_unsigned,
                                    link_id=link_id)
            self.mav.check_signature = types.MethodType(safe_check_signature, self.mav)
        self._udp = isinstance(self.conn, mavutil.mavudp)
        if self._udp and ep is not None and ep[0] == "udpout" and not listen_any:
            host, port = socket.gethostbyname(ep[1]), ep[2]
            try:
                self.conn.port.bind((local_address_for(host, port), 0))
                self.conn.port.connect((host, port))  # the kernel now drops datagrams from anyone else
            except OSError as e:
                self.conn.close()
                raise ValueError(f"endpoint {url!r}: cannot bind/connect a socket towards {host}:{port} "
                                 f"({e.strerror or e})") from None
            self.peer = (host, port)

    @property
    def signing(self):
        return self.mav.signing

    def fileno(self) -> int:
        return self.conn.port.fileno() if self._udp else self.conn.fd

    def read(self, max_datagrams: int = 64) -> list:
        """Parse what is waiting (at most ``max_datagrams`` UDP datagrams); never raises."""
        out = []
        if self._udp:
            sock = self.conn.port
            for _ in range(max_datagrams):
                try:
                    data, addr = sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. ECONNREFUSED from an udpout peer that is not up
                    continue
                if self.conn.udp_server and not self._accept_peer(addr):
                    self.foreign += 1
                    continue
                self._parse(data, out)
        else:
            for _ in range(max_datagrams):
                try:
                    m = self.conn.recv_msg()
                except Exception:  # noqa: BLE001 - a broken frame must not stop the loop
                    self.bad += 1
                    continue
                if m is None:
                    break
                self._count(m, out)
        return out

    def _accept_peer(self, addr) -> bool:
        """udpin: stay with the first peer heard until it is silent for PEER_IDLE s."""
        now = time.monotonic()
        if not self.listen_any and self.peer is not None and addr != self.peer \
                and now - self._peer_seen < PEER_IDLE:
            return False
        if addr != self.peer and not self.listen_any:
            self.conn.clients.clear()  # answer only the (new) peer
            self.conn.clients_last_alive.clear()
        self.peer, self._peer_seen = addr, now
        self.conn.clients.add(addr)
        self.conn.clients_last_alive[addr] = time.time()
        return True

    def _parse(self, data: bytes, out: list) -> None:
        for m in decode_datagram(self.decoder, data):
            self._count(m, out)

    def _count(self, m, out: list) -> None:
        if m.get_type() == "BAD_DATA":
            self.bad += 1
        else:
            self.received += 1
            out.append(m)

    def send(self, msg) -> None:
        try:
            try:
                self.mav.send(msg)
            except (struct.error, OverflowError, ValueError, TypeError):
                clamp_fields(msg)  # a value beyond its wire type: saturate it rather than fail
                self.mav.send(msg)
        except (OSError, socket.error):
            pass

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass


def _refuse_unsigned(mav, msg_id: int) -> bool:
    return False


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


__all__ = ["Link", "load_key", "safe_check_signature", "mavlink", "mavutil", "clamp_fields", "parse_endpoint",
           "local_address_for", "PEER_IDLE", "frames_of", "decode_datagram", "wait_readable", "LockstepWait"]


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
