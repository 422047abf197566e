"""A progress bar with an ETA on a terminal; a plain line every few seconds anywhere else.

No dependency: a bar redrawn in place with ``\\r`` when the stream is a TTY, and when it is not
(a log, a pipe, a test) one line at the start, every ``every_s`` seconds and at the end, so a
log is not flooded and still shows that the work moves.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

BAR_WIDTH = 28


def eta_s(done: int, total: int, elapsed_s: float) -> float | None:
    """Seconds left at the mean rate so far; None before the first unit is done."""
    if done <= 0 or total <= 0 or elapsed_s <= 0:
        return None
    return max(0.0, elapsed_s * (total - done) / done)


def _dur(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else f"{s // 60:.0f} min {s % 60:02.0f} s"


class Progress:
    """``update(done, total, note)`` reports; ``line(done, total, note)`` is the text shown."""

    def __init__(
        self,
        prefix: str,
        what: str,
        *,
        stream: TextIO | None = None,
        every_s: float = 10.0,
        tty: bool | None = None,
        clock=time.monotonic,  # type: ignore[no-untyped-def]
    ) -> None:
        self.prefix, self.what = prefix, what
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.every_s = every_s
        self.clock = clock
        self.t0 = clock()
        self.shown: float | None = None
        self.drawn = False

    def line(self, done: int, total: int, note: str = "") -> str:
        elapsed = self.clock() - self.t0
        eta = eta_s(done, total, elapsed)
        tail = f", ETA {_dur(eta)}" if eta is not None and done < total else ""
        return f"{self.prefix} {self.what} {done}/{total}{note}, {_dur(elapsed)}{tail}"

    def update(self, done: int, total: int, note: str = "") -> None:
        now = self.clock() - self.t0
        if self.tty:
            frac = done / total if total > 0 else 1.0
            fill = round(BAR_WIDTH * frac)
            bar = "#" * fill + "." * (BAR_WIDTH - fill)
            self.stream.write(f"\r[{bar}] {self.line(done, total, note)}\x1b[K")
            if done >= total:
                self.stream.write("\n")
            self.stream.flush()
            self.drawn = done < total
            return
        if done == 0 or done >= total or self.shown is None or now - self.shown >= self.every_s:
            if done >= total and self.shown is not None and self.last == (done, total):
                return  # the end is printed once
            self.shown = now
            self.last = (done, total)
            print(self.line(done, total, note), file=self.stream, flush=True)

    last: tuple[int, int] = (-1, -1)
