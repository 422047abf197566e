"""The loop's side of the recorder: pack each cycle into a preallocated buffer, hand it over.

:meth:`Recorder.on_frame` (``HMan.frame_hook``) and :meth:`Recorder.on_cycle` (``Trial``'s
``on_cycle``) run on the loop thread. They only ``struct.pack_into`` a preallocated buffer and,
every ``batch_cycles`` cycles (10 ms), ``os.write`` it to a non-blocking pipe. No JSON, no MCAP,
no lock, no allocation on the normal path.

If the pipe is full (the recorder fell behind) the batch goes to a bounded backlog that later
cycles drain; past the bound it is dropped and counted. Everything is counted: the recorder
process compares what it received with what the loop handed over, and the closing status and
the ``hman run`` report say so when anything was late or lost. With ``blocking=True`` (flat-out
pace, where nobody waits for a deadline) the loop waits for room instead (up to 20 ms a cycle, then
the backlog): lossless back-pressure that never stalls the loop long enough to trip a heartbeat.
"""

from __future__ import annotations

import base64
import contextlib
import dataclasses
import json
import os
import select
import subprocess
import sys
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..record import COLUMNS
from . import wire
from .meta import sensor_metadata

if TYPE_CHECKING:
    from hman_driver.config import HManConfig
    from hman_driver.robot import HMan

    from ..trial import Trial, TrialResult

FLUSH_INTERVAL_S = 0.1  # recorder finishes a chunk at least this often: what a SIGKILL can lose
PIPE_SIZE = 1 << 20  # ≈ 1.5 s of records at 1 kHz in the kernel before the backlog is used
BACKLOG_CYCLES = 10_000  # loop-side backlog bound (≈ 10 s at 1 kHz, a few MB) before dropping
BLOCK_TIMEOUT_S = 10.0  # closing records: a recorder that takes no data this long is given up
STALL_MAX_S = 0.02  # blocking mode: the longest the loop waits for room in one hand-off
BATCH_CYCLES = 10  # cycles per write: 100 system calls a second at 1 kHz, ≤ 10 ms more in flight
PACKAGE_ROOT = Path(__file__).resolve().parents[2]  # the folder holding the realtime package


class RecorderError(RuntimeError):
    """The recorder process could not start or create the file."""


@dataclass
class RecorderReport:
    """What happened to the recording, for the run's report and the benchmark."""

    path: Path
    error: str = ""
    bytes: int = 0
    counts: dict[str, Any] = field(default_factory=dict)
    status: dict[str, Any] | None = None
    duration_s: float = 0.0  # robot-time span of the recorded cycles (= wall time at realtime pace)
    affinity: str = ""

    @property
    def dropped(self) -> int:
        c = self.counts
        return (
            int(c.get("cycles_dropped", 0))
            + int(c.get("frames_dropped", 0))
            + int(c.get("events_dropped", 0))
        )

    @property
    def missing(self) -> int:
        c = self.counts
        return (
            int(c.get("cycles_missing", 0))
            + int(c.get("frames_missing", 0))
            + int(c.get("events_missing", 0))
        )

    @property
    def behind(self) -> bool:
        """The recorder could not keep up at some point (backlog used or records dropped)."""
        backlog = bool(self.counts.get("backlog_max", 0)) and not self.counts.get("blocking")
        return backlog or self.dropped > 0

    @property
    def complete(self) -> bool:
        return not self.error and self.dropped == 0 and self.missing == 0 and bool(self.counts)

    @property
    def mb_per_min(self) -> float:
        return self.bytes / 1e6 / (self.duration_s / 60.0) if self.duration_s > 0 else 0.0

    def line(self) -> str:
        c = self.counts
        if not c:
            return f"recording {self.path}: FAILED: {self.error or 'no report from the recorder'}"
        return (
            f"recording {self.path}: {self.bytes / 1e6:.2f} MB ({self.mb_per_min:.1f} MB/min); "
            f"cycles {c['cycles_received']}/{c['cycles_sent']}, frames {c['frames_received']}/{c['frames_sent']}, "
            f"events {c['events_received']}/{c['events_sent']} received/sent; dropped "
            f"{c['cycles_dropped']} cycles, {c['frames_dropped']} frames; backlog max {c['backlog_max']} batches"
        )

    def warnings(self) -> list[str]:
        """The loud part: what the user must not overlook."""
        out = []
        if self.error:
            out.append(f"WARNING: recorder error: {self.error}")
        if self.dropped:
            c = self.counts
            out.append(
                f"WARNING: RECORDER FELL BEHIND: the loop dropped {c.get('cycles_dropped', 0)} cycle records, "
                f"{c.get('frames_dropped', 0)} frames and {c.get('events_dropped', 0)} events; "
                f"{self.path} is incomplete"
            )
        elif self.counts.get("backlog_max", 0) and not self.counts.get("blocking"):
            # (with back-pressure a backlog is the loop being held back, as intended)
            out.append(
                f"WARNING: the recorder fell behind (up to {self.counts['backlog_max']} batches waited in the "
                "loop's backlog); nothing was dropped"
            )
        if self.missing:
            out.append(f"WARNING: {self.missing} records handed over never reached the recorder")
        return out


