"""The MCAP side of the recorder process: decoded hand-off records → messages in the file.

Runs in the recorder process only (never on the loop). It owns the ``mcap`` Writer: zstd
chunks, finished (flushed to the OS) by the process at least every flush interval, so a killed
recorder loses at most that much.
"""

from __future__ import annotations

import math
import time
from array import array
from collections.abc import Mapping, Sequence
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.writer import CompressionType, Writer

from .gauges import COLUMNS as GAUGE_COLUMNS
from .gauges import GaugeWrench, same_bits, wrench_of_frames
from .schema import (
    BATCH_CYCLES,
    CAN_FRAME,
    CONTEXT,
    EVENTS,
    FORMAT_VERSION,
    META_STATUS,
    META_TRIAL,
    RESTITUTION,
    STATUS,
    TOPICS,
    CycleBatchEncoder,
    can_frames_arrays,
    context_message,
    event_message,
    restitution_message,
    schema_bytes,
    status_message,
    status_metadata,
    to_json,
    to_ns,
)
from .wire import FL_RX, FRAME, FRAME_DTYPE, K_FRAME

GAUGE_SET = frozenset(GAUGE_COLUMNS)

CONTACT_DEBOUNCE = 10  # cycles a contact change must persist before it becomes an event


def _library() -> str:
    try:
        v = importlib_metadata.version("mcap")
    except importlib_metadata.PackageNotFoundError:  # pragma: no cover
        v = "?"
    return f"hman-stack recorder (format {FORMAT_VERSION}), mcap-python {v}"


