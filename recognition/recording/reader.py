"""Loading a recording: the indexed MCAP reader → arrays by column, events, status, metadata.

Anything that is not a finished HMan recording raises :class:`RecordingError` with one line that
names the file, says what is wrong and hints at ``hman recover`` where that can help.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import SeekingReader, make_reader
from mcap.summary import Summary

from .gauges import COLUMNS as GAUGE_COLUMNS
from .gauges import METADATA_KEY as GAUGE_METADATA_KEY
from .gauges import GaugeWrench
from .schema import (
    CAN_FRAME,
    CONTEXT,
    CYCLE_TOPICS,
    EVENTS,
    FORMAT_VERSION,
    FROM_GAUGES,
    META_STATUS,
    META_TRIAL,
    READABLE_VERSIONS,
    RESOLVED_CONFIG,
    RESTITUTION,
    STATUS,
    TIMING,
    TOPIC_BY_NAME,
    decode_batch,
    decode_can_frames,
    topics_for,
)

MAGIC = b"\x89MCAP0\r\n"


class RecordingError(ValueError):
    """A file that cannot be used as a recording; ``str()`` is one line for the user."""

    def __init__(self, path: str | Path, problem: str, hint: str = "") -> None:
        self.path = str(path)
        self.problem = problem
        self.hint = hint
        super().__init__(f"{self.path}: {problem}" + (f"; {hint}" if hint else ""))


def recover_hint(path: str | Path) -> str:
    return (
        f"if the recording was cut short, `hman recover {path}` rewrites what was flushed into a valid file"
    )


# Errors the mcap package (and zstd, struct, JSON) raise on damaged input.
DATA_ERRORS: tuple[type[BaseException], ...] = (
    McapError,
    struct.error,
    ValueError,
    EOFError,
    OSError,
    KeyError,
)
try:  # zstd errors are not ValueErrors
    import zstandard

    DATA_ERRORS = (*DATA_ERRORS, zstandard.ZstdError)
except ImportError:  # pragma: no cover - mcap depends on zstandard
    pass


def check_file(path: str | Path) -> int:
    """Raise :class:`RecordingError` unless ``path`` is a finished MCAP file; return its size."""
    p = Path(path)
    if not p.exists():
        raise RecordingError(p, "no such file")
    if not p.is_file():
        raise RecordingError(p, "not a regular file")
    size = p.stat().st_size
    if size == 0:
        raise RecordingError(p, "empty file, not an MCAP recording")
    with p.open("rb") as f:
        head = f.read(len(MAGIC))
        if head != MAGIC:
            raise RecordingError(p, "not an MCAP file (it does not start with the MCAP magic bytes)")
        if size < 2 * len(MAGIC) + 8:
            raise RecordingError(p, f"truncated MCAP file ({size} bytes: no records)", recover_hint(p))
        f.seek(-len(MAGIC), 2)
        if f.read(len(MAGIC)) != MAGIC:
            raise RecordingError(
                p,
                f"truncated or unfinished MCAP file ({size} bytes, no footer: the recording was not "
                "closed, e.g. the process was killed, or it is still being written)",
                recover_hint(p),
            )
    return size


def check_version(path: str | Path, metadata: dict[str, dict[str, str]]) -> str:
    """The recording's format version; RecordingError unless this package reads it."""
    version = metadata.get(META_TRIAL, {}).get("format_version", "")
    if version not in READABLE_VERSIONS:
        what = f"format version {version}" if version else "no format version in its hman.trial metadata"
        extra = (
            " (per-cycle JSON messages, written before the batched format)" if version == "1" else ""
        )
        raise RecordingError(
            path,
            f"an HMan recording of {what}{extra}; this version reads format {FORMAT_VERSION} only",
            "re-record the trial, or read it with a checkout from before the format change",
        )
    return version


def open_indexed(path: str | Path, f: IO[bytes]) -> tuple[SeekingReader, Summary]:
    """The indexed reader and the summary of an open, checked file."""
    try:
        reader = make_reader(f, validate_crcs=True)  # a damaged chunk is an error, not garbage
        summary = reader.get_summary()
    except DATA_ERRORS as exc:
        raise RecordingError(
            path, f"damaged MCAP summary ({type(exc).__name__}: {exc})", recover_hint(path)
        ) from None
    if summary is None or summary.statistics is None:
        raise RecordingError(path, "MCAP file without a summary section (no index)", recover_hint(path))
    assert isinstance(reader, SeekingReader)
    return reader, summary


