"""Recording without a second process: the recorder process's work done in the loop's own.

For the lockstep campaign (``--pace flat-out`` on the built-in emulator), where nobody waits for a
deadline and a second process per worker only competes with the loops for the CPUs. There is no
process boundary, so there is no byte stream either: :class:`InlineBuffer` has the hand-off
buffer's interface (what :class:`.recorder.Recorder` and the sinks call) but gives the
:class:`.writer.RecordingWriter` the loop's own row tuples and the frame hook's arguments as
they come (:class:`.frames.FrameList`); the writer does its per-cycle work a batch at a time.
The same writer, batches, gauge check and encoder as the recorder process: the same file.

What it means for a crash: chunks are finished every flush interval (100 ms of wall time,
checked every ``batch_cycles`` cycles as the hand-off did), so a SIGKILL of the process loses what
it had not flushed, as a SIGKILL of both processes does in the two-process design, and leaves a
file without a footer for ``hman recover``. What it gives up: a killed *loop* no longer leaves a
finished, ``aborted`` recording behind (nobody is left to close it), and the writer's time is the
loop's (no deadline at flat-out pace, so nothing is late). The paced robot path keeps the process.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from . import wire
from .frames import FrameList
from .handoff import HANDOFF_CYCLES
from .schema import BATCH_CYCLES
from .spawn import RecorderError
from .writer import RecordingWriter, live_compression

#: cycles the writer collects before it writes their batches together (the numpy work per call,
#: ~40 small operations for the frames and the gauge check, is then shared by up to 10 batches);
#: a flush, every flush interval, writes everything anyway: what a SIGKILL loses is unchanged
WINDOW_CYCLES = 10 * BATCH_CYCLES

# .process is imported where it is used: ``python -m recognition.recording.process`` imports this
# package first, and a module imported before it runs as __main__ would run twice (runpy warns)


class InlineBuffer:
    """:class:`.handoff.HandoffBuffer`'s interface, straight into a writer in this process.

    Per cycle the loop only appends: each frame's tuple (``frame``, the master's frame hook),
    the row and its flags (:meth:`cycle`); :meth:`cycle_done` counts, and every
    ``WINDOW_CYCLES``, or every ``batch_cycles`` cycles to see whether a flush is due (which
    writes everything), it lets the writer work. A
    writer failure never reaches the loop: it is printed, the rest is counted as dropped and the
    file is finished at the end with what it has."""

    def __init__(
        self, writer: RecordingWriter, flush_interval_s: float, batch_cycles: int = HANDOFF_CYCLES
    ) -> None:
        self.w = writer
        store = writer.pending
        assert isinstance(store, FrameList)
        self._store = store
        self.frame: Callable[[float, int, bytes, bool], None] = store.hook
        self._rows, self._flags, self._ends, self._flat = writer.rows, writer.flags, writer.ends, store.flat
        self.interval = flush_interval_s
        self.next_flush = time.monotonic() + flush_interval_s
        self.check_every = max(1, batch_cycles)
        self.dead = False
        self.error = ""
        self.end: dict[str, Any] | None = None
        self._n = 0  # cycles handed over
        self._events = 0
        self._dropped = [0, 0, 0]  # cycles, frames, events
        self._next_check = self.check_every
        self._due = min(self._next_check, WINDOW_CYCLES)  # the next cycle count with work to do

    # ------------------------------------------------------------------ the loop's path
    def cycle(self, flags: int, row: Sequence[float]) -> None:
        """One cycle record, kept until its batch is written: ``tuple()`` returns the loop's row
        tuple itself (no copy) and copies anything mutable the loop might reuse."""
        self._rows.append(tuple(row))
        self._flags.append(flags)
        self._ends.append(self._store.base + (len(self._flat) >> 2))

    def cycle_done(self) -> None:
        n = self._n = self._n + 1
        if n >= self._due:
            self._service(n)

    def _service(self, n: int) -> None:
        """The window is full, or a flush may be due."""
        if self.dead:
            self._drop_pending()
            self._due = n + 1
            return
        w = self.w
        if len(self._rows) >= WINDOW_CYCLES:
            self._guard(self._write_full)
        if n >= self._next_check:
            self._next_check = n + self.check_every
            now = time.monotonic()
            if now >= self.next_flush and not self.dead:
                self._guard(w.flush)
                self.next_flush = now + self.interval
        self._due = min(self._next_check, n + max(1, WINDOW_CYCLES - len(self._rows)))

    def _write_full(self) -> None:
        lag = time.time() - self._rows[0][self.w.i_wall]  # the oldest record not yet in the file
        if lag > self.w.lag_max:
            self.w.lag_max = lag
        self.w.write_ready()

    def context(self, surface_x: float, kappa_probe: float) -> None:
        """The trial context changed during the cycle just recorded (NaN: unset)."""
        self._events += 1
        if not self._guard(self.w.context, surface_x, kappa_probe):
            self._dropped[2] += 1

    def event(self, source: int, t: float, action: str, what: str) -> None:
        self._events += 1
        a, wh = wire.event_fields(wire.event_text(action, what))  # as the hand-off record carries it
        if not self._guard(self.w.event, source, float(t), a, wh):
            self._dropped[2] += 1

    def message(self, msg: Mapping[str, Any]) -> None:
        """A tap's restitution, through JSON as the hand-off carries it (tuples become lists)."""
        self._events += 1
        if not self._guard(self.w.restitution, json.loads(json.dumps(msg))):
            self._dropped[2] += 1

    def control(self, msg: Mapping[str, Any]) -> bool:
        """BEGIN (metadata, channels: on disk before the first cycle) or END (the loop's counts and
        status, which reach the file's closing status even after a writer failure)."""
        if msg.get("op") == "end":
            self.end = dict(msg)
            return not self.dead
        return self._guard(self.w.begin_record, msg)

    def flush(self) -> None:
        """Nothing is held on the loop's side: the writer finishes the file at the end."""

    # ------------------------------------------------------------------ failures and counts
    def _guard(self, fn: Callable[..., Any], *args: Any) -> bool:
        if self.dead:
            return False
        try:
            fn(*args)
        except Exception as exc:  # a recorder bug must not stop the trial
            self.error = f"{type(exc).__name__}: {exc}"
            traceback.print_exc()
            self.dead = True
            self._drop_pending()
            return False
        return True

    def _drop_pending(self) -> None:
        cycles, frames = self.w.drop_pending()
        self._dropped[0] += cycles
        self._dropped[1] += frames

    @property
    def counts(self) -> dict[str, Any]:
        """What the loop handed over (sent, dropped), as :attr:`.handoff.HandoffBuffer.counts`."""
        return {
            "cycles_sent": self._n,
            "frames_sent": self._store.base + len(self._store),
            "events_sent": self._events,
            "cycles_dropped": self._dropped[0],
            "frames_dropped": self._dropped[1],
            "events_dropped": self._dropped[2],
            "backlog_max": 0,
            "backlog_cycles": 0,
            "blocking": 1,
        }