def recorder_priority(cfg: HManConfig) -> int:
    """SCHED_FIFO priority for the recorder process at real-time pace: well below the loop's
    (it runs on other CPUs, but must never compete with it), above every ordinary process."""
    p = cfg.loop.realtime_priority
    return max(1, p // 8) if p > 0 else 0


def motor_velocity_matrix(robot: HMan) -> tuple[float, float, float, float]:
    """(q̇1, q̇2) = M (ẋ⊥, ẋ∥): the inverse kinematics is linear, so two probes give M."""
    a = robot.kin.inverse(1.0, 0.0)
    b = robot.kin.inverse(0.0, 1.0)
    return (a[0], b[0], a[1], b[1])


class Recorder:
    """One recording: a recorder process plus the loop's hand-off.

    >>> rec = Recorder(path, metadata={...}, attachments=[...]); rec.start()
    >>> ...; trial = Trial(robot, cfg, actions, on_cycle=rec.on_cycle)
    >>> rec.begin(robot, trial); result = trial.run(); report = rec.finish(result)
    """

    def __init__(
        self,
        path: str | Path,
        *,
        metadata: Mapping[str, Any] | None = None,
        attachments: Sequence[tuple[str, str, bytes]] = (),
        columns: Sequence[str] = COLUMNS,
        blocking: bool = False,
        loop_cpu: int | None = None,
        flush_interval_s: float = FLUSH_INTERVAL_S,
        backlog_cycles: int = BACKLOG_CYCLES,
        chunk_size: int = 8 << 20,
        rt_priority: int = 0,
        batch_cycles: int = BATCH_CYCLES,
    ) -> None:
        self.path = Path(path)
        self.metadata = dict(metadata or {})
        self.attachments = list(attachments)
        self.columns = tuple(columns)
        self.blocking = blocking
        ncpu = os.cpu_count() or 1
        self.loop_cpu = (ncpu - 1 if loop_cpu is None else loop_cpu) if ncpu > 1 else None
        self.options = {
            "flush_interval_s": flush_interval_s,
            "chunk_size": chunk_size,
            "avoid_cpu": self.loop_cpu,
            "rt_priority": rt_priority,
        }
        self.backlog_limit = backlog_cycles
        # loop-side state, preallocated
        self._cyc = wire.cycle_struct(len(self.columns))
        self.batch_cycles = batch_cycles
        self._buf = bytearray(wire.BUFFER_SIZE)
        self._mv = memoryview(self._buf)
        self._limit = wire.BUFFER_SIZE - wire.EVENT.size - wire.EVENT_TEXT_MAX  # room for any record
        self._off = 0
        self._seq = 0
        self._b_cycles = self._b_frames = self._b_events = 0
        self._backlog: deque[tuple[bytes, int, int, int]] = deque()
        self._backlog_cycles = 0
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
        self._trial_events: list[tuple[float, str, str]] = []
        self._driver_events: list[tuple[float, str, str]] = []
        self._n_trial = self._n_driver = 0
        self._stats: Any = None
        self._ctx: Any = None  # realtime.actions.Context of the trial: surface_x, kappa_probe
        self._sx: float | None = None
        self._kp: float | None = None
        self._md = self._mf = 0
        self._robot: HMan | None = None
        self._dead = False
        self._proc: subprocess.Popen[bytes] | None = None
        self._fd = -1
        self._status_fd = -1
        self._status_buf = b""
        self._began = False
        self.report: RecorderReport | None = None
        self.ready: dict[str, Any] = {}

    # ------------------------------------------------------------------ process
    def start(self) -> Recorder:
        """Start the recorder process (returns at once; :meth:`begin` waits for it)."""
        r, w = os.pipe()
        sr, sw = os.pipe()
        env = dict(os.environ)
        # the child imports this package however the parent found it (checkout or install)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(PACKAGE_ROOT), env.get("PYTHONPATH", "")) if p)
        cmd = [
            sys.executable,
            "-m",
            "realtime.recorder.process",
            "--data-fd",
            str(r),
            "--status-fd",
            str(sw),
            "--path",
            str(self.path),
            "--options",
            json.dumps(self.options),
        ]
        try:
            self._proc = subprocess.Popen(cmd, pass_fds=(r, sw), env=env, stdin=subprocess.DEVNULL)
        finally:
            os.close(r)
            os.close(sw)
        self._fd, self._status_fd = w, sr
        os.set_blocking(self._fd, False)
        self.pipe_size = 65536
        # A large pipe absorbs recorder stalls without touching the loop. With back-pressure
        # (blocking) it would only add lag: what sits in the pipe is lost on a SIGKILL.
        if not self.blocking:
            with contextlib.suppress(AttributeError, OSError):
                import fcntl

                fcntl.fcntl(self._fd, fcntl.F_SETPIPE_SZ, PIPE_SIZE)
                self.pipe_size = fcntl.fcntl(self._fd, fcntl.F_GETPIPE_SZ)
        return self

    def _status_line(self, timeout: float) -> dict[str, Any] | None:
        """The recorder's next JSON status line, or None on timeout / end of file."""
        deadline = time.monotonic() + timeout
        while b"\n" not in self._status_buf:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._status_fd], [], [], left)[0]:
                return None
            chunk = os.read(self._status_fd, 65536)
            if not chunk:
                return None
            self._status_buf += chunk
        line, _, self._status_buf = self._status_buf.partition(b"\n")
        return json.loads(line)

    def wait_ready(self, timeout: float = 60.0) -> dict[str, Any]:
        if self._proc is None:
            self.start()
        if not self.ready:
            msg = self._status_line(timeout)
            if msg is None:
                code = self._proc.poll()
                self._kill()
                if code is not None:
                    raise RecorderError(f"recorder process exited at start (exit code {code})")
                raise RecorderError(f"recorder process did not start within {timeout:.0f} s")
            if not msg.get("ready"):
                with contextlib.suppress(subprocess.TimeoutExpired):
                    self._proc.wait(5)
                raise RecorderError(msg.get("error", "recorder process failed"))
            self.ready = msg
        return self.ready

    def begin(
        self,
        robot: HMan | None,
        trial: Trial | None = None,
        *,
        sequence: Sequence[str] | None = None,
        period_s: float | None = None,
        qd_matrix: Sequence[float] | None = None,
        timeout: float = 60.0,
    ) -> None:
        """Wait for the recorder, write the BEGIN record (metadata, attachments, channels) and
        hook onto ``robot`` (frames, fresh flags, driver events) and ``trial`` (events)."""
        self.wait_ready(timeout)
        if sequence is None:
            sequence = trial.names if trial is not None else ()
        if period_s is None:
            period_s = (
                trial.cfg.period_s if trial is not None else robot.period if robot is not None else 1e-3
            )
        if qd_matrix is None:
            qd_matrix = motor_velocity_matrix(robot) if robot is not None else (0.0, 0.0, 0.0, 0.0)
        info = {
            "op": "begin",
            "metadata": {**self.metadata, **sensor_metadata(robot)},  # the sensor is known after set-up
            "attachments": [(n, m, base64.b64encode(d).decode()) for n, m, d in self.attachments],
            "columns": list(self.columns),
            "period_s": period_s,
            "sequence": list(sequence),
            "motor_velocity_matrix": list(qd_matrix),
            "start_wall": time.time(),
        }
        self._control(info)
        self._began = True
        if trial is not None:
            self.watch_events(trial.ctx.events)
            self._ctx = trial.ctx
        if robot is not None:
            self.attach(robot)

    def attach(self, robot: HMan) -> None:
        self._robot = robot
        self._stats = robot.stats
        self._md, self._mf = robot.stats.missed_drive_cycles, robot.stats.missed_force_cycles
        self._driver_events = robot.events
        self._n_driver = len(robot.events)
        robot.frame_hook = self.on_frame

    def watch_events(self, events: list[tuple[float, str, str]]) -> None:
        self._trial_events = events
        self._n_trial = len(events)

    def detach(self) -> None:
        r = self._robot
        if r is not None and getattr(r, "frame_hook", None) == self.on_frame:
            r.frame_hook = None

    # ------------------------------------------------------------------ the loop's path
    def on_frame(self, timestamp: float, can_id: int, data: bytes, is_rx: bool) -> None:
        """``HMan.frame_hook``: pack one frame (it goes with its cycle's record)."""
        off = self._off
        if off + wire.FRAME.size > self._limit:
            self._send()
            off = 0
        wire.FRAME.pack_into(self._buf, off, wire.K_FRAME, timestamp, can_id, len(data), is_rx, data)
        self._off = off + wire.FRAME.size
        self._b_frames += 1

    def on_cycle(self, row: Sequence[float]) -> None:
        """``Trial(on_cycle=…)``: pack the cycle record; every ``batch_cycles`` cycles hand the
        buffer over in one write (fewer system calls on the loop's path)."""
        st = self._stats
        if st is not None:
            md, mf = st.missed_drive_cycles, st.missed_force_cycles
            flags = (md == self._md) | ((mf == self._mf) << 1)
            self._md, self._mf = md, mf
        else:
            flags = 3
        if self._off + self._cyc.size > self._limit:
            self._send()
        self._cyc.pack_into(self._buf, self._off, wire.K_CYCLE, self._seq, flags, *row)
        self._off += self._cyc.size
        self._seq += 1
        self._b_cycles += 1
        ctx = self._ctx
        if ctx is not None and (ctx.surface_x != self._sx or ctx.kappa_probe != self._kp):
            self._pack_context(ctx)
        if len(self._trial_events) != self._n_trial or len(self._driver_events) != self._n_driver:
            self._pack_events()
        if self._b_cycles >= self.batch_cycles:
            self._send()

    def _pack_context(self, ctx: Any) -> None:
        """The trial context the estimator depends on changed (surface found, probe κ)."""
        self._sx, self._kp = ctx.surface_x, ctx.kappa_probe
        if self._off + wire.CONTEXT.size > self._limit:
            self._send()
        nan = float("nan")
        sx = nan if self._sx is None else float(self._sx)
        kp = nan if self._kp is None else float(self._kp)
        wire.CONTEXT.pack_into(self._buf, self._off, wire.K_CONTEXT, sx, kp)
        self._off += wire.CONTEXT.size
        self._b_events += 1

    def _pack_events(self) -> None:
        """New trial/driver events since the last cycle (rare: allocation is fine here)."""
        for src, events, start in (
            (wire.SRC_TRIAL, self._trial_events, self._n_trial),
            (wire.SRC_DRIVER, self._driver_events, self._n_driver),
        ):
            for t, action, what in events[start:]:
                text = (str(action) + "\0" + str(what)).encode("utf-8", "replace")[: wire.EVENT_TEXT_MAX]
                size = wire.EVENT.size + len(text)
                if self._off + size > self._limit:
                    self._send()
                wire.EVENT.pack_into(self._buf, self._off, wire.K_EVENT, src, float(t), len(text))
                self._off += wire.EVENT.size
                self._buf[self._off : self._off + len(text)] = text
                self._off += len(text)
                self._b_events += 1
        self._n_trial = len(self._trial_events)
        self._n_driver = len(self._driver_events)

    def _write(self, view: memoryview | bytes) -> int:
        """Non-blocking write: bytes written (0 when the pipe is full), -1 if the recorder is gone."""
        try:
            return os.write(self._fd, view)
        except BlockingIOError:
            return 0
        except OSError:  # EPIPE: the recorder process is gone; count, never raise into the loop
            self._dead = True
            return -1

    def _send(self) -> None:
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
        if self._dead:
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
        return bool(select.select([], [self._fd], [], STALL_MAX_S)[1])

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

    def _write_waiting(self, data: memoryview | bytes, nc: int = 0, nf: int = 0, ne: int = 0) -> bool:
        """Write all of ``data``, waiting for room (blocking mode and closing records)."""
        view = memoryview(data)
        deadline = time.monotonic() + BLOCK_TIMEOUT_S
        while view:
            try:
                k = os.write(self._fd, view)
                view = view[k:]
                deadline = time.monotonic() + BLOCK_TIMEOUT_S
            except BlockingIOError:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                select.select([], [self._fd], [], min(left, 0.5))
            except OSError:
                break
        if view:
            self._dead = True
            self._drop(nc, nf, ne)
            return False
        return True

    def _control(self, msg: Mapping[str, Any]) -> None:
        data = json.dumps(msg).encode()
        if not self._write_waiting(wire.CONTROL.pack(wire.K_CONTROL, len(data)) + data):
            raise RecorderError("recorder process does not take data")

    # ------------------------------------------------------------------ closing
    def finish(
        self,
        result: TrialResult | None = None,
        *,
        status: str | None = None,
        reason: str | None = None,
        timeout: float = 60.0,
    ) -> RecorderReport:
        """Detach, hand over the rest (events, restitution, closing status) and wait for the
        recorder to finish the file. Safe to call more than once."""
        if self.report is not None:
            return self.report
        self.detach()
        if self._began and not self._dead:
            with contextlib.suppress(OSError, RecorderError):
                self._pack_events()
                while self._backlog and not self._dead:  # in order: the backlog first
                    data, nc, nf, ne = self._backlog.popleft()
                    self._backlog_cycles -= nc
                    self._write_waiting(data, nc, nf, ne)
                if self._off:  # what is left: frames after the last cycle, late events
                    nc, nf, ne = self._b_cycles, self._b_frames, self._b_events
                    self.counts["cycles_sent"] += nc
                    self.counts["frames_sent"] += nf
                    self.counts["events_sent"] += ne
                    self._write_waiting(bytes(self._mv[: self._off]), nc, nf, ne)
                    self._off = 0
                    self._b_cycles = self._b_frames = self._b_events = 0
                end: dict[str, Any] = {"op": "end", "handoff": dict(self.counts)}
                if result is not None:
                    rest = result.restitution
                    end.update(
                        status=status or result.status,
                        reason=result.reason if reason is None else reason,
                        timing=result.timing.as_dict(),
                        estimates=dict(result.estimates),
                        restitution={**dataclasses.asdict(rest), "ok": rest.ok} if rest is not None else None,
                    )
                else:
                    end.update(status=status or "aborted", reason=reason or "", timing=None, estimates={})
                self._control(end)
        self._close_pipe()
        rep = RecorderReport(self.path, affinity=str(self.ready.get("affinity", "")))
        if self._proc is not None:
            msg = self._status_line(timeout) if self._status_fd >= 0 else None
            if msg is not None:
                rep.error = msg.get("error", "")
                rep.bytes = int(msg.get("bytes", 0))
                rep.counts = dict(msg.get("counts") or {})
                rep.status = msg.get("status")
                rep.duration_s = float(msg.get("duration_s", 0.0))
            else:
                code = self._proc.poll()
                rep.error = (
                    f"recorder did not finish within {timeout:.0f} s"
                    if code is None
                    else f"recorder process exited without a report (exit code {code})"
                )
            try:
                self._proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self._kill()
            if self._status_fd >= 0:
                os.close(self._status_fd)
                self._status_fd = -1
        if not self._began:  # nothing but a header: no trial was recorded
            self.path.unlink(missing_ok=True)
            rep.error = rep.error or "no trial was recorded (stopped before it began)"
        elif not rep.bytes and self.path.exists():
            rep.bytes = self.path.stat().st_size
        self.report = rep
        return rep

    def _close_pipe(self) -> None:
        if self._fd >= 0:
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = -1
            self._dead = True

    def _kill(self) -> None:
        self._close_pipe()
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(5)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()

    def __enter__(self) -> Recorder:
        if self._proc is None:
            self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        if self.report is None:
            if exc_type is None:
                why = "recording closed without a trial result"
            elif issubclass(exc_type, KeyboardInterrupt):
                why = "interrupted before the trial finished"
            else:
                why = f"{exc_type.__name__}: {exc}"
            self.finish(status="aborted", reason=why)
