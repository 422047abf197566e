"""The MCAP side of the recorder: the loop's records → messages in the file.

Runs in the recorder process, or in the loop's process for the lockstep campaign (:mod:`.inline`),
never on a paced loop. It owns the ``mcap`` Writer: zstd chunks, finished (flushed to the OS) at
least every flush interval, so a killed recorder loses at most that much.

Cycles are collected as the loop's own row tuples (:attr:`RecordingWriter.rows`) with their
frames (:mod:`.frames`), and everything per cycle that is not a copy — cycle numbers, the
action/contact events, the wall clocks for the events' log times — is done for many cycles at
once (:meth:`RecordingWriter._ingest`): before a batch is written and before any other message,
so the file's messages come in the order the per-cycle processing gave them.
"""

from __future__ import annotations

import base64
import itertools
import math
import struct
import time
from array import array
from collections.abc import Mapping, Sequence
from importlib import metadata as importlib_metadata
from operator import itemgetter
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.writer import CompressionType, Writer

from .frames import FrameList, PackedFrames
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

GAUGE_SET = frozenset(GAUGE_COLUMNS)

CONTACT_DEBOUNCE = 10  # cycles a contact change must persist before it becomes an event


def _library() -> str:
    try:
        v = importlib_metadata.version("mcap")
    except importlib_metadata.PackageNotFoundError:  # pragma: no cover
        v = "?"
    return f"hman-stack recorder (format {FORMAT_VERSION}), mcap-python {v}"


def live_compression(options: Mapping[str, Any]) -> CompressionType:
    """How the chunks are compressed while recording (``options``: the recorder's). Not at all
    when the finished file is compacted (the default, :func:`.recover.compact`), which compresses
    every message anew into large zstd chunks: compressing the 100 ms chunks too cost the
    recorder ~12 CPU-µs a cycle (a third of its work in the loop's process) and a decompression
    at the compaction, for bytes the finished file does not keep. A file the compaction never
    reached (killed, or compaction failed) is then ~3× larger until ``hman recover`` (which
    writes zstd chunks) rewrites it. zstd when the file stays as written."""
    return CompressionType.NONE if options.get("compact", True) else CompressionType.ZSTD


