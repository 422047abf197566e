"""One recording of one trial: the hand-off buffer, the recorder process and the event sinks.

:class:`Recorder` is what the loop's code uses; it only joins the three pieces:

* :class:`.handoff.HandoffBuffer` — the records the loop packs and hands over the pipe;
* :class:`.spawn.RecorderProcess` — the writer process (``python -m recognition.recording.process``),
  started before the loop, pinned away from its CPU, finishing the file when the pipe closes;
* :class:`.sinks.RobotSink` / :class:`.sinks.TrialSink` — what is watched each cycle: frames,
  freshness flags and driver events on the robot; events, context and taps on the trial.

>>> rec = Recorder(path, columns=COLUMNS, metadata={...}, attachments=[...]).start()
>>> trial = Trial(robot, cfg, actions, on_cycle=rec.on_cycle)
>>> rec.begin(robot, trial); result = trial.run(); report = rec.finish(result)
"""

from __future__ import annotations

import base64
import contextlib
import dataclasses
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .gauges import METADATA_KEY as GAUGE_METADATA_KEY
from .gauges import GaugeWrench
from .handoff import BACKLOG_CYCLES, HANDOFF_CYCLES, HandoffBuffer
from .inline import InlineBuffer, InProcessWriter
from .sinks import RobotSink, TrialSink
from .spawn import RecorderError, RecorderProcess

if TYPE_CHECKING:
    from hman_driver.config import HManConfig
    from hman_driver.robot import HMan

# The loop's trial and its result are duck-typed here (this package may not import realtime):
# a trial has ``names``, ``cfg.period_s``, ``ctx`` and ``restitution`` (see .sinks); a result
# has ``status``, ``reason``, ``timing.as_dict()``, ``estimates`` and ``restitution``.
Trial = Any
TrialResult = Any

FLUSH_INTERVAL_S = 0.1  # recorder finishes a chunk at least this often: what a SIGKILL can lose

