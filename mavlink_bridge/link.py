"""MAVLink links: pymavlink connections with robust parsing, bounded reads and signing.

MAVLink 2 is forced (``MAVLINK20=1`` before pymavlink is imported) with the common dialect.
Every link parses robustly: garbage, truncated frames, bad CRCs, unknown message ids and
refused signatures come back as BAD_DATA and are counted, never raised into the loop.

Signing (``--signing-key FILE``): the file holds the 32-byte secret key as 64 hex digits,
or as 32 raw bytes; anything else is taken as a passphrase and hashed with SHA-256 (as
MAVProxy's ``signing key PASSPHRASE`` does). Outgoing frames are signed; incoming
frames must carry a valid signature -- unsigned frames are refused, except RADIO_STATUS
(:data:`UNSIGNED_ALLOWED`, what the spec allows a radio to inject).
pymavlink's ``check_signature`` records a stream's timestamp before it checks the
signature, so one forged frame with a far-future timestamp would lock the real GCS out;
links here use :func:`safe_check_signature`, which checks the signature first and only
then enforces the per-stream (link id, system, component) monotonic timestamp that stops
replays, in one :class:`ReplayGuard` for all the vehicle's links (a frame captured on one endpoint
is as old on another), with the host's clock as the vehicle's and frames more than a minute ahead
of it refused.

Who is heard (docs/security.md): an ``udpout:HOST:PORT`` endpoint's socket is bound to the
local address of the interface that reaches HOST (127.0.0.1 for the loopback default) and
connected to HOST:PORT, so the kernel delivers only datagrams from that peer; an
``udpin:ADDR:PORT`` endpoint listens on ADDR and talks to the first peer it hears, ignoring
every other source until that peer has been silent for ``PEER_IDLE`` s. ``listen_any=True``
(``tedhr bridge --listen-any``) restores pymavlink's behaviour: udpout unbound (all
interfaces, an ephemeral port) and unconnected, any source heard and answered -- anyone who
can reach the machine can then fly the vehicle unless signing is on.

``tap`` (``--tlog``, :mod:`.tlog`): called with the bytes of every valid frame received and of
every frame sent on the link.

Outgoing messages never fail to pack: a field out of its wire type's range (a diverged
simulation, a huge parameter) is clamped to it (:func:`clamp_fields`), NaN in an integer
field becomes 0.
"""

from __future__ import annotations

import hashlib
import math
import os
import socket
import struct
import time
import types
from pathlib import Path
from typing import Callable

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from tedhr_fmu.orchestrator.host.table_decoder import TableDecoder  # noqa: E402
from tedhr_fmu.orchestrator.host.wire import decode_datagram, parse_endpoint  # noqa: E402

mavlink = mavutil.mavlink
mavlink2 = mavlink  # the common dialect, MAVLink 2


def create_key_file(path: str | os.PathLike) -> str:
    """A new key file at ``path``, readable by its owner only (0600, created so: never another mode in
    between), holding a random passphrase of 43 URL-safe characters (256 bits), which is what MAVProxy's
    ``signing key PASSPHRASE`` and :func:`load_key` both hash with SHA-256 into the key. Returns the
    passphrase; an existing file is refused (FileExistsError), never overwritten."""
    import secrets
    phrase = secrets.token_urlsafe(32)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(phrase + "\n")
    return phrase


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


MAVLINK_EPOCH = 1420070400
"""MAVLink 2 signing timestamps count 10 us units from 2015-01-01 00:00 UTC (this, in Unix seconds)."""
ONE_MINUTE = 60 * 100_000
"""The signing spec's one minute, in timestamp units."""


class ReplayGuard:
    """The vehicle's one replay state for MAVLink 2 signing, shared by all its links.

    A stream is (link id, system id, component id) of the signature, whatever socket its frames
    arrive on, so a signed frame captured on one endpoint and replayed into another is as old there
    as on the first. A stream's timestamps must increase; a new stream is refused when it is more
    than a minute behind the vehicle's clock (the spec's rule). The clock is the host's wall clock:
    a frame stamped more than a minute ahead of it is refused and recorded nowhere, so a far-future
    frame (a GCS with a wrong clock, a key in the wrong hands) cannot move the clock and lock the
    real GCS out; within that minute it can hold back only its own stream."""

    def __init__(self, clock: Callable[[], float] = time.time) -> None:
        self.clock = clock
        self.streams: dict[tuple[int, int, int], int] = {}
        self.future = 0  # frames refused for a timestamp more than a minute ahead

    def now(self) -> int:
        return int((self.clock() - MAVLINK_EPOCH) * 100_000)

    def accept(self, stream: tuple[int, int, int], timestamp: int) -> bool:
        now = self.now()
        if timestamp > now + ONE_MINUTE:
            self.future += 1
            return False
        last = self.streams.get(stream)
        if last is not None:
            if timestamp <= last:
                return False
        elif timestamp + ONE_MINUTE < now:  # a new stream more than a minute old: a replay
            return False
        self.streams[stream] = timestamp
        return True


