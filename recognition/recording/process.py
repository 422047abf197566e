"""The recorder process: reads the hand-off pipe, decodes, writes the MCAP file.

Started by :class:`recording.Recorder` before the loop runs, as
``python -m recognition.recording.process`` with the pipes passed as file descriptors (a fresh
interpreter: nothing of the loop's process — bus, emulator threads, ``__main__`` — is copied or
re-run), and pinned away from the loop's CPU. It ignores SIGINT and SIGTERM: a Ctrl-C reaches the whole process group, and the
recording must outlive the loop long enough to be closed. It ends when the loop closes the pipe
(after its END record) or dies (end of file without END): either way the file is finished.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import time
import traceback
from collections.abc import Mapping
from typing import Any

from . import wire
from .recover import compact
from .writer import RecordingWriter, live_compression

POLL_S = 0.005  # idle wait between pipe reads: batches reads, keeps wake-ups off the loop's path
READ_MAX = 1 << 20


def pin_away(avoid_cpu: int | None) -> str:
    """Run on every CPU but the loop's, where there are at least two."""
    if avoid_cpu is None or not hasattr(os, "sched_setaffinity"):
        return "not pinned"
    # Start from every CPU, not the inherited mask: a parent thread already pinned to the loop's
    # CPU (a previous trial in the same process) would otherwise leave nothing else.
    every = set(range(os.cpu_count() or 1))
    why = f"no CPU but {avoid_cpu} available"
    for cpus in (every - {avoid_cpu}, os.sched_getaffinity(0) - {avoid_cpu}):
        if not cpus:
            continue
        try:
            os.sched_setaffinity(0, cpus)
            return f"pinned to CPU(s) {','.join(map(str, sorted(cpus)))}"
        except OSError as exc:  # outside this process's cpuset: try the inherited set
            why = str(exc.strerror)
    return f"not pinned ({why})"


def raise_priority(rt_priority: int, nice: int = -5) -> str:
    """Run ahead of ordinary processes where allowed: SCHED_FIFO at ``rt_priority`` (below the
    loop's, on other CPUs) when > 0, else a lower nice value. A starved recorder lags: it loses
    more on a crash and, once the loop's backlog is full, records are dropped."""
    if rt_priority > 0 and hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
            return f"SCHED_FIFO {rt_priority}"
        except OSError:
            pass  # not permitted: fall back to nice
    try:
        os.nice(nice)
        return f"nice {nice}"
    except OSError:
        return "default priority (raising it not permitted)"


class Decoder:
    """Hand-off records → :class:`RecordingWriter` calls; finishes chunks on time."""

    def __init__(self, writer: RecordingWriter, flush_interval_s: float) -> None:
        self.w = writer
        self.interval = flush_interval_s
        self.next_flush = time.monotonic() + flush_interval_s
        self.cycle_rec: Any = None
        self.end: dict[str, Any] | None = None
        self.began = False

    def maybe_flush(self) -> None:
        now = time.monotonic()
        if now >= self.next_flush:
            self.w.flush()
            self.next_flush = now + self.interval

    def parse(self, buf: bytearray) -> int:
        """Handle every complete record in ``buf``; return the bytes consumed."""
        pos, n = 0, len(buf)
        w = self.w
        event, control, fsize = wire.EVENT, wire.CONTROL, wire.FRAME.size
        while pos < n:
            kind = buf[pos]
            if kind == wire.K_FRAME:  # a cycle's frames come in a run: one slice of it
                end = pos
                while end + fsize <= n and buf[end] == wire.K_FRAME:
                    end += fsize
                if end == pos:
                    break
                w.frames_run(bytes(buf[pos:end]))
                pos = end
            elif kind == wire.K_CYCLE:
                rec = self.cycle_rec
                if rec is None:
                    raise ValueError("cycle record before BEGIN")
                if pos + rec.size > n:
                    break
                vals = rec.unpack_from(buf, pos)
                w.cycle(vals[1], vals[2], vals[3:])
                pos += rec.size
                self.maybe_flush()
            elif kind == wire.K_CONTEXT:
                if pos + wire.CONTEXT.size > n:
                    break
                _, sx, kp = wire.CONTEXT.unpack_from(buf, pos)
                w.context(sx, kp)
                pos += wire.CONTEXT.size
            elif kind == wire.K_EVENT:
                if pos + event.size > n:
                    break
                _, src, t, length = event.unpack_from(buf, pos)
                end = pos + event.size + length
                if end > n:
                    break
                action, what = wire.event_fields(bytes(buf[pos + event.size : end]))
                w.event(src, t, action, what)
                pos = end
            elif kind == wire.K_CONTROL:
                if pos + control.size > n:
                    break
                _, length = control.unpack_from(buf, pos)
                end = pos + control.size + length
                if end > n:
                    break
                self.control(json.loads(bytes(buf[pos + control.size : end])))
                pos = end
            else:
                raise ValueError(f"hand-off stream out of step: record kind {kind} at byte {pos}")
        return pos

    def control(self, msg: dict[str, Any]) -> None:
        if msg["op"] == "begin":
            self.w.begin_record(msg)
            self.cycle_rec = wire.cycle_struct(len(msg["columns"]))
            self.began = True
        elif msg["op"] == "end":
            self.end = msg
        elif msg["op"] == "restitution":
            self.w.restitution(msg)

    def run(self, fd: int) -> None:
        """Read until end of file (the loop closed the pipe or died)."""
        os.set_blocking(fd, False)
        buf = bytearray()
        while True:
            try:
                chunk = os.read(fd, READ_MAX)
            except BlockingIOError:
                chunk = None
            except InterruptedError:
                continue
            if chunk == b"":
                break
            if chunk:
                buf += chunk
                used = self.parse(buf)
                if used:
                    del buf[:used]
            if self.began:
                self.maybe_flush()
            if chunk is None or len(chunk) < READ_MAX // 4:
                time.sleep(POLL_S)
        if buf:
            self.parse(buf)


