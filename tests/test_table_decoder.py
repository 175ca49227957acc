"""The lockstep's frame decoding against pymavlink's own, as the independent truth.

``TableDecoder.decode`` must give what ``MAVLink.decode`` gives -- the same message class, fields,
header, CRC, buffer -- for frames of every message of the dialect (random contents, MAVLink 2's
trailing-zero truncation included), and refuse what it refuses with the same reason; and
``decode_datagram`` must find in any datagram (garbage, truncated or bit-flipped frames, several
frames, signed frames) the messages that a fresh pymavlink parser (``parse_buffer``) finds, with
bad data reported wherever that parser reports it or leaves bytes unconsumed.
"""

from __future__ import annotations

import os
import random
import struct

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from tedhr_fmu.mavlink_bridge.link import MAVLINK_EPOCH, ReplayGuard, safe_check_signature  # noqa: E402
from tedhr_fmu.orchestrator.host.wire import decode_datagram, frames_of  # noqa: E402
from tedhr_fmu.orchestrator.host.table_decoder import TableDecoder  # noqa: E402

M = mavutil.mavlink
_INT = {"int8_t": (-2 ** 7, 2 ** 7 - 1), "uint8_t": (0, 2 ** 8 - 1), "int16_t": (-2 ** 15, 2 ** 15 - 1),
        "uint16_t": (0, 2 ** 16 - 1), "int32_t": (-2 ** 31, 2 ** 31 - 1), "uint32_t": (0, 2 ** 32 - 1),
        "int64_t": (-2 ** 63, 2 ** 63 - 1), "uint64_t": (0, 2 ** 64 - 1)}


def _value(rng: random.Random, ftype: str, n: int):
    """A random value of a field (zero often: MAVLink 2 then drops the payload's trailing zeros)."""
    if ftype == "char":  # a string of up to n characters, or one character
        return bytes(rng.randrange(32, 127) for _ in range(rng.randrange(0, n + 1) if n else 1))
    one = (lambda: 0) if rng.random() < 0.3 else (
        (lambda: struct.unpack("<f", struct.pack("<f", rng.uniform(-1e6, 1e6)))[0]) if ftype == "float" else
        (lambda: rng.uniform(-1e12, 1e12)) if ftype == "double" else
        (lambda: rng.randint(*_INT[ftype])))
    return [one() for _ in range(n)] if n else one()


def random_message(cls, rng: random.Random):
    arrays = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # array_lengths: in wire order
    return cls(*(_value(rng, t, arrays[name]) for name, t in zip(cls.fieldnames, cls.fieldtypes)))


def _same(a, b) -> None:
    assert type(a) is type(b) and a.get_type() == b.get_type()
    assert a.to_dict() == b.to_dict()
    for name in a.get_fieldnames():  # the raw values too (to_dict formats strings)
        assert getattr(a, name) == getattr(b, name), name
    ha, hb = a.get_header(), b.get_header()
    assert vars(ha) == vars(hb)
    raw = (lambda m: (m.get_crc(), bytes(m.get_msgbuf()), m.get_payload() and bytes(m.get_payload()),
                      m.get_signed()))
    assert raw(a) == raw(b)


def test_every_message_of_the_dialect_decodes_as_pymavlink_decodes_it():
    rng = random.Random(15)
    sender = M.MAVLink(None, srcSystem=1, srcComponent=1)
    mav = M.MAVLink(None)
    ours = TableDecoder(M.MAVLink(None))
    n = 0
    for cls in M.mavlink_map.values():
        for _ in range(3):
            frame = random_message(cls, rng).pack(sender)
            sender.seq = (sender.seq + 1) % 256
            _same(ours.decode(bytearray(frame)), mav.decode(bytearray(frame)))
            n += 1
    assert n == 3 * len(M.mavlink_map) > 900


def test_refusals_are_pymavlink_s():
    sender = M.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = bytearray(M.MAVLink_hil_state_quaternion_message(
        123, [1.0, 0, 0, 0], 0.1, 0.2, 0.3, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11).pack(sender))
    ours, mav = TableDecoder(M.MAVLink(None)), M.MAVLink(None)
    bad_crc = bytearray(frame)
    bad_crc[-1] ^= 0x40
    bad_len = bytearray(frame)
    bad_len[1] -= 1
    for broken in (bad_crc, bad_len):
        with pytest.raises(M.MAVError) as theirs:
            mav.decode(bytearray(broken))
        with pytest.raises(M.MAVError) as mine:
            ours.decode(bytearray(broken))
        assert mine.value.message == theirs.value.message
    unknown = bytearray(frame)
    unknown[7:10] = bytes([0x34, 0x12, 0x00])  # no such message: pymavlink's MAVLink_unknown
    assert ours.decode(bytearray(unknown)).get_type() == mav.decode(bytearray(unknown)).get_type() == "UNKNOWN_4660"