__all__ = [
    "FLUSH_INTERVAL_S",
    "Recorder",
    "RecorderError",
    "RecorderReport",
    "motor_velocity_matrix",
    "recorder_priority",
]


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
    """One recording: a recorder process, the loop's hand-off buffer and the event sinks."""

    def __init__(
        self,
        path: str | Path,
        *,
        columns: Sequence[str],
        metadata: Mapping[str, Any] | None = None,
        attachments: Sequence[tuple[str, str, bytes]] = (),
        blocking: bool = False,
        loop_cpu: int | None = None,
        flush_interval_s: float = FLUSH_INTERVAL_S,
        backlog_cycles: int = BACKLOG_CYCLES,
        chunk_size: int = 8 << 20,
        rt_priority: int = 0,
        batch_cycles: int = HANDOFF_CYCLES,
        in_process: bool = False,
    ) -> None:
        """``in_process``: write the file in this process (:mod:`.inline`; back-pressure only,
        for the lockstep flat-out campaign) instead of a recorder process."""
        if in_process and not blocking:
            raise ValueError("in-process recording is for flat-out pace (blocking=True) only")
        self.in_process = in_process
        self.path = Path(path)
        self.columns = tuple(columns)
        self.metadata = dict(metadata or {})
        self.attachments = list(attachments)
        self.blocking = blocking
        ncpu = os.cpu_count() or 1
        self.loop_cpu = (ncpu - 1 if loop_cpu is None else loop_cpu) if ncpu > 1 else None
        self.options = {
            "flush_interval_s": flush_interval_s,
            "chunk_size": chunk_size,
            "avoid_cpu": self.loop_cpu,
            "rt_priority": rt_priority,
        }
        self._buffer_args = {"blocking": blocking, "backlog_cycles": backlog_cycles, "batch_cycles": batch_cycles}
        self.process: RecorderProcess | InProcessWriter | None = None
        self.buffer: HandoffBuffer | InlineBuffer = HandoffBuffer(-1, len(self.columns), **self._buffer_args)
        self.robot_sink: RobotSink | None = None
        self.trial_sink = TrialSink(self.buffer, [])
        self.ready: dict[str, Any] = {}
        self.report: RecorderReport | None = None
        self._began = False

    @property
    def counts(self) -> dict[str, Any]:
        """What the loop handed over so far (sent, dropped, backlog)."""
        return self.buffer.counts

    # ------------------------------------------------------------------ the process
    def start(self) -> Recorder:
        """Start the recorder process (returns at once; :meth:`begin` waits for it)."""
        if self.in_process:
            inline = InProcessWriter(self.path, self.options, int(self._buffer_args["batch_cycles"]))
            self.process = inline
            self.buffer = inline.buffer
        else:
            self.process = RecorderProcess(self.path, self.options, big_pipe=not self.blocking)
            self.buffer = HandoffBuffer(self.process.fd, len(self.columns), **self._buffer_args)
        self.trial_sink = TrialSink(self.buffer, [])
        return self

    def wait_ready(self, timeout: float = 60.0) -> dict[str, Any]:
        if self.process is None:
            self.start()
        assert self.process is not None
        if not self.ready:
            self.ready = self.process.wait_ready(timeout)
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
        attach the sinks to ``robot`` and ``trial``."""
        self.wait_ready(timeout)
        if sequence is None:
            sequence = trial.names if trial is not None else ()
        if period_s is None:
            period_s = trial.cfg.period_s if trial is not None else robot.period if robot is not None else 1e-3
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
        if not self.buffer.control(info):
            raise RecorderError("recorder process does not take data")
        self._began = True
        if trial is not None:
            self.trial_sink = TrialSink(self.buffer, trial.ctx.events, trial.ctx, getattr(trial, "restitution", None))
        if robot is not None:
            self.attach(robot)

    def attach(self, robot: HMan) -> None:
        """Frames, freshness flags and driver events of ``robot`` from now on."""
        self.robot_sink = RobotSink(robot, self.buffer)

    def watch_events(self, events: list[tuple[float, str, str]]) -> None:
        """Trial events from this list (what :meth:`begin` does with a trial's)."""
        self.trial_sink.events = events
        self.trial_sink.n_events = len(events)

    def detach(self) -> None:
        """No more frames from the robot (the shutdown's are not part of the trial)."""
        if self.robot_sink is not None:
            self.robot_sink.detach()

    # ------------------------------------------------------------------ the loop's path
    def on_frame(self, timestamp: float, can_id: int, data: bytes, is_rx: bool) -> None:
        """``HMan.frame_hook`` (the robot sink hooks the buffer directly): one frame."""
        self.buffer.frame(timestamp, can_id, data, is_rx)

    def on_cycle(self, row: Sequence[float]) -> None:
        """``Trial(on_cycle=…)``: the cycle record, then what the sinks saw during the cycle."""
        rs = self.robot_sink
        buf = self.buffer
        buf.cycle(rs.flags() if rs is not None else 3, row)
        self.trial_sink.poll()
        if rs is not None:
            rs.poll()
        buf.cycle_done()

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
        buf = self.buffer
        if self._began and (not buf.dead or self.in_process):  # in-process: the END still reaches the file
            with contextlib.suppress(OSError, RecorderError):
                self.trial_sink.poll()
                if self.robot_sink is not None:
                    self.robot_sink.poll()
                buf.flush()
                end: dict[str, Any] = {"op": "end", "handoff": dict(buf.counts)}
                if result is not None:
                    rest = result.restitution
                    end.update(
                        status=status or result.status,
                        reason=result.reason if reason is None else reason,
                        timing=result.timing.as_dict(),
                        estimates=dict(result.estimates),
                        # (a watched trial's taps went over as they were measured)
                        restitution={**dataclasses.asdict(rest), "ok": rest.ok}
                        if rest is not None and self.trial_sink.taps == 0
                        else None,
                    )
                else:
                    end.update(status=status or "aborted", reason=reason or "", timing=None, estimates={})
                buf.control(end)
        rep = RecorderReport(self.path, affinity=str(self.ready.get("affinity", "")))
        if self.process is not None:
            self.process.close_pipe()
            buf.dead = True
            msg, why = self.process.wait_report(timeout)
            if msg is not None:
                rep.error = msg.get("error", "")
                rep.bytes = int(msg.get("bytes", 0))
                rep.counts = dict(msg.get("counts") or {})
                rep.status = msg.get("status")
                rep.duration_s = float(msg.get("duration_s", 0.0))
            else:
                rep.error = why
        if not self._began:  # nothing but a header: no trial was recorded
            self.path.unlink(missing_ok=True)
            rep.error = rep.error or "no trial was recorded (stopped before it began)"
        elif not rep.bytes and self.path.exists():
            rep.bytes = self.path.stat().st_size
        self.report = rep
        return rep

    def __enter__(self) -> Recorder:
        if self.process is None:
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


def sensor_metadata(robot: Any) -> dict[str, str]:
    """What the force sensor's set-up read (serial, firmware, calibration slot, counts per unit,
    units), for the ``hman.trial`` record; empty before set-up or without a robot."""
    info = getattr(getattr(robot, "netft", None), "info", None)
    out = info.metadata() if info is not None else {}
    gauge = GaugeWrench.of_robot(robot)
    if gauge is not None:  # what the reader needs to recompute fx … tz from the gauge frames
        out[GAUGE_METADATA_KEY] = gauge.to_json()
    return out