class InProcessWriter:
    """The recorder process's duties (:class:`.spawn.RecorderProcess`'s interface) in this process."""

    def __init__(self, path: Path, options: Mapping[str, Any], batch_cycles: int = HANDOFF_CYCLES) -> None:
        self.path = path
        self.options = dict(options)
        try:
            writer = RecordingWriter(
                path,
                chunk_size=int(self.options.get("chunk_size", 8 << 20)),
                pending=FrameList(),
                sequenced=False,
                compression=live_compression(self.options),
            )
        except OSError as exc:
            raise RecorderError(f"cannot create {path}: {exc.strerror or exc}") from None
        self.writer = writer
        self.buffer = InlineBuffer(writer, float(self.options.get("flush_interval_s", 0.1)), batch_cycles)
        self.report: dict[str, Any] | None = None

    @property
    def error(self) -> str:
        return self.buffer.error

    def wait_ready(self, timeout: float) -> dict[str, Any]:
        return {"ready": True, "pid": os.getpid(), "affinity": "in the loop's process"}

    def close_pipe(self) -> None:
        """End of the recording: finish the file (once)."""
        if self.report is None:
            from .process import finish_file

            self.report = finish_file(
                self.writer, self.writer.began, self.buffer.end, str(self.path), self.options, self.buffer.error
            )

    def wait_report(self, timeout: float) -> tuple[dict[str, Any] | None, str]:
        self.close_pipe()
        return self.report, ""

    def kill(self) -> None:
        self.close_pipe()
