"""The loop's side of the recorder: a preallocated buffer handed over a non-blocking pipe.

:class:`HandoffBuffer` packs records (:mod:`.wire`) with ``struct.pack_into`` and, every
``batch_cycles`` cycles (10 ms), hands the buffer over with one ``os.write`` to the recorder
process. No JSON, no MCAP, no lock, no allocation on the normal path.

If the pipe is full (the recorder fell behind) the batch goes to a bounded backlog that later
cycles drain; past the bound it is dropped and counted. Everything is counted: the recorder
process compares what it received with what the loop handed over, and the closing status and
the ``hman run`` report say so when anything was late or lost. With ``blocking=True`` (flat-out
pace, where nobody waits for a deadline) the loop waits for room instead (up to 20 ms a cycle, then
the backlog): lossless back-pressure that never stalls the loop long enough to trip a heartbeat.
"""

from __future__ import annotations

import json
import os
import select
import time
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

from . import wire

BACKLOG_CYCLES = 10_000  # loop-side backlog bound (≈ 10 s at 1 kHz, a few MB) before dropping
BLOCK_TIMEOUT_S = 10.0  # closing records: a recorder that takes no data this long is given up
STALL_MAX_S = 0.02  # blocking mode: the longest the loop waits for room in one hand-off
HANDOFF_CYCLES = 10  # cycles per write: 100 system calls a second at 1 kHz, ≤ 10 ms more in flight