class RecordingWriter:
    """One recording file. Call :meth:`begin` once, then :meth:`cycle`/:meth:`frame`/:meth:`event`,
    then :meth:`end` (or :meth:`end` without a status when the loop vanished) and :meth:`close`.

    ``pending``: where frames wait for their batch (:class:`.frames.PackedFrames`, the hand-off's
    form, by default). In the loop's process (:mod:`.inline`) the loop appends to :attr:`rows`,
    :attr:`flags`, :attr:`ends` and the :class:`.frames.FrameList` itself, without sequence
    numbers (``sequenced=False``), and calls :meth:`write_ready`."""

    def __init__(
        self,
        path: str | Path,
        chunk_size: int = 8 << 20,
        pending: PackedFrames | FrameList | None = None,
        sequenced: bool = True,
        compression: CompressionType = CompressionType.ZSTD,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: BinaryIO = self.path.open("wb")
        self._w = Writer(self._f, chunk_size=chunk_size, compression=compression)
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
        self.began = False  # begin() wrote the metadata and channels
        self.sequenced = sequenced
        # cycles not yet in a written batch: the loop's rows, their flags, the absolute frame
        # index after each one's frames, and (for the first n_seen, already ingested) cycle numbers
        self.pending: PackedFrames | FrameList = pending if pending is not None else PackedFrames()
        self.rows: list[Sequence[float]] = []
        self.flags: list[int] = []
        self.ends: list[int] = []
        self.cycle_numbers: list[int] = []
        self.n_seen = 0
        self.rows_done = 0  # rows written (the absolute index of rows[0])
        # derived events of ingested rows, (absolute row, t, cycle, wall, source, action, what):
        # written just before their row's batch, where the per-cycle processing wrote them
        self._held: list[tuple[int, float, int, float, str, str, str]] = []
        self._row_abs = 0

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
        self._pick = itemgetter(self.i_t, self.i_wall, self.i_act, self.i_contact)
        self._row = struct.Struct(f"<{len(self.columns)}d")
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
        self.action: int | None = None
        self.contact = False
        self.contact_streak: tuple[int, float, float, float] | None = None
        self.streak_n = 0
        self.began = True

    def begin_record(self, msg: Mapping[str, Any]) -> None:
        """:meth:`begin` from the loop's BEGIN record (attachments base64-encoded)."""
        atts = [(a[0], a[1], base64.b64decode(a[2])) for a in msg["attachments"]]
        self.begin(msg, atts)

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
        """One cycle record from the hand-off stream (its frames came before it)."""
        if seq != self.seq_next:  # the loop dropped records (it counts them too)
            self._ingest()
            self.missing.append((self.seq_next, seq - 1))
            self._event_now(
                "recorder", "hand-off", f"cycle records {self.seq_next}..{seq - 1} missing (dropped)"
            )
        self.seq_next = seq + 1
        lag = time.time() - row[self.i_wall]  # how far behind the loop the recorder runs
        if lag > self.lag_max:
            self.lag_max = lag
        self.rows.append(row)
        self.flags.append(flags)
        self.ends.append(self.pending.base + len(self.pending))
        if len(self.rows) >= BATCH_CYCLES:
            self.write_ready()

    def _ingest(self) -> None:
        """The per-cycle bookkeeping of the rows received since the last call, in order: cycle
        numbers, wall clocks, the derived action/contact events. Vectorised; row by row only
        where the action or the contact changes (or a contact change is being debounced)."""
        rows, i0 = self.rows, self.n_seen
        m = len(rows) - i0
        if m <= 0:
            return
        new = rows[i0:] if i0 else rows
        cols = np.array(list(map(self._pick, new)), dtype=float).reshape(m, 4)
        t, wall, act = cols[:, 0], cols[:, 1], cols[:, 2]
        cyc = np.rint(t / self.period).astype(np.int64)  # round(): half to even, as Python's
        ai = np.where(act == act, act, -1.0).astype(np.int64)  # int() truncates, as astype
        contact = cols[:, 3] != 0.0  # bool(x): NaN is true, as NaN != 0
        cl, tl, wl = cyc.tolist(), t.tolist(), wall.tolist()
        if self.first_cycle is None:
            self.first_cycle = cl[0]
        self.cycle_numbers.extend(cl)
        self.walls.frombytes(np.ascontiguousarray(wall).tobytes())
        self.cycles += m
        if not self.sequenced:
            self.seq_next += m
        if self.streak_n == 0 and self.action is not None and bool(
            (ai == self.action).all() and (contact == self.contact).all()
        ):
            self._prev_t, self._prev_cycle, self._prev_wall = tl[-1], cl[-1], wl[-1]
        else:
            for j, (row, a, c, tt, w) in enumerate(zip(new, ai.tolist(), cl, tl, wl, strict=True)):
                self._row_abs = self.rows_done + i0 + j
                self._derived_events(row, a, c, tt, w)
        self.last_cycle, self.last_t, self.last_wall = cl[-1], tl[-1], wl[-1]
        self.n_seen = len(rows)

    def write_ready(self, everything: bool = False, tail: bool = False) -> None:
        """Write the collected cycles as batches of consecutive cycles, ``BATCH_CYCLES`` at
        most: the full ones (and those a gap ends), or (``everything``) all; ``tail``: the frames
        held after the last cycle too (they belong to the cycle after it). The batches are
        prepared together (rows, frames, gauge check, derived fields), then written one by one."""
        self._ingest()
        n = len(self.rows)
        bounds: list[tuple[int, int]] = []
        if n:
            c = np.asarray(self.cycle_numbers, dtype=np.int64)
            starts = [0, *(np.flatnonzero(np.diff(c) != 1) + 1).tolist(), n]
            for a, b in itertools.pairwise(starts):
                bounds += [(s, min(s + BATCH_CYCLES, b)) for s in range(a, b, BATCH_CYCLES)]
            if not everything and bounds[-1][1] - bounds[-1][0] < BATCH_CYCLES:
                bounds.pop()  # the batch in progress
        if bounds or (tail and len(self.pending)):
            self._write_batches(bounds, tail and (not bounds or bounds[-1][1] == n))

    def write_batch(self) -> None:
        """Everything collected so far (a batch holds consecutive cycles only)."""
        self.write_ready(everything=True)

    def _write_batches(self, bounds: list[tuple[int, int]], tail: bool) -> None:
        """The collected cycles ``bounds`` (consecutive (start, end) rows from the first) with
        their frames (``tail``: every frame held), each batch as one message per per-cycle topic
        and one of CAN frames; log time = the batch's first cycle's wall clock."""
        k = bounds[-1][1] if bounds else 0
        base = self.pending.base
        ends = np.asarray(self.ends[:k], dtype=np.int64) - base  # frames up to each row's end
        n_frames = len(self.pending) if tail else (int(ends[-1]) if k else 0)
        cycles = np.asarray(self.cycle_numbers[:k], dtype=np.int64)
        frame_cycle = np.repeat(cycles, np.diff(ends, prepend=0))
        if n_frames > frame_cycle.size:  # after the last cycle: the cycle after it
            after = (self.last_cycle + 1) if self.last_cycle is not None else 0
            frame_cycle = np.concatenate([frame_cycle, np.full(n_frames - frame_cycle.size, after, np.int64)])
        frames = (frame_cycle, *self.pending.take(n_frames))
        self.frames += n_frames
        if not k:  # frames after the last cycle only
            self._add_bytes(CAN_FRAME.topic, can_frames_arrays(*frames), to_ns(float(frames[1][0])))
            return
        # (packing each row tuple and viewing the bytes: ~1.6× faster than np.asarray of tuples)
        rows = np.frombuffer(b"".join([self._row.pack(*r) for r in self.rows[:k]]), dtype="<f8").reshape(k, -1)
        wrench = self._gauge_wrench(cycles, frames)
        derived = self._derived(rows, self.flags[:k])
        for a, b in bounds:
            self._release(self.rows_done + b)
            batch = rows[a:b]
            log_ns = to_ns(float(batch[0, self.i_wall]))
            omit = self._gauge_omit(batch, None if wrench is None else wrench[a:b])
            fields = {name: v[a:b] for name, v in derived.items()}
            for topic, data in self.encoder.encode(batch, int(cycles[a]), fields, omit):
                self._add_bytes(topic, data, log_ns)
            f0 = int(ends[a - 1]) if a else 0
            f1 = n_frames if b == k else int(ends[b - 1])
            if f1 > f0:
                self._add_bytes(CAN_FRAME.topic, can_frames_arrays(*(col[f0:f1] for col in frames)), log_ns)
        del self.rows[:k], self.flags[:k], self.ends[:k], self.cycle_numbers[:k]
        self.n_seen -= k
        self.rows_done += k

    def _hold(self, t: float, cyc: int, wall: float, source: str, action: str, what: str) -> None:
        """A derived event of the row being ingested, written by :meth:`_release`."""
        self._held.append((self._row_abs, t, cyc, wall, source, action, what))

    def _release(self, upto: int) -> None:
        """Write the held events of rows before absolute row ``upto``, in order."""
        held = self._held
        i = 0
        while i < len(held) and held[i][0] < upto:
            self._event(*held[i][1:])
            i += 1
        if i:
            del held[:i]

    def _settle(self) -> None:
        """Before any other message: the full batches and every derived event so far, so the
        file's order is the per-cycle processing's (batches as they filled, events as they came)."""
        self.write_ready()
        if self._held:
            self._release(self.rows_done + len(self.rows))

    def drop_pending(self) -> tuple[int, int]:
        """Forget what was collected and not written (after a writer failure): the (cycles,
        frames) dropped, which no longer count as received."""
        cycles = len(self.rows)
        self.cycles -= self.n_seen  # (ingested: counted as received)
        frames = len(self.pending)
        self._held.clear()
        self.rows.clear()
        self.flags.clear()
        self.ends.clear()
        self.cycle_numbers.clear()
        self.n_seen = 0
        self.pending.clear()
        return cycles, frames

    def _gauge_wrench(self, cycles: np.ndarray, frames: tuple[np.ndarray, ...]) -> np.ndarray | None:
        """The sensor-frame wrench of each collected row as the reader recomputes it from the
        gauge frames (:func:`.gauges.wrench_of_frames` over these frames; a sample never spans
        cycles: the master forgets a half at each cycle's request), or None without a sensor."""
        if self.gauge is None:
            return None
        frame_cycle, _, ids, rx, dlc, data = frames
        c0 = int(cycles[0])
        w = wrench_of_frames(self.gauge, c0, int(cycles[-1]) - c0 + 1, frame_cycle, ids, rx, dlc, data)
        return w[cycles - c0]

    def _gauge_omit(self, rows: np.ndarray, wrench: np.ndarray | None) -> frozenset[str]:
        """The sensor-frame wrench columns when the gauge frames give them back bit for bit
        (the reader recomputes them: ~12 % of the file), else nothing."""
        if wrench is not None and same_bits(wrench, rows[:, self.i_gauge]):
            self.wrench_from_gauges += 1
            return GAUGE_SET
        self.wrench_written += 1
        return frozenset()

    def _derived(self, rows: np.ndarray, flags_of_rows: Sequence[int]) -> dict[str, Any]:
        """The fields the recorder derives, for a batch (the same double arithmetic as the loop)."""
        m = self.qd
        vn, vt = rows[:, self.i_vn], rows[:, self.i_vt]
        flags = np.asarray(flags_of_rows, dtype=np.int64)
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
                self._hold(
                    self._prev_t,
                    self._prev_cycle,
                    self._prev_wall,
                    "trial",
                    self.sequence[self.action],
                    "end",
                )
            if 0 <= ai < len(self.sequence):
                self._hold(t, cyc, wall, "trial", self.sequence[ai], "start")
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
            self._hold(t0, c0, w0, "trial", name, what)
            self.contact = c
            self.streak_n = 0
            self.contact_streak = None

    def frame(self, frame_time: float, can_id: int, flags: int, data: bytes) -> None:
        """A frame of the cycle whose record comes next (they are written with it)."""
        self.pending.add(frame_time, can_id, data, bool(flags & 1))

    def frames_run(self, run: bytes) -> None:
        """Consecutive ``wire.FRAME`` records (as the hand-off carries them) of the cycle whose
        record comes next."""
        assert isinstance(self.pending, PackedFrames)
        self.pending.add_run(run)

    def _event(self, t: float, cyc: int, wall: float, source: str, action: str, what: str) -> None:
        self._add(EVENTS.topic, event_message(t, cyc, source, action, what), to_ns(wall))
        self.events += 1

    def _event_now(self, source: str, action: str, what: str) -> None:
        self._settle()
        t = self.last_t
        self._event(t, self.last_cycle or 0, self.last_wall, source, action, what)

    def restitution(self, result: Mapping[str, Any], counted: bool = True) -> None:
        """A tap's estimate (``dataclasses.asdict(RestitutionResult)`` + ``ok``, ``tap``), written
        when the loop measured it."""
        self._settle()
        if counted:
            self.events_from_loop += 1
        ct = result.get("contact_time")
        wall = self.wall_of(ct) if isinstance(ct, float) and math.isfinite(ct) else self.last_wall
        self._add(RESTITUTION.topic, restitution_message(result, int(result.get("tap", self.taps))), to_ns(wall))
        self.taps += 1

    def context(self, surface_x: float, kappa_probe: float) -> None:
        """The trial context changed during the current cycle (NaN = not set)."""
        self._settle()
        self.events_from_loop += 1
        msg = context_message(self.last_t, self.last_cycle or 0, surface_x, kappa_probe)
        self._add(CONTEXT.topic, msg, to_ns(self.last_wall))

    def event(self, source: int, t: float, action: str, what: str) -> None:
        """An event from the loop: a trial event at robot time ``t``, or a driver event (EMCY,
        error frame) that the loop noticed in the current cycle."""
        self._settle()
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
        # zero torque etc. after the last cycle: with the last batch, as the cycle after it
        self.write_ready(everything=True, tail=True)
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
            "frames_received": self.frames + len(self.pending),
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