def test_signed_frames_go_to_pymavlink_with_the_safe_signature_check():
    key = bytes(range(32))
    sender = M.MAVLink(None, srcSystem=1, srcComponent=1)
    sender.signing.secret_key, sender.signing.sign_outgoing, sender.signing.link_id = key, True, 3
    sender.signing.timestamp = 10 ** 9
    frame = bytearray(M.MAVLink_local_position_ned_message(5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0).pack(sender))
    assert frame[2] == M.MAVLINK_IFLAG_SIGNED and frames_of(bytes(frame)) == [frame]
    rx = M.MAVLink(None)
    rx.signing.secret_key = key
    # the vehicle's clock at the sender's (10**9 x 10 us after the signing epoch)
    rx.tedhr_replay = ReplayGuard(clock=lambda: MAVLINK_EPOCH + 10 ** 9 / 1e5)
    rx.check_signature = safe_check_signature.__get__(rx)
    m = TableDecoder(rx).decode(bytearray(frame))
    assert m.get_signed() and (m.x, m.vz) == (1.0, 6.0)
    forged = bytearray(frame)
    forged[-1] ^= 1
    rx.signing.allow_unsigned_callback = lambda mav, msg_id: False
    with pytest.raises(M.MAVError, match="signature"):
        TableDecoder(rx).decode(forged)


def _parse_fresh(data: bytes) -> tuple[list, bool]:
    """A fresh robust pymavlink parser's messages of one datagram, and whether it saw bad data."""
    p = M.MAVLink(None)
    p.robust_parsing = True
    msgs = p.parse_buffer(data) or []
    good = [m for m in msgs if m.get_type() != "BAD_DATA"]
    return good, len(good) < len(msgs) or p.buf_len() > 0


def test_datagrams_decode_as_a_fresh_pymavlink_parser_parses_them():
    rng = random.Random(7)
    sender = M.MAVLink(None, srcSystem=255, srcComponent=190)
    frames = [M.MAVLink_local_position_ned_message(10, 0.5, -1.5, 2.0, 0.0, 0.0, 0.25).pack(sender),
              M.MAVLink_hil_state_quaternion_message(10000, [0.9, 0.1, -0.2, 0.3], 0.1, 0.2, 0.3, 473977420,
                                                     85455940, 488000, 1, -2, 3, 0, 0, 0, 0, 0).pack(sender),
              M.MAVLink_hil_actuator_controls_message(10000, [0.5] * 12 + [0.0] * 4, 0, 1).pack(sender),
              M.MAVLink_heartbeat_message(6, 12, 0, 0, 0, 3).pack(sender),
              M.MAVLink_param_value_message(b"HC_K_PP", 1.5, 9, 100, 3).pack(sender)]
    kinds = {"fast": 0, "parser": 0}
    for i in range(3000):
        k = rng.randrange(6)
        picked = b"".join(rng.choice(frames) for _ in range(rng.randrange(1, 4)))
        if k == 0:
            data = picked  # whole frames back to back
        elif k == 1:
            data = picked[: rng.randrange(1, len(picked))]  # cut short
        elif k == 2:
            b = bytearray(picked)
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)  # one bit flipped, anywhere
            data = bytes(b)
        elif k == 3:
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 60)))  # garbage
        elif k == 4:
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 8))) + picked  # garbage first
        else:
            data = picked + bytes(rng.randrange(256) for _ in range(rng.randrange(1, 8)))  # garbage after
        kinds["fast" if frames_of(data) is not None else "parser"] += 1
        rx = M.MAVLink(None)
        rx.robust_parsing = True
        got = decode_datagram(TableDecoder(rx), data)
        mine = [m for m in got if m.get_type() != "BAD_DATA"]
        theirs, their_bad = _parse_fresh(data)
        assert len(mine) == len(theirs), (i, data)
        for a, b in zip(mine, theirs):
            _same(a, b)
        assert (len(mine) < len(got)) == their_bad, (i, data)
    assert min(kinds.values()) > 500  # both paths exercised