class HandoffBuffer:
    """The records the loop hands the recorder process, in order, over the pipe ``fd``."""

    def __init__(
        self,
        fd: int,
        n_columns: int,
        *,
        blocking: bool = False,
        backlog_cycles: int = BACKLOG_CYCLES,
        batch_cycles: int = HANDOFF_CYCLES,
    ) -> None:
        self.fd = fd
        self.blocking = blocking
        self.backlog_limit = backlog_cycles
        self.batch_cycles = batch_cycles
        self._cyc = wire.cycle_struct(n_columns)
        self._buf = bytearray(wire.BUFFER_SIZE)
        self._mv = memoryview(self._buf)
        self._limit = wire.BUFFER_SIZE - wire.EVENT.size - wire.EVENT_TEXT_MAX  # room for any record
        self._off = 0
        self._seq = 0
        self._b_cycles = self._b_frames = self._b_events = 0
        self._backlog: deque[tuple[bytes, int, int, int]] = deque()
        self._backlog_cycles = 0
        self.dead = fd < 0  # the recorder process is gone: count, never raise into the loop
        self.counts = {
            "cycles_sent": 0,
            "frames_sent": 0,
            "events_sent": 0,
            "cycles_dropped": 0,
            "frames_dropped": 0,
            "events_dropped": 0,
            "backlog_max": 0,
            "backlog_cycles": 0,
            "blocking": int(blocking),
        }

    # ------------------------------------------------------------------ packing (the loop's path)
    def frame(self, timestamp: float, can_id: int, data: bytes, is_rx: bool) -> None:
        """One CAN frame (it goes with the cycle record that follows)."""
        off = self._off
        if off + wire.FRAME.size > self._limit:
            self.send()
            off = 0
        wire.FRAME.pack_into(self._buf, off, wire.K_FRAME, timestamp, can_id, len(data), is_rx, data)
        self._off = off + wire.FRAME.size
        self._b_frames += 1

    def cycle(self, flags: int, row: Sequence[float]) -> None:
        """One cycle record; every ``batch_cycles`` cycles the buffer is handed over."""
        if self._off + self._cyc.size > self._limit:
            self.send()
        self._cyc.pack_into(self._buf, self._off, wire.K_CYCLE, self._seq, flags, *row)
        self._off += self._cyc.size
        self._seq += 1
        self._b_cycles += 1

    def cycle_done(self) -> None:
        """After a cycle's records: hand the buffer over when a batch is full."""
        if self._b_cycles >= self.batch_cycles:
            self.send()

    def context(self, surface_x: float, kappa_probe: float) -> None:
        """The trial context changed during the cycle just packed (NaN: unset)."""
        if self._off + wire.CONTEXT.size > self._limit:
            self.send()
        wire.CONTEXT.pack_into(self._buf, self._off, wire.K_CONTEXT, surface_x, kappa_probe)
        self._off += wire.CONTEXT.size
        self._b_events += 1

    def event(self, source: int, t: float, action: str, what: str) -> None:
        text = wire.event_text(action, what)
        size = wire.EVENT.size + len(text)
        if self._off + size > self._limit:
            self.send()
        wire.EVENT.pack_into(self._buf, self._off, wire.K_EVENT, source, float(t), len(text))
        self._off += wire.EVENT.size
        self._buf[self._off : self._off + len(text)] = text
        self._off += len(text)
        self._b_events += 1

    def message(self, msg: Mapping[str, Any]) -> None:
        """A rare JSON record (a tap's restitution) in line with the cycles, counted as an event."""
        data = json.dumps(msg).encode()
        size = wire.CONTROL.size + len(data)
        if self._off + size > self._limit:
            self.send()
        wire.CONTROL.pack_into(self._buf, self._off, wire.K_CONTROL, len(data))
        self._off += wire.CONTROL.size
        self._buf[self._off : self._off + len(data)] = data
        self._off += len(data)
        self._b_events += 1

    # ------------------------------------------------------------------ handing over
    def _write(self, view: memoryview | bytes) -> int:
        """Non-blocking write: bytes written (0 when the pipe is full), -1 if the recorder is gone."""
        try:
            return os.write(self.fd, view)
        except BlockingIOError:
            return 0
        except OSError:  # EPIPE: the recorder process is gone; count, never raise into the loop
            self.dead = True
            return -1

    def send(self) -> None:
        """Hand the buffer over: write what the pipe takes, keep the rest in order in the backlog.
        The stream has one writer, so a partial write is fine as long as the rest follows."""
        n = self._off
        if n == 0:
            return
        self._off = 0
        nc, nf, ne = self._b_cycles, self._b_frames, self._b_events
        self._b_cycles = self._b_frames = self._b_events = 0
        c = self.counts
        c["cycles_sent"] += nc
        c["frames_sent"] += nf
        c["events_sent"] += ne
        if self.dead:
            self._drop(nc, nf, ne)
            return
        if self._backlog:
            self._queue(bytes(self._mv[:n]), nc, nf, ne)
            self._drain()
            return
        mv = self._mv
        k = self._write(mv[:n])
        if k < n and k >= 0 and self.blocking and self._wait_room():
            k2 = self._write(mv[k:n])
            k = k + k2 if k2 >= 0 else -1
        if k < 0:
            self._drop(nc, nf, ne)
        elif k < n:
            # a started batch must be finished, whatever the bound: the stream stays whole
            self._queue(bytes(mv[k:n]), nc, nf, ne, started=k > 0)

    def _wait_room(self) -> bool:
        """Blocking mode: wait for room in the pipe, at most STALL_MAX_S (a longer stall of the
        loop would trip the drives' heartbeat timeout; past it the batch goes to the backlog)."""
        return bool(select.select([], [self.fd], [], STALL_MAX_S)[1])

    def _drop(self, nc: int, nf: int, ne: int) -> None:
        c = self.counts
        c["cycles_dropped"] += nc
        c["frames_dropped"] += nf
        c["events_dropped"] += ne

    def _queue(self, data: bytes, nc: int, nf: int, ne: int, started: bool = False) -> None:
        if not started and self._backlog_cycles + nc > self.backlog_limit:
            self._drop(nc, nf, ne)
            return
        self._backlog.append((data, nc, nf, ne))
        self._backlog_cycles += nc
        self.counts["backlog_cycles"] += nc
        if len(self._backlog) > self.counts["backlog_max"]:
            self.counts["backlog_max"] = len(self._backlog)

    def _drain(self, limit: int = 32) -> None:
        q = self._backlog
        waited = False  # blocking mode: one wait (≤ STALL_MAX_S) per cycle at most
        for _ in range(limit):
            if not q:
                return
            data, nc, nf, ne = q[0]
            k = self._write(data)
            if k < 0:
                while q:
                    _, nc, nf, ne = q.popleft()
                    self._drop(nc, nf, ne)
                self._backlog_cycles = 0
                return
            if k < len(data):
                if k:
                    q[0] = (data[k:], nc, nf, ne)
                if self.blocking and not waited and self._wait_room():
                    waited = True
                    continue
                return
            q.popleft()
            self._backlog_cycles -= nc

    def write_waiting(self, data: memoryview | bytes, nc: int = 0, nf: int = 0, ne: int = 0) -> bool:
        """Write all of ``data``, waiting for room (blocking mode and closing records)."""
        view = memoryview(data)
        deadline = time.monotonic() + BLOCK_TIMEOUT_S
        while view:
            try:
                k = os.write(self.fd, view)
                view = view[k:]
                deadline = time.monotonic() + BLOCK_TIMEOUT_S
            except BlockingIOError:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                select.select([], [self.fd], [], min(left, 0.5))
            except OSError:
                break
        if view:
            self.dead = True
            self._drop(nc, nf, ne)
            return False
        return True

    def control(self, msg: Mapping[str, Any]) -> bool:
        """A control record (BEGIN, END), written whole, waiting for room; False if it could not."""
        data = json.dumps(msg).encode()
        return self.write_waiting(wire.CONTROL.pack(wire.K_CONTROL, len(data)) + data)

    def flush(self) -> None:
        """Everything still held, in order, waiting for room: the backlog, then the buffer."""
        while self._backlog and not self.dead:
            data, nc, nf, ne = self._backlog.popleft()
            self._backlog_cycles -= nc
            self.write_waiting(data, nc, nf, ne)
        if self._off:  # frames after the last cycle, late events
            nc, nf, ne = self._b_cycles, self._b_frames, self._b_events
            self.counts["cycles_sent"] += nc
            self.counts["frames_sent"] += nf
            self.counts["events_sent"] += ne
            self.write_waiting(bytes(self._mv[: self._off]), nc, nf, ne)
            self._off = 0
            self._b_cycles = self._b_frames = self._b_events = 0
