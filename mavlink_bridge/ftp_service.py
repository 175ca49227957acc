"""MAVFTP (mavlink.io "File Transfer Protocol") is not served: every request is answered at once.

There is no file system to serve. Each FILE_TRANSFER_PROTOCOL request gets the answer a server
without the file would send -- NAK FileNotFound for path operations (list, open, create,
remove, ...), NAK InvalidSession for the session operations (read, write, burst read), NAK
UnknownCommand otherwise; TerminateSession and ResetSessions get an ACK -- so that clients
(MAVProxy's parameter fetch tries ``@PARAM/param.pck`` first) fall back to the message
protocols at once instead of timing out.

Payload layout (the protocol's header): seq_number uint16, session, opcode, size, req_opcode,
burst_complete, padding, offset uint32, then data; a NAK's data[0] is the error code.
"""

from __future__ import annotations

from .link import mavlink as M
from .ports import Sender

# opcodes and error codes used by the answers
FTP_TERMINATE_SESSION, FTP_RESET_SESSIONS, FTP_ACK, FTP_NAK = 1, 2, 128, 129
FTP_PATH_OPS = (3, 4, 6, 8, 9, 10, 11, 12, 13, 14)   # list, open RO, create, remove, mkdir, rmdir, open WO, ...
FTP_SESSION_OPS = (5, 7, 15)                         # read, write, burst read: need an open session
FTP_ERR_INVALID_SESSION, FTP_ERR_UNKNOWN_COMMAND, FTP_ERR_FILE_NOT_FOUND = 4, 7, 10


class FtpNak:
    """Answers FILE_TRANSFER_PROTOCOL requests on ``out`` without serving a file."""

    def __init__(self, out: Sender) -> None:
        self.out = out

    def on_request(self, link, m, wall) -> None:
        pl = bytes(m.payload)
        seq, session, opcode = int.from_bytes(pl[0:2], "little"), pl[2], pl[3]
        if opcode in (FTP_TERMINATE_SESSION, FTP_RESET_SESSIONS):
            reply, size, error = FTP_ACK, 0, 0
        else:
            reply, size = FTP_NAK, 1
            error = (FTP_ERR_FILE_NOT_FOUND if opcode in FTP_PATH_OPS else
                     FTP_ERR_INVALID_SESSION if opcode in FTP_SESSION_OPS else FTP_ERR_UNKNOWN_COMMAND)
        out = bytearray(251)
        out[0:2] = ((seq + 1) & 0xFFFF).to_bytes(2, "little")
        out[2], out[3], out[4], out[5] = session, reply, size, opcode
        out[12] = error
        self.out.send(M.MAVLink_file_transfer_protocol_message(0, m.get_srcSystem(), m.get_srcComponent(),
                                                               list(out)), link)
