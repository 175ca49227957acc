"""Progress on stderr, one helper for flights (``tedhr run``) and campaigns (``tedhr campaign``).

On a terminal a bar is redrawn in place (carriage return), shown only for work that takes
longer than ``delay`` seconds. Anywhere else (a log file, a pipe, CI) nothing is redrawn: the
helper writes whole lines only, one when a piece of work (a configuration) is done, so a log
holds readable lines instead of hundreds of carriage-return updates.

Notices that code deep below a command writes on its own (the master's "building the FMUs" when
they are missing or stale) follow :func:`notices_quiet`: the command line's ``--quiet`` sets it
for the command (:func:`quiet_notices`) through an environment variable, so the processes the
command starts (a campaign's Dask workers) keep quiet too.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from typing import Iterator, TextIO

_WIDTH = 30

QUIET_ENV = "TEDHR_QUIET"
"""Set (to ``1``) while a command runs with ``--quiet``: notices such as the FMU build's stay off."""


def notices_quiet() -> bool:
    """True when notices written on their own (not through a command's own output) are to stay off."""
    return os.environ.get(QUIET_ENV, "").strip().lower() not in ("", "0", "no", "off")


@contextlib.contextmanager
def quiet_notices(quiet: bool) -> Iterator[None]:
    """While inside: :func:`notices_quiet` is True if ``quiet`` (else as it was); restored after."""
    if not quiet:
        yield
        return
    before = os.environ.get(QUIET_ENV)
    os.environ[QUIET_ENV] = "1"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(QUIET_ENV, None)
        else:
            os.environ[QUIET_ENV] = before


class Progress:
    """``progress(fraction)`` or ``progress.count(done)`` (with ``total``) while working,
    ``progress.line(text)`` for a permanent line, ``progress.done(summary)`` at the end."""

    def __init__(self, label: str, quiet: bool = False, delay: float = 1.0, stream: TextIO | None = None,
                 total: int | None = None) -> None:
        self.label, self.quiet, self.delay, self.total = label, quiet, delay, total
        self.stream = stream or sys.stderr
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty and isatty())
        self.t0 = time.perf_counter()
        self.shown = False  # a bar is on the current terminal line
        self.fraction = 0.0
        self.note = ""

    @property
    def live(self) -> bool:
        """True when calls with a fraction can show anything (a bar on a terminal): a caller that
        would pay for reporting progress (a flight leaves its one compiled call) can skip it."""
        return self.tty and not self.quiet

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def __call__(self, fraction: float) -> None:
        """Work done so far, as a fraction in [0, 1]."""
        self.fraction = min(max(fraction, 0.0), 1.0)
        if self.quiet or not self.tty:
            return
        elapsed = self.elapsed()
        if elapsed < self.delay and not self.shown:
            return
        self.shown = True
        n = int(_WIDTH * self.fraction)
        f = self.fraction
        eta = elapsed * (1 - f) / f if f > 0 else float("nan")
        tail = self.note or f"{elapsed:5.1f} s, eta {eta:4.1f} s"
        self.stream.write(f"\r{self.label:14s} [{'#' * n}{'.' * (_WIDTH - n)}] {100 * f:5.1f} %  {tail}\x1b[K")
        self.stream.flush()

    def count(self, done: int, note: str = "") -> None:
        """``done`` of ``total`` items finished; ``note`` replaces the time estimate in the bar."""
        self.note = f"{done}/{self.total}" + (f", {note}" if note else "")
        self(done / self.total if self.total else 1.0)

    def line(self, text: str) -> None:
        """A permanent line (on a terminal above the bar, which is redrawn below it)."""
        if self.quiet:
            return
        if self.tty and self.shown:
            self.stream.write("\r\x1b[K")
        self.stream.write(text + "\n")
        self.stream.flush()
        if self.tty and self.shown:
            self.shown = False
            self(self.fraction)

    def done(self, summary: str = "", bar: bool = True) -> None:
        """End of the work: the finished bar on a terminal (wiped instead if not ``bar``), then
        ``summary`` if given; one line elsewhere."""
        if self.quiet:
            return
        text = summary or f"{self.label}: done in {self.elapsed():.1f} s"
        if self.tty:
            if self.shown:
                if bar:
                    self.note = ""
                    self(1.0)
                    self.stream.write("\n")
                else:
                    self.stream.write("\r\x1b[K")
                self.stream.flush()
                self.shown = False  # not drawn again below the summary
            if summary:
                self.line(summary)
        else:
            self.line(text)