def safe_check_signature(self, msgbuf, srcSystem, srcComponent) -> bool:
    """pymavlink's check, reordered: signature first, then the replay rule of the vehicle's
    :class:`ReplayGuard` (``self.tedhr_replay``, shared by every link)."""
    timestamp_buf = msgbuf[-12:-6]
    link_id = msgbuf[-13]
    tlow, thigh = self.mav_sign_unpacker.unpack(timestamp_buf)
    timestamp = tlow + (thigh << 32)
    h = hashlib.new("sha256")
    h.update(self.signing.secret_key)
    h.update(msgbuf[:-6])
    if h.digest()[:6] != bytes(msgbuf[-6:]):
        return False
    return self.tedhr_replay.accept((link_id, srcSystem, srcComponent), timestamp)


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


def local_address_for(host: str, port: int) -> str:
    """The local IPv4 address the kernel would send from to reach ``host``:``port``."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.connect((host, port))  # UDP connect sends nothing: it only picks the route
        return probe.getsockname()[0]


class Link:
    """One endpoint (a pymavlink connection string)."""

    def __init__(self, url: str, sysid: int, compid: int, key: bytes | None = None, link_id: int = 0,
                 listen_any: bool = False, tap: Callable[[bytes], None] | None = None,
                 replay: ReplayGuard | None = None) -> None:
        self.url = url
        self.tap = tap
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
        self.lockstep_peer = False  # the peer is a HIL simulator (set by the lockstep on its first state)
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=_refuse_unsigned,
                                    link_id=link_id)
            self.mav.tedhr_replay = replay if replay is not None else ReplayGuard()  # the bridge passes its one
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
                if self.conn.udp_server and not self.listen_any and addr != self.peer:
                    frames = list(decode_datagram(self.decoder, data))
                    if not self._may_take_over(frames):
                        self.foreign += 1
                        continue
                    self._accept_peer(addr)
                    for m in frames:
                        self._count(m, out)
                    continue
                if self.conn.udp_server:
                    self._accept_peer(addr)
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

    def _may_take_over(self, frames: list) -> bool:
        """udpin: may the source of these frames become the peer? Only with a valid frame (garbage never
        does); then after the peer has been silent for PEER_IDLE s, or at once for a lockstep simulator
        (a HIL_STATE_QUATERNION) when the peer is not one: a stray datagram that took the place while the
        simulator paused between two runs does not cost the simulator its next state."""
        valid = [m for m in frames if m.get_type() != "BAD_DATA"]
        if not valid:
            return False
        if self.peer is None or time.monotonic() - self._peer_seen >= PEER_IDLE:
            return True
        return not self.lockstep_peer and any(m.get_type() == "HIL_STATE_QUATERNION" for m in valid)

    def _accept_peer(self, addr) -> None:
        """udpin: ``addr`` is (now) the peer; answer only it."""
        if addr != self.peer and not self.listen_any:
            self.conn.clients.clear()  # answer only the (new) peer
            self.conn.clients_last_alive.clear()
            self.lockstep_peer = False
        self.peer, self._peer_seen = addr, time.monotonic()
        self.conn.clients.add(addr)
        self.conn.clients_last_alive[addr] = time.time()

    def _parse(self, data: bytes, out: list) -> None:
        for m in decode_datagram(self.decoder, data):
            self._count(m, out)

    def _count(self, m, out: list) -> None:
        if m.get_type() == "BAD_DATA":
            self.bad += 1
        else:
            self.received += 1
            out.append(m)
            if self.tap is not None:
                self.tap(m.get_msgbuf())

    def send(self, msg) -> None:
        try:
            try:
                self.mav.send(msg)
            except (struct.error, OverflowError, ValueError, TypeError):
                clamp_fields(msg)  # a value beyond its wire type: saturate it rather than fail
                self.mav.send(msg)
        except (OSError, socket.error):
            pass
        else:
            if self.tap is not None:
                self.tap(msg.get_msgbuf())

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass


UNSIGNED_ALLOWED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
"""What a signed link still takes unsigned: RADIO_STATUS, which a telemetry radio injects into the
stream without the key (the signing spec's example of an accepted unsigned message). It commands
nothing here (the bridge has no handler for it)."""


def _refuse_unsigned(mav, msg_id: int) -> bool:
    return msg_id in UNSIGNED_ALLOWED


__all__ = ["Link", "load_key", "safe_check_signature", "mavlink", "mavutil", "clamp_fields", "local_address_for",
           "PEER_IDLE"]