def _send_status(fd: int, msg: dict[str, Any]) -> None:
    """One JSON line on the status pipe to the loop's process."""
    data = (json.dumps(msg) + "\n").encode()
    while data:
        data = data[os.write(fd, data) :]


def recorder_main(data_fd: int, status_fd: int, path: str, options: dict[str, Any]) -> None:
    """Entry point of the recorder process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    pinned = pin_away(options.get("avoid_cpu")) + ", " + raise_priority(int(options.get("rt_priority", 0)))
    try:
        writer = RecordingWriter(
            path, chunk_size=int(options.get("chunk_size", 8 << 20)), compression=live_compression(options)
        )
    except OSError as exc:
        _send_status(status_fd, {"ready": False, "error": f"cannot create {path}: {exc.strerror or exc}"})
        return
    _send_status(status_fd, {"ready": True, "pid": os.getpid(), "affinity": pinned})
    dec = Decoder(writer, float(options.get("flush_interval_s", 0.1)))
    error = ""
    try:
        dec.run(data_fd)
    except Exception as exc:  # a bug here must still leave a finished file behind
        error = f"{type(exc).__name__}: {exc}"
        traceback.print_exc()
    report = finish_file(dec.w, dec.began, dec.end, path, options, error)
    with contextlib.suppress(OSError):  # the loop's process may be gone; the file is finished anyway
        _send_status(status_fd, report)


def finish_file(
    writer: RecordingWriter,
    began: bool,
    end: dict[str, Any] | None,
    path: str,
    options: Mapping[str, Any],
    error: str = "",
) -> dict[str, Any]:
    """Close the recording ``writer`` wrote (status, summary, compaction), ``end`` the loop's END
    record (None: it never came): the report for the loop."""
    report: dict[str, Any] = {"error": error, "path": path}
    try:
        if began:
            msg = writer.end(end)
            report["status"] = msg
            report["counts"] = msg["recorder"]
        writer.close()
        if began and options.get("compact", True):
            try:  # the finished file with large chunks (smaller); the original on failure
                compact(path)
            except Exception as exc:  # the small-chunk file is finished and valid: keep it
                report["note"] = f"not compacted ({type(exc).__name__}: {exc})"
        report["bytes"] = os.path.getsize(path)
    except Exception as exc:  # pragma: no cover - disk full and the like
        report["error"] = (error + "; " if error else "") + f"closing {path}: {type(exc).__name__}: {exc}"
    report["duration_s"] = writer.duration_s if began else 0.0
    return report


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m recognition.recording.process", description=__doc__)
    p.add_argument("--data-fd", type=int, required=True, help="read end of the hand-off pipe")
    p.add_argument("--status-fd", type=int, required=True, help="write end of the status pipe")
    p.add_argument("--path", required=True)
    p.add_argument("--options", default="{}", help="JSON: flush_interval_s, chunk_size, avoid_cpu")
    a = p.parse_args(argv)
    recorder_main(a.data_fd, a.status_fd, a.path, json.loads(a.options))
    return 0


if __name__ == "__main__":
    sys.exit(main())
