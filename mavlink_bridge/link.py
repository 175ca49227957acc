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
"""

from __future__ import annotations

import hashlib
import os
import socket
import select
import time
import types
from pathlib import Path

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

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


class Link:
    """One endpoint (a pymavlink connection string)."""

    def __init__(self, url: str, sysid: int, compid: int, key: bytes | None = None, link_id: int = 0) -> None:
        self.url = url
        self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid,
                                               robust_parsing=True)
        self.mav = self.conn.mav
        self.mav.robust_parsing = True
        self.bad = 0
        self.received = 0
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=_refuse_unsigned,
                                    link_id=link_id)
            self.mav.check_signature = types.MethodType(safe_check_signature, self.mav)
        self._udp = isinstance(self.conn, mavutil.mavudp)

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
                if self.conn.udp_server:
                    self.conn.clients.add(addr)
                    self.conn.clients_last_alive[addr] = time.time()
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

    def _parse(self, data: bytes, out: list) -> None:
        # MAVLink frames never span UDP datagrams: start every datagram with an empty parser,
        # so that a truncated frame cannot swallow the bytes of the next (good) datagram.
        if self.mav.buf_len() > 0:
            self.bad += 1
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = 8  # HEADER_LEN_V1 + 2, the parser's initial value
        try:
            msgs = self.mav.parse_buffer(data)
        except Exception:  # noqa: BLE001
            self.bad += 1
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            return
        for m in msgs or ():
            self._count(m, out)

    def _count(self, m, out: list) -> None:
        if m.get_type() == "BAD_DATA":
            self.bad += 1
        else:
            self.received += 1
            out.append(m)

    def send(self, msg) -> None:
        try:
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


__all__ = ["Link", "load_key", "safe_check_signature", "mavlink", "mavutil"]


def wait_readable(fds, timeout: float, spin: float = 0.0) -> list:
    """``select`` for reading, polling without sleeping for the first ``spin`` seconds.

    Lockstep (hil) peers answer within tens of microseconds; a sleeping ``select`` costs a
    scheduler wake-up (50-200 us on a loaded machine) on every step, a short spin does not.
    """
    if spin > 0.0:
        end = time.perf_counter() + min(spin, timeout)
        while True:
            ready = select.select(fds, [], [], 0.0)[0]
            if ready or time.perf_counter() >= end:
                break
        if ready:
            return ready
        timeout = max(timeout - spin, 0.0)
    return select.select(fds, [], [], timeout)[0]
