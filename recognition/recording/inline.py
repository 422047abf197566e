"""Recording without a second process: the recorder process's work done in the loop's own.

For the lockstep campaign (``--pace flat-out`` on the built-in emulator), where nobody waits for a
deadline and a second process per worker only competes with the loops for the CPUs: the loop
packs its records into the same hand-off buffer (:mod:`.handoff`) and, every hand-off batch
(10 cycles), the same :class:`.process.Decoder` and :class:`.writer.RecordingWriter` parse and
write them synchronously. One code path for the format, one process.

What it means for a crash: the file is the recorder process's file, chunks finished every
flush interval (100 ms of wall time), so a SIGKILL of the process loses what it had not flushed,
as a SIGKILL of both processes does in the two-process design, and leaves a file without a
footer for ``hman recover``. What it gives up: a killed *loop* no longer leaves a finished,
``aborted`` recording behind (nobody is left to close it), and the writer's time is the loop's
(no deadline at flat-out pace, so nothing is late). The paced robot path keeps the process.
"""

from __future__ import annotations

import os
import traceback
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from .handoff import HandoffBuffer
from .spawn import RecorderError
from .writer import RecordingWriter

# .process is imported where it is used: ``python -m recognition.recording.process`` imports this
# package first, and a module imported before it runs as __main__ would run twice (runpy warns)


class DirectHandoff(HandoffBuffer):
    """A hand-off buffer whose "pipe" is a function taking every byte at once."""

    def __init__(
        self,
        feed: Callable[[bytes | memoryview], bool],
        n_columns: int,
        on_end: Callable[[Mapping[str, Any]], None] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(-1, n_columns, **kwargs)
        self.dead = False
        self._feed = feed
        self._on_end = on_end

    def _write(self, view: memoryview) -> int:
        if not self._feed(view):
            self.dead = True
            return -1
        return len(view)

    def _wait_room(self) -> bool:
        return True

    def write_waiting(self, data: memoryview | bytes, nc: int = 0, nf: int = 0, ne: int = 0) -> bool:
        if self.dead or not self._feed(data):
            self.dead = True
            self._drop(nc, nf, ne)
            return False
        return True

    def control(self, msg: Mapping[str, Any]) -> bool:
        """As the pipe's, except that after a writer failure the END record (the loop's counts
        and status) still reaches the file's closing status."""
        if not self.dead and super().control(msg):
            return True
        if self._on_end is not None and msg.get("op") == "end":
            self._on_end(msg)
        return False


class InProcessWriter:
    """The recorder process's duties (:class:`.spawn.RecorderProcess`'s interface) in this process."""

    def __init__(self, path: Path, options: Mapping[str, Any]) -> None:
        from .process import Decoder

        self.path = path
        self.options = dict(options)
        try:
            writer = RecordingWriter(path, chunk_size=int(self.options.get("chunk_size", 8 << 20)))
        except OSError as exc:
            raise RecorderError(f"cannot create {path}: {exc.strerror or exc}") from None
        self.decoder = Decoder(writer, float(self.options.get("flush_interval_s", 0.1)))
        self._buf = bytearray()
        self.error = ""
        self.report: dict[str, Any] | None = None

    def feed(self, data: bytes | memoryview) -> bool:
        """Parse and write what the loop handed over; False (and no more) after an error, which
        never reaches the loop: the file is still finished at the end with what it has."""
        if self.error or self.report is not None:
            return False
        buf = self._buf
        buf += data
        try:
            used = self.decoder.parse(buf)
            if used:
                del buf[:used]
            if self.decoder.began:
                self.decoder.maybe_flush()
        except Exception as exc:  # a recorder bug must not stop the trial
            self.error = f"{type(exc).__name__}: {exc}"
            traceback.print_exc()
            return False
        return True

    def end_record(self, msg: Mapping[str, Any]) -> None:
        """The loop's END record, handed over directly when the stream could not take it."""
        self.decoder.end = dict(msg)

    def wait_ready(self, timeout: float) -> dict[str, Any]:
        return {"ready": True, "pid": os.getpid(), "affinity": "in the loop's process"}

    def close_pipe(self) -> None:
        """End of the stream: finish the file (once)."""
        if self.report is None:
            from .process import finish_file

            self.report = finish_file(self.decoder, str(self.path), self.options, self.error)

    def wait_report(self, timeout: float) -> tuple[dict[str, Any] | None, str]:
        self.close_pipe()
        return self.report, ""

    def kill(self) -> None:
        self.close_pipe()
