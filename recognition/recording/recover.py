"""Rewriting recordings: ``recover`` a truncated or damaged one, ``compact`` a finished one.

The plain indexed reader needs the summary at the end of the file, which a killed recorder never
wrote. :func:`recover` reads the file sequentially (:class:`mcap.stream_reader.StreamReader`,
chunks handed over whole): every chunk is checked against its CRC on its own, a damaged chunk is
skipped and counted, and the intact chunks after it are kept; reading stops only where the
record structure itself is cut (a truncated file) or broken. Everything read is written again,
streaming, into a new file with a fresh summary and index.

:func:`compact` is the same copy for a finished file: the recorder finishes a chunk every 100 ms
so that a SIGKILL loses little, and small chunks compress ~10 % worse; when a recording closes
normally it is rewritten once with large chunks and renamed over the original (atomic: a killed
compaction leaves the original, finished file).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from .reader import DATA_ERRORS, MAGIC, RecordingError
from .schema import (
    META_RECOVERED,
    META_STATUS,
    STATUS,
    TIMING,
    decode_batch,
    status_message,
    status_metadata,
    to_json,
)

REWRITE_CHUNK_SIZE = 4 << 20  # the chunks of a rewritten file (compression works on a chunk)


@dataclass
class RecoverReport:
    source: Path
    output: Path
    complete: bool  # the source was a finished, undamaged file (nothing was cut or skipped)
    stopped: str  # why reading stopped early ("" when it reached the end)
    messages: int
    channels: int
    attachments: int
    metadata: int
    first_log_time_ns: int
    last_log_time_ns: int
    counts: dict[str, int]
    had_status: bool
    damaged_chunks: list[str] = field(default_factory=list)  # skipped chunks, and why

    def line(self) -> str:
        span = (self.last_log_time_ns - self.first_log_time_ns) * 1e-9 if self.messages else 0.0
        if self.complete:
            state = "complete file"
        elif self.stopped:
            state = f"cut short ({self.stopped})"
        else:
            state = "damaged"
        if self.damaged_chunks:
            state += f"; skipped {len(self.damaged_chunks)} damaged chunk(s), kept the ones after"
        return (
            f"{self.source}: {state}; recovered {self.messages} messages on {self.channels} channels "
            f"({span:.3f} s), {self.attachments} attachments, {self.metadata} metadata records → {self.output}"
        )


class _Copy:
    """Records of one file → a new Writer, ids mapped, with the counts a report needs."""

    def __init__(self, out: BinaryIO, library: str) -> None:
        self.writer = Writer(out, chunk_size=REWRITE_CHUNK_SIZE, compression=CompressionType.ZSTD)
        self.library = library
        self.started = False
        self.schema_ids: dict[int, int] = {}
        self.channel_ids: dict[int, int] = {}
        self.topics: dict[int, str] = {}
        self.counts: dict[str, int] = {}
        self.n_msg = self.n_att = self.n_meta = 0
        self.first = self.last = 0
        self.last_timing: bytes | None = None
        self.had_status = False

    def start(self, profile: str = "", library: str | None = None) -> None:
        if not self.started:
            self.writer.start(profile=profile, library=library or self.library)
            self.started = True

    def add(self, rec: object) -> str:
        """Copy one record; "" or why the copy cannot go on (a message on an unknown channel)."""
        self.start()
        w = self.writer
        if isinstance(rec, Schema):
            if rec.id not in self.schema_ids:
                self.schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
        elif isinstance(rec, Channel):
            if rec.id not in self.channel_ids:
                sid = self.schema_ids.get(rec.schema_id, 0)
                self.channel_ids[rec.id] = w.register_channel(
                    rec.topic, rec.message_encoding, sid, dict(rec.metadata)
                )
                self.topics[rec.id] = rec.topic
        elif isinstance(rec, Message):
            cid = self.channel_ids.get(rec.channel_id)
            if cid is None:
                return f"message on unknown channel {rec.channel_id}"
            w.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
            topic = self.topics[rec.channel_id]
            self.counts[topic] = self.counts.get(topic, 0) + 1
            self.first = rec.log_time if self.n_msg == 0 else min(self.first, rec.log_time)
            self.last = max(self.last, rec.log_time)
            self.n_msg += 1
            if topic == STATUS.topic:
                self.had_status = True
            elif topic == TIMING.topic:
                self.last_timing = rec.data
        elif isinstance(rec, Attachment):
            w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
            self.n_att += 1
        elif isinstance(rec, Metadata):
            w.add_metadata(rec.name, dict(rec.metadata))
            self.n_meta += 1
            self.had_status = self.had_status or rec.name == META_STATUS
        return ""


def _records(fin: BinaryIO, damaged: list[str]) -> Iterator[object]:
    """The file's records in order, chunks opened one by one with their CRC checked; a damaged
    chunk is noted in ``damaged`` and skipped. Raises what the stream reader raises where the
    record structure is cut or broken."""
    n_chunk = 0
    for rec in StreamReader(fin, emit_chunks=True).records:
        if isinstance(rec, Chunk):
            n_chunk += 1
            try:
                inner = breakup_chunk(rec, validate_crc=True)
            except DATA_ERRORS as exc:
                damaged.append(f"chunk {n_chunk}: {_why(exc)}")
                continue
            yield from inner
        elif not isinstance(rec, DataEnd | Footer):  # the summary section is rebuilt
            yield rec


def damaged_chunks(path: str | Path) -> list[str]:
    """Every chunk of a file checked against its CRC (what the indexed summary cannot say):
    one line per damaged chunk, or where the record structure itself is broken; [] if intact."""
    damaged: list[str] = []
    try:
        with Path(path).open("rb") as f:
            for _ in _records(f, damaged):
                pass
    except DATA_ERRORS as exc:
        damaged.append(f"records unreadable after that: {_why(exc)}")
    return damaged


def recover(source: str | Path, output: str | Path, *, force: bool = False) -> RecoverReport:
    """Copy every intact record of ``source`` into a new, finished MCAP file ``output``. An
    existing ``output`` is refused unless ``force``; the source itself (by path, symlink or hard
    link) always. The file is written beside ``output`` and renamed over it when finished."""
    src, dst = Path(source), Path(output)
    if not src.is_file():
        raise RecordingError(src, "no such file")
    if src.resolve() == dst.resolve() or (dst.exists() and src.samefile(dst)):
        raise RecordingError(
            src, f"refusing to overwrite the file being recovered ({dst} is the same file); give -o OTHER.mcap"
        )
    if dst.exists() and not force:
        raise RecordingError(dst, "exists: refusing to overwrite it; give another -o or add --force")
    with src.open("rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise RecordingError(
                src, "not an MCAP file (it does not start with the MCAP magic bytes); nothing to recover"
            )
    stopped = ""
    damaged: list[str] = []
    dst.parent.mkdir(parents=True, exist_ok=True)
    part = dst.with_name(dst.name + ".part")
    with src.open("rb") as fin, part.open("wb") as fout:
        copy = _Copy(fout, "hman recover")
        try:
            for rec in _records(fin, damaged):
                if isinstance(rec, Header):
                    copy.start(rec.profile, "hman recover")
                    continue
                stopped = copy.add(rec)
                if stopped:
                    break
        except DATA_ERRORS as exc:
            stopped = _why(exc)
        complete = not stopped and not damaged
        w = copy.writer
        copy.start()
        if not copy.had_status:
            why = stopped or (f"{len(damaged)} damaged chunk(s) skipped" if damaged else "end of file")
            reason = (
                "the recording ended without its closing status (the recorder was killed or crashed); "
                f"recovered by `hman recover` up to the last flushed chunk ({why})"
            )
            msg = status_message(_robot_time(copy.last_timing), "truncated", reason, None, {"recovered": True}, {})
            w.add_metadata(META_STATUS, status_metadata(msg))
            status_cid = next((c for o, c in copy.channel_ids.items() if copy.topics[o] == STATUS.topic), None)
            if status_cid is not None and copy.n_msg:
                w.add_message(status_cid, copy.last, to_json(msg), copy.last)
                copy.counts[STATUS.topic] = copy.counts.get(STATUS.topic, 0) + 1
        w.add_metadata(
            META_RECOVERED,
            {
                "source": str(src),
                "complete": str(complete).lower(),
                "stopped": stopped,
                "damaged_chunks": "; ".join(damaged),
                "messages": str(copy.n_msg),
                "last_log_time_ns": str(copy.last),
            },
        )
        w.finish()
    if copy.n_msg == 0 and not copy.channel_ids:
        part.unlink(missing_ok=True)
        raise RecordingError(
            src, f"nothing recoverable: no complete chunk before the cut ({stopped or 'empty'})"
        )
    part.replace(dst)
    return RecoverReport(
        source=src,
        output=dst,
        complete=complete,
        stopped=stopped,
        messages=copy.n_msg,
        channels=len(copy.channel_ids),
        attachments=copy.n_att,
        metadata=copy.n_meta,
        first_log_time_ns=copy.first,
        last_log_time_ns=copy.last,
        counts=copy.counts,
        had_status=copy.had_status,
        damaged_chunks=damaged,
    )


def compact(path: str | Path) -> int:
    """Rewrite a finished recording with large chunks, in place and atomically; its new size.
    Raises what reading or writing raises, leaving ``path`` as it was."""
    p = Path(path)
    part = p.with_name(p.name + ".compact")
    try:
        with p.open("rb") as fin, part.open("wb") as fout:
            copy = _Copy(fout, "")
            for rec in StreamReader(fin, validate_crcs=True).records:
                if isinstance(rec, Header):
                    copy.start(rec.profile, rec.library)
                elif not isinstance(rec, DataEnd | Footer):
                    why = copy.add(rec)
                    if why:
                        raise ValueError(why)
            copy.writer.finish()
            fout.flush()
            os.fsync(fout.fileno())
        part.replace(p)
    finally:
        part.unlink(missing_ok=True)
    return p.stat().st_size


def _robot_time(timing_message: bytes | None) -> float:
    """Robot time of the last cycle that made it (from its timing batch)."""
    if timing_message is None:
        return 0.0
    try:
        t = decode_batch(TIMING.topic, timing_message)[1]["t"]
        return float(t[-1]) if t.size else 0.0
    except (ValueError, KeyError, TypeError):
        return 0.0


def _why(exc: BaseException) -> str:
    name = type(exc).__name__
    if name == "EndOfFile":
        return "the file ends inside a record"
    if name == "CRCValidationError":
        return f"a chunk fails its CRC ({exc})"
    text = str(exc)
    return f"{name}: {text}" if text else name