@dataclass
class Recording:
    """A loaded recording. ``rec["kappa"]`` is the κ̂ column over the cycles (the loop's column
    names, see realtime/record.py), ``rec["t"]`` the robot time, ``rec["wall"]`` the cycle's wall
    clock; derived fields (``qd1``, ``drives_fresh``, …) are columns by their field names."""

    path: Path
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    media_types: dict[str, str]
    counts: dict[str, int]
    start_ns: int
    end_ns: int
    columns: dict[str, np.ndarray]
    events: list[dict[str, Any]] = field(default_factory=list)
    context: list[dict[str, Any]] = field(default_factory=list)  # /hman/context, in order
    restitution: dict[str, Any] | None = None  # the first tap's (the feature)
    taps: list[dict[str, Any]] = field(default_factory=list)  # every tap's /hman/restitution
    status: dict[str, Any] | None = None
    frames: list[tuple[float, int, float, int, bool, bytes]] | None = None
    #: rows whose sensor-frame wrench (fx … tz) the file left to the gauge frames: recomputed
    #: from /hman/can on first use of one of those columns (recognition never needs them)
    gauge_rows: np.ndarray | None = None

    def __getitem__(self, name: str) -> np.ndarray:
        if self.gauge_rows is not None and name in GAUGE_COLUMNS:
            self._fill_gauge_columns()
        return self.columns[name]

    def _fill_gauge_columns(self) -> None:
        """fx … tz of the rows in :attr:`gauge_rows` from the file's gauge frames."""
        gauge = GaugeWrench.from_metadata(self.trial)
        if gauge is None:
            raise RecordingError(
                self.path,
                f"its sensor-frame wrench is left to the gauge frames, but the hman.trial metadata "
                f"lacks a valid {GAUGE_METADATA_KEY}",
                "the file is damaged",
            )
        frames = self.frames if self.frames is not None else _read_frames(self.path, self.period_s)
        cycles = self.columns["cycle"].astype(np.int64)
        rows = self.gauge_rows
        self.gauge_rows = None
        if cycles.size == 0:
            return
        c0 = int(cycles[0])
        ids = (gauge.first_id, gauge.second_id)
        wanted = [(c, i, rx, d) for _, c, _, i, rx, d in frames if i in ids]
        w = gauge.cycles(c0, int(cycles[-1]) - c0 + 1, wanted)[cycles - c0]
        for k, name in enumerate(GAUGE_COLUMNS):
            col = np.array(self.columns[name], dtype=float)
            col[rows] = w[rows, k]
            self.columns[name] = col

    def __contains__(self, name: str) -> bool:
        return name in self.columns

    def __len__(self) -> int:
        c = self.columns.get("t")
        return 0 if c is None else int(c.size)

    @property
    def trial(self) -> dict[str, str]:
        return self.metadata.get(META_TRIAL, {})

    @property
    def sequence(self) -> tuple[str, ...]:
        """The trial's actions in order, surface search included (``action`` indexes it)."""
        s = self.trial.get("sequence", "")
        return tuple(a for a in s.split(",") if a)

    @property
    def period_s(self) -> float:
        return float(self.trial.get("period_s", "0.001"))

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) * 1e-9

    @property
    def resolved_config(self) -> dict[str, Any] | None:
        data = self.attachments.get(RESOLVED_CONFIG)
        return None if data is None else json.loads(data)


def _assemble(per_topic: dict[str, list[tuple[np.ndarray, dict[str, np.ndarray]]]]) -> dict[str, np.ndarray]:
    """Per-topic batches (cycle numbers, values) → arrays aligned on the union of cycles (NaN
    where a topic lacks a cycle, e.g. at the end of a recovered file)."""
    joined: dict[str, tuple[np.ndarray, dict[str, np.ndarray]]] = {}
    for topic, batches in per_topic.items():
        if not batches:
            continue
        cyc = np.concatenate([c for c, _ in batches])
        order = np.argsort(cyc, kind="stable")  # chunks may come out of log-time order
        vals = {k: np.concatenate([v[k] for _, v in batches])[order] for k in batches[0][1]}
        joined[topic] = (cyc[order], vals)
    if not joined:
        return {"cycle": np.zeros(0)}
    first = next(iter(joined.values()))[0]
    if all(c.size == first.size and np.array_equal(c, first) for c, _ in joined.values()):
        cycles = first  # the usual case: every topic has every cycle (np.unique would sort again)
    else:
        cycles = np.unique(np.concatenate([c for c, _ in joined.values()]))
    n = cycles.size
    cols: dict[str, np.ndarray] = {"cycle": cycles.astype(float)}
    for cyc, vals in joined.values():
        same = cyc.size == n and bool(np.array_equal(cyc, cycles))
        idx = None if same else np.searchsorted(cycles, cyc)
        for key, v in vals.items():
            if same:
                cols.setdefault(key, v)
                continue
            arr = cols.get(key)
            if arr is None:
                arr = cols[key] = np.full(n, np.nan)
            elif arr.size != n or not arr.flags.writeable:
                arr = cols[key] = np.array(arr, dtype=float)
            arr[idx] = v
    return cols


