"""pymavlink's ``MAVLink.decode`` for plain MAVLink 2 frames, with each message's layout worked out once.

Why: the HIL lockstep decodes three frames per 10 ms control step (LOCAL_POSITION_NED and
HIL_STATE_QUATERNION on the bridge, HIL_ACTUATOR_CONTROLS on the client). pymavlink's ``decode``
derives the message's field layout again on every call -- for a message with arrays a Python loop
with a list sum per field (``tip = sum(len_map[:order])``) and a type test per field: 8.1 us for
HIL_STATE_QUATERNION here against 4.2 us with the layout kept (3.7 -> 2.8 us for LOCAL_POSITION_NED,
5.0 -> 3.1 us for HIL_ACTUATOR_CONTROLS; ``timeit``, best of 5).

What: :meth:`TableDecoder.decode` does what ``MAVLink.decode`` does for an unsigned MAVLink 2 frame
of a known message on a link without a signing key -- the length check, the CRC over the frame
with the message's CRC extra (pymavlink's ``x25crc``), the zero-padding of a truncated payload,
the unpack with the message class's own ``unpacker``, arrays and strings as pymavlink builds them,
the message object of pymavlink's class with the same header, CRC, buffer and payload -- from the
class's generated tables (``unpacker``, ``orders``, ``lengths``, ``crc_extra``), read once per
message id. Everything else (a signed frame, a link with a key, MAVLink 1, an unknown message id,
an incompatibility flag) is handed to ``MAVLink.decode`` itself, so signature checks stay
pymavlink's (with :func:`~tedhr_fmu.mavlink_bridge.link.safe_check_signature`).
tests/test_table_decoder.py decodes frames of every message of the dialect both ways and compares
the results field by field, with their headers and CRCs, and the refusals (bad CRC, bad length).
"""

from __future__ import annotations

import os
import struct
from typing import NamedTuple

os.environ["MAVLINK20"] = "1"  # as link.py: MAVLink 2, before pymavlink is imported
from pymavlink import mavutil  # noqa: E402

M = mavutil.mavlink

_V2 = M.PROTOCOL_MARKER_V2
_HEADER_LEN = M.HEADER_LEN_V2


class _Layout(NamedTuple):
    cls: type
    unpack: object        # the class's struct.Struct.unpack
    size: int             # its payload size, untruncated
    crc_extra: bytes
    order: tuple          # plain messages: the unpacked index of each field, in the class's field order
    fields: tuple         # messages with arrays: (start in the unpacked tuple, length) per field, or ()
    strings: bool         # a char field: bytes come back stripped of trailing NULs


def _layout(cls) -> _Layout:
    """The decoding tables of a pymavlink message class (what ``MAVLink.decode`` derives per call)."""
    lengths, orders = cls.lengths, cls.orders
    plain = sum(lengths) == len(lengths)
    fields = () if plain else tuple((sum(lengths[:o]), lengths[o]) for o in orders)
    return _Layout(cls, cls.unpacker.unpack, cls.unpacker.size, bytes([cls.crc_extra]), tuple(orders), fields,
                   "char" in cls.fieldtypes)


class TableDecoder:
    """Decodes frames for ``mav`` (a pymavlink ``MAVLink``), the plain ones from the kept layouts."""

    def __init__(self, mav) -> None:
        self.mav = mav
        self._layouts: dict[int, _Layout] = {}
        self._crc = M.x25crc
        self._header = M.MAVLink_header

    def decode(self, f: bytearray):
        """The message of one whole frame; MAVError as ``MAVLink.decode`` raises it."""
        if f[0] != _V2 or f[2] or self.mav.signing.secret_key is not None:
            return self.mav.decode(f)  # MAVLink 1, signed or unknown-flag frames, signing links
        msgid = f[7] | f[8] << 8 | f[9] << 16
        lay = self._layouts.get(msgid)
        if lay is None:
            cls = M.mavlink_map.get(msgid)
            if cls is None:
                return self.mav.decode(f)  # MAVLink_unknown, as pymavlink returns it
            lay = self._layouts[msgid] = _layout(cls)
        mlen = f[1]
        if mlen != len(f) - (_HEADER_LEN + 2):
            raise M.MAVError("invalid MAVLink message length. Got %u expected %u, msgId=%u headerlen=%u"
                             % (len(f) - (_HEADER_LEN + 2), mlen, msgid, _HEADER_LEN))
        crc = f[-2] | f[-1] << 8
        crc2 = self._crc(f[1:-2] + lay.crc_extra).crc
        if crc != crc2 and not M.MAVLINK_IGNORE_CRC:
            raise M.MAVError("invalid MAVLink CRC in msgID %u 0x%04x should be 0x%04x" % (msgid, crc, crc2))
        payload = f[_HEADER_LEN:-2]
        if mlen < lay.size:  # MAVLink 2 drops trailing zero bytes: put them back
            payload += bytes(lay.size - mlen)
        try:
            t = lay.unpack(payload[:lay.size])
        except struct.error as e:
            raise M.MAVError("Unable to unpack MAVLink payload type=%s payloadLength=%u: %s"
                             % (lay.cls, len(payload), e)) from None
        if not lay.fields:
            args = [t[i] for i in lay.order]
        else:
            args = []
            for start, n in lay.fields:
                v = t[start]
                args.append(v if n == 1 or isinstance(v, bytes) else list(t[start:start + n]))
        if lay.strings:
            args = [a.rstrip(b"\x00") if isinstance(a, bytes) else a for a in args]
        try:
            m = lay.cls(*args)
        except Exception as e:  # noqa: BLE001 - as pymavlink: any constructor failure is a bad frame
            raise M.MAVError("Unable to instantiate MAVLink message of type %s : %s" % (lay.cls, e)) from None
        m._signed = False
        m._msgbuf = f
        m._payload = f[6:-2]  # (sic: pymavlink's offset for MAVLink 2 too)
        m._crc = crc
        m._header = self._header(msgid, 0, f[3], mlen, f[4], f[5], f[6])
        return m


__all__ = ["TableDecoder"]
