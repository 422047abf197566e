"""``recover``: rewrite a truncated recording (killed writer) into a valid, indexed one.

The plain indexed reader needs the summary at the end of the file, which a killed recorder never
wrote. The records before the cut are intact up to the last flushed chunk, so a sequential
:class:`mcap.stream_reader.StreamReader` reads them (chunk CRCs checked) until the first record
that is cut or damaged; everything read is written again, streaming, into a new file with a fresh
summary and index.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Attachment, Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from .reader import DATA_ERRORS, MAGIC, RecordingError
from .schema import (
    META_RECOVERED,
    META_STATUS,
    STATUS,
    TIMING,
    from_time,
    status_message,
    status_metadata,
    to_json,
)


@dataclass
class RecoverReport:
    source: Path
    output: Path
    complete: bool  # the source was a finished file (nothing was cut)
    stopped: str  # why reading stopped early ("" when complete)
    messages: int
    channels: int
    attachments: int
    metadata: int
    first_log_time_ns: int
    last_log_time_ns: int
    counts: dict[str, int]
    had_status: bool

    def line(self) -> str:
        span = (self.last_log_time_ns - self.first_log_time_ns) * 1e-9 if self.messages else 0.0
        state = "complete file" if self.complete else f"cut short ({self.stopped})"
        return (
            f"{self.source}: {state}; recovered {self.messages} messages on {self.channels} channels "
            f"({span:.3f} s), {self.attachments} attachments, {self.metadata} metadata records → {self.output}"
        )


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
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    topics: dict[int, str] = {}
    counts: dict[str, int] = {}
    n_msg = n_att = n_meta = 0
    first = last = 0
    last_timing: bytes | None = None
    had_status = False
    complete = False
    stopped = ""
    dst.parent.mkdir(parents=True, exist_ok=True)
    part = dst.with_name(dst.name + ".part")
    with src.open("rb") as fin, part.open("wb") as fout:
        writer = Writer(fout, chunk_size=4 << 20, compression=CompressionType.ZSTD)
        writer.start(library="hman recover")
        reader = StreamReader(fin, validate_crcs=True)
        records = reader.records
        while True:
            try:
                rec = next(records)
            except StopIteration:
                complete = True
                break
            except DATA_ERRORS as exc:
                stopped = _why(exc)
                break
            if isinstance(rec, Schema):
                if rec.id not in schema_ids:
                    schema_ids[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                if rec.id not in channel_ids:
                    sid = schema_ids.get(rec.schema_id, 0)
                    channel_ids[rec.id] = writer.register_channel(
                        rec.topic, rec.message_encoding, sid, dict(rec.metadata)
                    )
                    topics[rec.id] = rec.topic
            elif isinstance(rec, Message):
                cid = channel_ids.get(rec.channel_id)
                if cid is None:
                    stopped = f"message on unknown channel {rec.channel_id}"
                    break
                writer.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                topic = topics[rec.channel_id]
                counts[topic] = counts.get(topic, 0) + 1
                first = rec.log_time if n_msg == 0 else min(first, rec.log_time)
                last = max(last, rec.log_time)
                n_msg += 1
                if topic == STATUS.topic:
                    had_status = True
                elif topic == TIMING.topic:
                    last_timing = rec.data
            elif isinstance(rec, Attachment):
                writer.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
                n_att += 1
            elif isinstance(rec, Metadata):
                writer.add_metadata(rec.name, dict(rec.metadata))
                n_meta += 1
                had_status = had_status or rec.name == META_STATUS
            elif isinstance(rec, DataEnd | Footer):
                continue  # the summary section is rebuilt; its records are skipped
        if not had_status:
            t_last = _robot_time(last_timing)
            reason = (
                "the recording ended without its closing status (the recorder was killed or crashed); "
                f"recovered by `hman recover` up to the last flushed chunk ({stopped or 'end of file'})"
            )
            msg = status_message(t_last, "truncated", reason, None, {"recovered": True}, {})
            writer.add_metadata(META_STATUS, status_metadata(msg))
            status_cid = next((c for o, c in channel_ids.items() if topics[o] == STATUS.topic), None)
            if status_cid is not None and n_msg:
                writer.add_message(status_cid, last, to_json(msg), last)
                counts[STATUS.topic] = counts.get(STATUS.topic, 0) + 1
        writer.add_metadata(
            META_RECOVERED,
            {
                "source": str(src),
                "complete": str(complete).lower(),
                "stopped": stopped,
                "messages": str(n_msg),
                "last_log_time_ns": str(last),
            },
        )
        writer.finish()
    if n_msg == 0 and not channel_ids:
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
        messages=n_msg,
        channels=len(channel_ids),
        attachments=n_att,
        metadata=n_meta,
        first_log_time_ns=first,
        last_log_time_ns=last,
        counts=counts,
        had_status=had_status,
    )


def _robot_time(timing_message: bytes | None) -> float:
    """Robot time of the last cycle that made it (from its timing message)."""
    if timing_message is None:
        return 0.0
    try:
        return from_time(json.loads(timing_message)["timestamp"])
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