def _messages(
    path: Path, reader: SeekingReader, topics: Iterable[str]
) -> Iterator[tuple[str, dict[str, Any], int]]:
    try:
        for _schema, channel, message in reader.iter_messages(topics=list(topics), log_time_order=False):
            try:
                if channel.message_encoding == "json":
                    yield channel.topic, json.loads(message.data), message.log_time
                else:
                    yield channel.topic, message.data, message.log_time
            except ValueError as exc:
                raise RecordingError(
                    path, f"a message on {channel.topic} is not valid JSON ({exc})", "the file is damaged"
                ) from None
    except RecordingError:
        raise
    except DATA_ERRORS as exc:
        raise RecordingError(
            path, f"damaged MCAP data ({type(exc).__name__}: {exc})", recover_hint(path)
        ) from None


def _read_frames(path: Path, period_s: float) -> list[tuple[float, int, float, int, bool, bytes]]:
    """The CAN frames of a finished recording, in cycle order."""
    out: list[tuple[float, int, float, int, bool, bytes]] = []
    with path.open("rb") as f:
        reader, _ = open_indexed(path, f)
        for topic, msg, _ in _messages(path, reader, [CAN_FRAME.topic]):
            try:
                out.extend(decode_can_frames(msg, period_s))
            except ValueError as exc:
                raise RecordingError(path, f"a message on {topic} does not follow the HMan format ({exc})") from None
    out.sort(key=lambda fr: fr[1])
    return out


def load(path: str | Path, *, frames: bool = False, columns: Iterable[str] | None = None) -> Recording:
    """Load a finished recording (``frames=True`` also loads the raw CAN frames; ``columns``:
    only those per-cycle columns, plus ``t`` and ``cycle``, which decodes only the topics that
    hold them: what recognition does)."""
    only = None if columns is None else frozenset(columns)
    p = Path(path)
    check_file(p)
    with p.open("rb") as f:
        reader, summary = open_indexed(p, f)
        stats = summary.statistics
        assert stats is not None
        by_id = summary.channels
        counts = {by_id[cid].topic: n for cid, n in stats.channel_message_counts.items() if cid in by_id}
        for ch in by_id.values():
            counts.setdefault(ch.topic, 0)
        if not any(t in counts for t in TOPIC_BY_NAME):
            raise RecordingError(p, "an MCAP file but not an HMan recording (no /hman/* channels)")
        try:
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            atts = list(reader.iter_attachments())
        except DATA_ERRORS as exc:
            raise RecordingError(p, f"damaged metadata or attachments ({exc})", recover_hint(p)) from None
        check_version(p, metadata)
        period = float(metadata.get(META_TRIAL, {}).get("period_s", "0.001"))
        cycle_topics = [t.topic for t in CYCLE_TOPICS] if only is None else topics_for(only) or [TIMING.topic]
        per_topic: dict[str, list[tuple[np.ndarray, dict[str, np.ndarray]]]] = {t: [] for t in cycle_topics}
        events: list[dict[str, Any]] = []
        context: list[dict[str, Any]] = []
        taps: list[dict[str, Any]] = []
        status = None
        frame_list: list[tuple[float, int, float, int, bool, bytes]] | None = [] if frames else None
        wanted = [*per_topic, EVENTS.topic, CONTEXT.topic, RESTITUTION.topic, STATUS.topic]
        if frames:
            wanted.append(CAN_FRAME.topic)
        for topic, msg, _log_time in _messages(p, reader, wanted):
            try:
                if topic in per_topic:
                    per_topic[topic].append(decode_batch(topic, msg, only))
                elif topic == CAN_FRAME.topic:
                    assert frame_list is not None
                    frame_list.extend(decode_can_frames(msg, period))
                elif topic == EVENTS.topic:
                    events.append(msg)
                elif topic == CONTEXT.topic:
                    context.append(msg)
                elif topic == RESTITUTION.topic:
                    taps.append(msg)
                elif topic == STATUS.topic:
                    status = msg
            except (KeyError, TypeError, ValueError) as exc:
                raise RecordingError(
                    p, f"a message on {topic} does not follow the HMan format ({type(exc).__name__}: {exc})"
                ) from None
    if status is None and META_STATUS in metadata:
        status = dict(metadata[META_STATUS])
    events.sort(key=lambda e: (e["timestamp"]["sec"], e["timestamp"]["nsec"]))
    taps.sort(key=lambda m: m.get("tap", 0))
    if frame_list is not None:
        frame_list.sort(key=lambda f: f[1])  # by cycle (stable: each cycle's frames stay in order)
    columns = _assemble(per_topic)
    from_gauges = columns.pop(FROM_GAUGES, None)
    gauge_rows = None if from_gauges is None else np.flatnonzero(from_gauges > 0)
    rec = Recording(
        path=p,
        metadata=metadata,
        attachments={a.name: a.data for a in atts},
        media_types={a.name: a.media_type for a in atts},
        counts=counts,
        start_ns=stats.message_start_time,
        end_ns=stats.message_end_time,
        columns=columns,
        events=events,
        context=sorted(context, key=lambda m: m["cycle"]),
        restitution=taps[0] if taps else None,
        taps=taps,
        status=status,
        frames=frame_list,
        gauge_rows=gauge_rows if gauge_rows is not None and gauge_rows.size else None,
    )
    return rec