class RecordingWriter:
    """One recording file. Call :meth:`begin` once, then :meth:`cycle`/:meth:`frame`/:meth:`event`,
    then :meth:`end` (or :meth:`end` without a status when the loop vanished) and :meth:`close`."""

    def __init__(self, path: str | Path, chunk_size: int = 8 << 20) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: BinaryIO = self.path.open("wb")
        self._w = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile="", library=_library())
        self._w.flush()
        self.channels: dict[str, int] = {}
        self.unflushed = 0
        self.cycles = self.frames = self.events = self.messages = 0
        self.events_from_loop = 0
        self.taps = 0  # restitution messages written
        self.wrench_from_gauges = self.wrench_written = 0  # batches without / with fx … tz
        self.lag_max = 0.0
        self.flush_max = 0.0
        self.missing: list[tuple[int, int]] = []  # gaps in the loop's sequence numbers
        self._closed = False

    # ------------------------------------------------------------------ set-up
    def begin(self, info: Mapping[str, Any], attachments: Sequence[tuple[str, str, bytes]]) -> None:
        """Metadata, attachments, schemas and channels; on disk before the first cycle."""
        self.period = float(info["period_s"])
        self.columns: list[str] = list(info["columns"])
        self.encoder = CycleBatchEncoder(self.columns)
        idx = {c: i for i, c in enumerate(self.columns)}
        self.i_t, self.i_wall, self.i_lat, self.i_comp = (
            idx["t"],
            idx["wall"],
            idx["lateness"],
            idx["compute"],
        )
        self.i_vn, self.i_vt, self.i_act, self.i_contact = (
            idx["v_n"],
            idx["v_t"],
            idx["action"],
            idx["contact"],
        )
        self.i_fn = idx["f_n"]
        self.i_gauge = [idx[c] for c in GAUGE_COLUMNS]
        self.gauge = GaugeWrench.from_metadata(info["metadata"])
        self.qd = tuple(float(x) for x in info.get("motor_velocity_matrix", (0.0, 0.0, 0.0, 0.0)))
        self.sequence: list[str] = list(info.get("sequence", ()))
        meta = {k: str(v) for k, v in info["metadata"].items()}
        meta.setdefault("format_version", FORMAT_VERSION)
        meta.setdefault("period_s", repr(self.period))
        meta.setdefault("sequence", ",".join(self.sequence))
        self._w.add_metadata(META_TRIAL, meta)
        t_create = to_ns(float(info.get("start_wall", 0.0)))
        for name, media_type, data in attachments:
            self._w.add_attachment(t_create, t_create, name, media_type, data)
        for t in TOPICS:
            sid = self._w.register_schema(t.schema_name, t.schema_encoding, schema_bytes(t))
            self.channels[t.topic] = self._w.register_channel(t.topic, t.message_encoding, sid, {"doc": t.doc})
        self._f.flush()
        # state of the derived fields and events
        self.overruns = 0
        self.seq_next = 0
        self.last_cycle: int | None = None
        self.last_t = 0.0
        self.last_wall = 0.0
        self.first_cycle: int | None = None
        self.walls = array("d")
        self.pending_frames: list[bytes] = []  # of the cycle to come: runs of wire.FRAME records
        # the batch being collected: consecutive cycles' records, flags, and their frames
        self.batch_rows: list[Sequence[float]] = []
        self.batch_flags: list[int] = []
        self.batch_frames: list[tuple[int, bytes]] = []  # (cycle, a run of its frames)
        self.batch_first = 0
        self.action: int | None = None
        self.contact = False
        self.contact_streak: tuple[int, float, float, float] | None = None
        self.streak_n = 0

    # ------------------------------------------------------------------ messages
    def _add(self, topic: str, msg: Mapping[str, Any], log_ns: int) -> None:
        self._add_bytes(topic, to_json(msg), log_ns)

    def _add_bytes(self, topic: str, data: bytes, log_ns: int) -> None:
        self._w.add_message(self.channels[topic], log_ns, data, log_ns)
        self.unflushed += 1
        self.messages += 1

    def wall_of(self, t: float) -> float:
        """Wall-clock time of the cycle at robot time ``t`` (the nearest recorded one)."""
        if self.first_cycle is None or not self.walls:
            return self.last_wall
        i = round(t / self.period) - self.first_cycle
        return self.walls[min(max(i, 0), len(self.walls) - 1)]

    def cycle(self, seq: int, flags: int, row: Sequence[float]) -> None:
        if seq != self.seq_next:  # the loop dropped records (it counts them too)
            self.missing.append((self.seq_next, seq - 1))
            self._event_now(
                "recorder", "hand-off", f"cycle records {self.seq_next}..{seq - 1} missing (dropped)"
            )
        self.seq_next = seq + 1
        t, wall = row[self.i_t], row[self.i_wall]
        lag = time.time() - wall  # how far behind the loop the recorder runs
        if lag > self.lag_max:
            self.lag_max = lag
        cyc = round(t / self.period)
        if self.first_cycle is None:
            self.first_cycle = cyc
        if self.batch_rows and cyc != self.batch_first + len(self.batch_rows):
            self.write_batch()  # a batch holds consecutive cycles only
        if not self.batch_rows:
            self.batch_first = cyc
        self.batch_rows.append(row)
        self.batch_flags.append(flags)
        if self.pending_frames:
            self.batch_frames.extend((cyc, f) for f in self.pending_frames)
            self.pending_frames = []
        self.walls.append(wall)
        self.last_cycle, self.last_t, self.last_wall = cyc, t, wall
        self.cycles += 1
        ai = int(row[self.i_act]) if row[self.i_act] == row[self.i_act] else -1
        self._derived_events(row, ai, cyc, t, wall)
        if len(self.batch_rows) >= BATCH_CYCLES:
            self.write_batch()

    def write_batch(self) -> None:
        """The collected cycles (and their frames) as one message per per-cycle topic and one of
        CAN frames; log time = the first cycle's wall clock."""
        if not self.batch_rows and not self.batch_frames:
            return
        frames = self._batch_frame_columns()
        if self.batch_rows:
            rows = np.asarray(self.batch_rows, dtype=float)
            log_ns = to_ns(float(rows[0, self.i_wall]))
            omit = self._gauge_omit(rows, frames)
            for topic, data in self.encoder.encode(rows, self.batch_first, self._derived(rows), omit):
                self._add_bytes(topic, data, log_ns)
        else:  # frames after the last cycle only
            log_ns = to_ns(float(frames[1][0]))
        if frames[0].size:
            self._add_bytes(CAN_FRAME.topic, can_frames_arrays(*frames), log_ns)
        self.batch_rows, self.batch_flags, self.batch_frames = [], [], []

    def _batch_frame_columns(self) -> tuple[np.ndarray, ...]:
        """The batch's frames as (cycle, time, id, rx, dlc, data n × 8) columns, in bus order."""
        f = np.frombuffer(b"".join([r for _, r in self.batch_frames]), FRAME_DTYPE)
        cycle = np.repeat(
            np.array([c for c, _ in self.batch_frames], dtype=np.uint32),
            [len(r) // FRAME_DTYPE.itemsize for _, r in self.batch_frames],
        )
        return cycle, f["time"], f["id"].astype(np.uint16), f["flags"] & FL_RX, f["dlc"], f["data"]

    def _gauge_omit(self, rows: np.ndarray, frames: tuple[np.ndarray, ...]) -> frozenset[str]:
        """The sensor-frame wrench columns when the batch's gauge frames give them back bit for
        bit (the reader recomputes them: ~12 % of the file), else nothing."""
        if self.gauge is not None:
            cycle, _, ids, rx, dlc, data = frames
            w = wrench_of_frames(self.gauge, self.batch_first, len(rows), cycle, ids, rx, dlc, data)
            if same_bits(w, rows[:, self.i_gauge]):
                self.wrench_from_gauges += 1
                return GAUGE_SET
        self.wrench_written += 1
        return frozenset()

    def _derived(self, rows: np.ndarray) -> dict[str, Any]:
        """The fields the recorder derives, for a batch (the same double arithmetic as the loop)."""
        m = self.qd
        vn, vt = rows[:, self.i_vn], rows[:, self.i_vt]
        flags = np.asarray(self.batch_flags, dtype=np.int64)
        overrun = rows[:, self.i_lat] + rows[:, self.i_comp] > self.period
        overruns = self.overruns + np.cumsum(overrun)
        self.overruns = int(overruns[-1])
        act = rows[:, self.i_act]
        seq = self.sequence
        names = [
            seq[int(a)] if a == a and 0 <= int(a) < len(seq) else "" for a in act.tolist()
        ]
        return {
            "qd1": m[0] * vn + m[1] * vt,
            "qd2": m[2] * vn + m[3] * vt,
            "drives_fresh": (flags & 1).astype(float),
            "force_fresh": ((flags & 2) > 0).astype(float),
            "action_name": names,
            "overrun": overrun.astype(float),
            "overruns": overruns.astype(float),
        }

    def _derived_events(self, row: Sequence[float], ai: int, cyc: int, t: float, wall: float) -> None:
        if ai != self.action:
            if self.action is not None and 0 <= self.action < len(self.sequence):
                self._event(
                    self._prev_t,
                    self._prev_cycle,
                    self._prev_wall,
                    "trial",
                    self.sequence[self.action],
                    "end",
                )
            if 0 <= ai < len(self.sequence):
                self._event(t, cyc, wall, "trial", self.sequence[ai], "start")
            self.action = ai
        self._prev_t, self._prev_cycle, self._prev_wall = t, cyc, wall
        c = bool(row[self.i_contact])
        if c == self.contact:
            self.streak_n = 0
            self.contact_streak = None
            return
        if self.streak_n == 0:
            self.contact_streak = (cyc, t, wall, row[self.i_fn])
        self.streak_n += 1
        if self.streak_n >= CONTACT_DEBOUNCE and self.contact_streak is not None:
            c0, t0, w0, f0 = self.contact_streak
            name = self.sequence[ai] if 0 <= ai < len(self.sequence) else ""
            what = f"contact (f⊥ = {f0:.3f} N)" if c else f"contact lost (f⊥ = {f0:.3f} N)"
            self._event(t0, c0, w0, "trial", name, what)
            self.contact = c
            self.streak_n = 0
            self.contact_streak = None

    def frame(self, frame_time: float, can_id: int, flags: int, data: bytes) -> None:
        """A frame of the cycle whose record comes next (they are written with it)."""
        self.frames_run(FRAME.pack(K_FRAME, frame_time, can_id, len(data), flags, data))

    def frames_run(self, run: bytes) -> None:
        """Consecutive ``wire.FRAME`` records (as the hand-off carries them) of the cycle whose
        record comes next."""
        self.pending_frames.append(run)
        self.frames += len(run) // FRAME.size

    def _event(self, t: float, cyc: int, wall: float, source: str, action: str, what: str) -> None:
        self._add(EVENTS.topic, event_message(t, cyc, source, action, what), to_ns(wall))
        self.events += 1

    def _event_now(self, source: str, action: str, what: str) -> None:
        t = self.last_t
        self._event(t, self.last_cycle or 0, self.last_wall, source, action, what)

    def restitution(self, result: Mapping[str, Any], counted: bool = True) -> None:
        """A tap's estimate (``dataclasses.asdict(RestitutionResult)`` + ``ok``, ``tap``), written
        when the loop measured it."""
        if counted:
            self.events_from_loop += 1
        ct = result.get("contact_time")
        wall = self.wall_of(ct) if isinstance(ct, float) and math.isfinite(ct) else self.last_wall
        self._add(RESTITUTION.topic, restitution_message(result, int(result.get("tap", self.taps))), to_ns(wall))
        self.taps += 1

    def context(self, surface_x: float, kappa_probe: float) -> None:
        """The trial context changed during the current cycle (NaN = not set)."""
        self.events_from_loop += 1
        msg = context_message(self.last_t, self.last_cycle or 0, surface_x, kappa_probe)
        self._add(CONTEXT.topic, msg, to_ns(self.last_wall))

    def event(self, source: int, t: float, action: str, what: str) -> None:
        """An event from the loop: a trial event at robot time ``t``, or a driver event (EMCY,
        error frame) that the loop noticed in the current cycle."""
        self.events_from_loop += 1
        if source == 1:
            self._event_now("driver", action, what)
            return
        src = "supervisor" if action == "supervisor" else "action"
        cyc = round(t / self.period) if self.period > 0 else 0
        self._event(t, cyc, self.wall_of(t), src, action, what)

    # ------------------------------------------------------------------ closing
    def end(self, end: Mapping[str, Any] | None) -> dict[str, Any]:
        """The closing records: frames after the last cycle, the restitution result, the status.
        ``end`` is the loop's END record, or None when the loop vanished without one."""
        next_cycle = (self.last_cycle + 1) if self.last_cycle is not None else 0
        # zero torque etc. after the last cycle: with the last batch, as the cycle after it
        self.batch_frames.extend((next_cycle, f) for f in self.pending_frames)
        self.pending_frames.clear()
        self.write_batch()
        if end is None:
            status, reason = (
                "aborted",
                "the loop process ended without closing the recording (killed or crashed)",
            )
            timing: Mapping[str, Any] | None = None
            estimates: Mapping[str, float] = {}
            sent: Mapping[str, Any] = {}
        else:
            status, reason = str(end["status"]), str(end["reason"])
            timing, estimates, sent = end.get("timing"), end.get("estimates") or {}, end.get("handoff") or {}
        if self.action is not None and 0 <= self.action < len(self.sequence):
            what = "end" if status == "completed" else f"stopped ({reason})"
            self._event(
                self.last_t, self.last_cycle or 0, self.last_wall, "trial", self.sequence[self.action], what
            )
        rest = end.get("restitution") if end else None
        if rest and not self.taps:
            self.restitution(rest, counted=False)
        handed = int(sent.get("cycles_sent", self.seq_next))
        if handed > self.seq_next:  # the last records never came (dropped at the end)
            self.missing.append((self.seq_next, handed - 1))
            self._event_now(
                "recorder", "hand-off", f"cycle records {self.seq_next}..{handed - 1} missing (dropped)"
            )
        recorder = self.counts(sent)
        if recorder["cycles_missing"] or recorder["frames_missing"] or recorder["events_missing"]:
            reason = (reason + "; " if reason else "") + (
                f"RECORDING INCOMPLETE: {recorder['cycles_missing']} cycle records, "
                f"{recorder['frames_missing']} frames, {recorder['events_missing']} events the loop handed "
                "over never reached the recorder"
            )
        if sent.get("cycles_dropped") or sent.get("frames_dropped"):
            reason = (reason + "; " if reason else "") + (
                f"RECORDER FELL BEHIND: the loop dropped {sent.get('cycles_dropped', 0)} cycle records and "
                f"{sent.get('frames_dropped', 0)} frames"
            )
        msg = status_message(self.last_t, status, reason, timing, recorder, estimates)
        self._add(STATUS.topic, msg, to_ns(self.last_wall) if self.last_wall else 0)
        self._w.add_metadata(META_STATUS, status_metadata(msg))
        return msg

    def counts(self, sent: Mapping[str, Any]) -> dict[str, Any]:
        """What the loop handed over (``sent``) against what arrived here."""
        out: dict[str, Any] = {
            "cycles_received": self.cycles,
            "frames_received": self.frames,
            "events_received": self.events_from_loop,
            "messages_written": self.messages,
        }
        for k in ("cycles", "frames", "events"):
            handed = int(sent.get(f"{k}_sent", out[f"{k}_received"]))
            dropped = int(sent.get(f"{k}_dropped", 0))
            out[f"{k}_sent"] = handed
            out[f"{k}_dropped"] = dropped
            out[f"{k}_missing"] = max(0, handed - dropped - out[f"{k}_received"])
        out["wrench_batches_from_gauges"] = self.wrench_from_gauges
        out["wrench_batches_written"] = self.wrench_written
        out["lag_max_ms"] = round(self.lag_max * 1e3, 3)
        out["flush_max_ms"] = round(self.flush_max * 1e3, 3)
        out["backlog_max"] = int(sent.get("backlog_max", 0))
        out["backlog_cycles"] = int(sent.get("backlog_cycles", 0))
        out["blocking"] = bool(sent.get("blocking", 0))  # back-pressure (flat-out pace)
        out["loop_closed"] = bool(sent)
        return out

    @property
    def duration_s(self) -> float:
        """Robot time covered by the recorded cycles."""
        if self.first_cycle is None or self.last_cycle is None:
            return 0.0
        return (self.last_cycle - self.first_cycle + 1) * self.period

    def flush(self) -> None:
        """Write the batch collected so far, finish the chunk in progress and hand it to the OS
        (survives a killed process): batching adds nothing to what a SIGKILL loses."""
        self.write_batch()
        if self.unflushed:
            t0 = time.perf_counter()
            self._w.flush()
            self.unflushed = 0
            self.flush_max = max(self.flush_max, time.perf_counter() - t0)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._w.finish()
        self._f.close()
