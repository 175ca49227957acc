"""``tedhr bridge --tlog PATH``: every MAVLink frame in and out, as a telemetry log (.tlog).

The format is MAVProxy's and QGroundControl's: each frame as it was on the wire (MAVLink 2,
signature included when signed), prefixed by the time it was sent or received, 8 bytes, big-endian,
microseconds since 1970. pymavlink reads it (``mavutil.mavlink_connection(PATH)``), so its tools
do: ``mavlogdump.py``, ``mavflighttime.py``, ``mavsummarize.py``, ``mavtogpx.py``, ...

Every link's frames are logged (:class:`~.link.Link` hands each one to :meth:`TlogWriter.frame`):
with two endpoints a broadcast message is in the log twice, once per endpoint (each with its own
sequence number); a frame that is not a valid frame (garbage, a bad CRC or signature) is not
logged. The time stamps run on the vehicle's clock: sim time in sitl (so a flight flown at
``--speed 8`` lasts in the log what it lasted for the vehicle), anchored to the host's clock at
the first frame; in hil, the host's monotonic clock, anchored the same way. Frames are written
by the bridge's loop into a buffered file, flushed at least once a second and at the end.
"""

from __future__ import annotations

import struct
import time
from typing import Callable

_STAMP = struct.Struct(">Q")
FLUSH_INTERVAL = 1.0
"""[s wall] longest time a logged frame stays in the file's buffer."""


class TlogWriter:
    """Appends frames to ``path`` (created or truncated), stamped by ``clock()`` [s] anchored to the epoch."""

    def __init__(self, path: str, clock: Callable[[], float]) -> None:
        self.path = path
        self.clock = clock
        self._file = open(path, "wb")  # noqa: SIM115 - closed by close(), written by the loop
        self._offset: float | None = None
        self._last_us = 0
        self._next_flush = time.monotonic() + FLUSH_INTERVAL
        self.frames = 0

    def frame(self, buf: bytes) -> None:
        """Log one frame (bytes exactly as on the wire); never raises into the loop."""
        f = self._file
        if f is None:
            return
        now = self.clock()
        if self._offset is None:
            self._offset = time.time() - now
        us = max(int((self._offset + now) * 1e6), self._last_us)  # never backwards
        self._last_us = us
        try:
            f.write(_STAMP.pack(us))
            f.write(buf)
            self.frames += 1
            if time.monotonic() >= self._next_flush:
                self._next_flush = time.monotonic() + FLUSH_INTERVAL
                f.flush()
        except (OSError, ValueError):  # a full disk: the flight goes on, the log ends here
            self.close()

    def close(self) -> None:
        f, self._file = self._file, None
        if f is not None:
            try:
                f.close()
            except OSError:
                pass


__all__ = ["TlogWriter", "FLUSH_INTERVAL"]
