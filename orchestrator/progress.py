"""A small progress bar on stderr, shown only for work that takes longer than a second."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, label: str, quiet: bool = False, delay: float = 1.0, stream=None) -> None:
        self.label, self.quiet, self.delay = label, quiet, delay
        self.stream = stream or sys.stderr
        self.t0 = time.perf_counter()
        self.shown = False

    def __call__(self, fraction: float) -> None:
        if self.quiet:
            return
        elapsed = time.perf_counter() - self.t0
        if elapsed < self.delay and not self.shown:
            return
        self.shown = True
        n = int(30 * min(max(fraction, 0.0), 1.0))
        eta = elapsed * (1 - fraction) / fraction if fraction > 0 else float("nan")
        self.stream.write(f"\r{self.label:14s} [{'#' * n}{'.' * (30 - n)}] {100 * fraction:5.1f} %  "
                          f"{elapsed:5.1f} s, eta {eta:4.1f} s")
        self.stream.flush()

    def done(self) -> None:
        if self.shown and not self.quiet:
            self(1.0)
            self.stream.write("\n")
            self.stream.flush()
