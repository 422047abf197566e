"""Bad input to inspect / replay / recover and to recognition's loader: one clear line that names
the file and what is wrong (with the `hman recover` hint where it helps), exit code 2, no
traceback."""

from __future__ import annotations

import io
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from recorded import record_tap

from realtime.cli import main
from realtime.replay import replay
from recognition.recording import RecordingError, load, recover
from recognition.recording.schema import CYCLE_TOPICS

HINT = "hman recover"


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real recording (flat-out tap on the built-in emulator, through `hman run`), with the
    small chunks the recorder writes while a trial runs (a closed file is compacted into one or
    two large ones; the files a crash leaves have these): rechunked with the mcap package."""
    folder = tmp_path_factory.mktemp("good")
    return _small_chunks(record_tap(folder, "steel"), folder / "steel-small-chunks.mcap")


def _small_chunks(src: Path, out: Path, chunk_size: int = 32 << 10) -> Path:
    with src.open("rb") as fin, out.open("wb") as fout:
        reader = make_reader(fin)
        summary = reader.get_summary()
        assert summary is not None
        w = Writer(fout, chunk_size=chunk_size)
        w.start()
        sid = {s.id: w.register_schema(s.name, s.encoding, s.data) for s in summary.schemas.values()}
        cid = {
            c.id: w.register_channel(c.topic, c.message_encoding, sid[c.schema_id], dict(c.metadata))
            for c in summary.channels.values()
        }
        for m in reader.iter_metadata():
            if m.name == "hman.trial":
                w.add_metadata(m.name, dict(m.metadata))
        for a in reader.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for _, ch, msg in reader.iter_messages():
            w.add_message(cid[ch.id], msg.log_time, msg.data, msg.publish_time)
        for m in reader.iter_metadata():
            if m.name != "hman.trial":
                w.add_metadata(m.name, dict(m.metadata))
        w.finish()
    return out


def _truncated(good: Path, tmp: Path) -> Path:
    out = tmp / "truncated.mcap"
    data = good.read_bytes()
    out.write_bytes(data[: len(data) * 2 // 3])
    return out


def _garbage(good: Path, tmp: Path) -> Path:
    out = tmp / "garbage.mcap"
    out.write_bytes(os.urandom(5000))
    return out


def _empty(good: Path, tmp: Path) -> Path:
    out = tmp / "empty.mcap"
    out.write_bytes(b"")
    return out


def _missing(good: Path, tmp: Path) -> Path:
    return tmp / "missing.mcap"


def _magic_then_garbage(good: Path, tmp: Path) -> Path:
    out = tmp / "magic-garbage.mcap"
    out.write_bytes(good.read_bytes()[:8] + os.urandom(3000))
    return out


def _corrupt_chunk(good: Path, tmp: Path) -> Path:
    """Complete file (footer and index intact) with bytes flipped inside one chunk's data."""
    out = tmp / "corrupt.mcap"
    data = bytearray(good.read_bytes())
    with good.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert len(summary.chunk_indexes) >= 5
    chunk = summary.chunk_indexes[len(summary.chunk_indexes) // 2]
    mid = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[mid : mid + 100] = b"\0" * 100  # 100 bytes overwritten in the middle
    out.write_bytes(bytes(data))
    return out


BAD: dict[str, tuple[Callable[[Path, Path], Path], str]] = {
    "truncated": (_truncated, "truncated or unfinished"),
    "garbage": (_garbage, "not an MCAP file"),
    "empty": (_empty, "empty file"),
    "missing": (_missing, "no such file"),
    "magic then garbage": (_magic_then_garbage, "truncated or unfinished"),
}


def _one_clean_line(err: str, path: Path, problem: str) -> None:
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert str(path) in lines[0] and problem in lines[0], err


@pytest.mark.parametrize("kind", list(BAD))
@pytest.mark.parametrize("command", ["inspect", "replay"])
def test_inspect_and_replay_refuse_bad_files_cleanly(
    good: Path, tmp_path: Path, kind: str, command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    make, problem = BAD[kind]
    path = make(good, tmp_path)
    assert main([command, str(path)]) == 2
    err = capsys.readouterr().err
    _one_clean_line(err, path, problem)
    if kind in ("truncated", "magic then garbage"):
        assert HINT in err


@pytest.mark.parametrize("kind", list(BAD))
def test_the_loader_raises_one_clear_error(good: Path, tmp_path: Path, kind: str) -> None:
    make, problem = BAD[kind]
    path = make(good, tmp_path)
    with pytest.raises(RecordingError) as exc:
        load(path)
    text = str(exc.value)
    assert "\n" not in text and str(path) in text and problem in text


def test_corrupt_data_in_a_finished_file(
    good: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _corrupt_chunk(good, tmp_path)
    with pytest.raises(RecordingError) as exc:
        load(path)
    assert str(path) in str(exc.value)
    assert main(["replay", str(path)]) == 2
    _one_clean_line(capsys.readouterr().err, path, "damaged")


def test_a_plain_mcap_that_is_not_a_recording(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "other.mcap"
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    sid = w.register_schema("x", "jsonschema", b"{}")
    cid = w.register_channel("/other", "json", sid)
    w.add_message(cid, 1, b"{}", 1)
    w.finish()
    path.write_bytes(buf.getvalue())
    with pytest.raises(RecordingError, match="not an HMan recording"):
        load(path)
    assert main(["replay", str(path)]) == 2
    _one_clean_line(capsys.readouterr().err, path, "not an HMan recording")
    assert main(["inspect", str(path)]) == 0  # any MCAP file can be inspected
    assert "/other" in capsys.readouterr().out


def test_recover_refuses_what_it_cannot_recover(
    good: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for make, problem in ((_garbage, "not an MCAP file"), (_missing, "no such file")):
        path = make(good, tmp_path)
        assert main(["recover", str(path), "-o", str(tmp_path / "out.mcap")]) == 2
        _one_clean_line(capsys.readouterr().err, path, problem)
    path = _magic_then_garbage(good, tmp_path)
    assert main(["recover", str(path), "-o", str(tmp_path / "out.mcap")]) == 2
    _one_clean_line(capsys.readouterr().err, path, "nothing recoverable")
    assert not (tmp_path / "out.mcap").exists()
    with pytest.raises(RecordingError, match="refusing to overwrite"):
        recover(good, good)


def test_recover_a_truncated_file_and_a_complete_one(
    good: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    whole = load(good)
    cut = _truncated(good, tmp_path)
    assert main(["recover", str(cut)]) == 0
    out = capsys.readouterr().out
    assert "cut short" in out
    rec = load(tmp_path / "truncated.recovered.mcap")
    assert 0 < len(rec) < len(whole)
    assert rec.status is not None and rec.status["status"] == "truncated"
    assert rec.attachments == whole.attachments and rec.trial == whole.trial
    assert main(["replay", str(tmp_path / "truncated.recovered.mcap")]) == 0  # still exact
    capsys.readouterr()
    assert main(["recover", str(good), "-o", str(tmp_path / "copy.mcap")]) == 0
    assert "complete file" in capsys.readouterr().out
    copy = load(tmp_path / "copy.mcap")
    assert copy.counts == {**whole.counts} and copy.status == whole.status


def test_replay_of_a_file_cut_between_the_topics_of_one_batch(good: Path) -> None:
    """A cut may keep a batch's /hman/command and /hman/robot_state and lose its /hman/dekf (the
    reader gives NaN there): the replay stops before those cycles instead of comparing with NaN
    (found as a flaky `recover` + `replay` test whose 2/3 cut fell inside a batch)."""
    rec = load(good)
    n, lost = len(rec), 100
    for name in next(t for t in CYCLE_TOPICS if t.topic == "/hman/dekf").fields:
        col = rec.columns[name.column or name.name] = rec[name.column or name.name].copy()
        col[n - lost :] = np.nan
    res = replay(rec)
    assert res.cycles == n - lost and res.exact
    assert f"{lost} of {n} cycles" in res.incomplete


# ---------------------------------------------------------------------------- never destroy a recording
def test_run_refuses_to_overwrite_an_existing_recording(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    old = tmp_path / "old.mcap"
    old.write_bytes(b"a recording someone needs")
    code = main(["run", "--object", "sponge", "--actions", "tap", "--pace", "flat-out", "--record", str(old)])
    assert code == 1
    err = capsys.readouterr().err
    assert str(old) in err and "--force" in err and "Traceback" not in err
    assert old.read_bytes() == b"a recording someone needs"


def test_recover_refuses_an_existing_output_and_never_writes_over_its_input(
    good: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cut = _truncated(good, tmp_path)
    before = cut.read_bytes()
    other = tmp_path / "other.mcap"
    other.write_bytes(b"keep me")
    assert main(["recover", str(cut), "-o", str(other)]) == 2
    assert other.read_bytes() == b"keep me" and "--force" in capsys.readouterr().err
    link = tmp_path / "link.mcap"
    os.link(cut, link)  # a hard link to the input: the same file under another name
    assert main(["recover", str(cut), "-o", str(link), "--force"]) == 2
    assert "same file" in capsys.readouterr().err
    assert cut.read_bytes() == before
    assert main(["recover", str(cut), "-o", str(other), "--force"]) == 0
    assert load(other).status is not None and cut.read_bytes() == before


def test_every_tap_is_recorded_as_it_is_measured(tmp_path: Path) -> None:
    """`--actions tap,tap` records two ψ (format 1 kept one), each written the cycle it was
    measured rather than at the end (so a SIGKILL after a tap keeps it)."""
    rec = load(record_tap(tmp_path, "sponge", "--actions", "tap,tap"))
    assert [m["tap"] for m in rec.taps] == [0, 1]
    assert rec.taps[0]["contact_time"] < rec.taps[1]["contact_time"]
    assert all(m["ok"] and m["psi"] is not None for m in rec.taps)
    assert rec.restitution == rec.taps[0]


def test_inspect_checks_chunk_crcs(good: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A file whose summary is intact around a damaged chunk is not "completed"."""
    assert main(["inspect", str(good)]) == 0
    assert "status: completed" in capsys.readouterr().out
    path = _corrupt_chunk(good, tmp_path)
    assert main(["inspect", str(path)]) == 2
    out, err = capsys.readouterr()
    assert "status: completed" not in out and "status: damaged" in out
    _one_clean_line(err, path, "fail their CRC")
    assert "hman recover" in err


def test_recover_keeps_the_intact_chunks_after_a_damaged_one(good: Path, tmp_path: Path) -> None:
    whole = load(good)
    path = _corrupt_chunk(good, tmp_path)
    rep = recover(path, tmp_path / "out.mcap")
    assert len(rep.damaged_chunks) == 1 and not rep.complete and not rep.stopped
    rec = load(tmp_path / "out.mcap")
    # the cycles after the damaged chunk are there, up to the last one; only that chunk's
    # messages are not (a chunk of 32 kB holds a few batches of some topics)
    assert rec["cycle"][-1] == whole["cycle"][-1]
    total, kept = sum(whole.counts.values()), sum(rec.counts.values())
    assert 0 < total - kept < total // 4
    assert rec.status is not None and rec.status["status"] == "completed"  # its own closing status
    assert rec.metadata["hman.recovered"]["damaged_chunks"].startswith("chunk ")


def test_a_format_1_recording_is_refused_naming_its_version(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Format 1 (per-cycle JSON) is not read: one line saying which version the file is."""
    path = tmp_path / "v1.mcap"
    with path.open("wb") as f:  # what format 1 looked like, written with the mcap package
        w = Writer(f)
        w.start()
        sid = w.register_schema("hman.RobotState", "jsonschema", b'{"type":"object"}')
        cid = w.register_channel("/hman/robot_state", "json", sid)
        w.add_metadata("hman.trial", {"object": "sponge", "format_version": "1", "period_s": "0.001"})
        w.add_message(cid, 1, b'{"timestamp":{"sec":0,"nsec":0},"cycle":0,"x_normal":0.0}', 1)
        w.finish()
    with pytest.raises(RecordingError, match="format version 1"):
        load(path)
    assert main(["replay", str(path)]) == 2
    _one_clean_line(capsys.readouterr().err, path, "format version 1")


def test_replay_stops_where_a_cut_file_lacks_some_topics(good: Path) -> None:
    """A recovered file's last batches may cover a cycle on some topics only (NaN in the others):
    the replay runs over the rows that have every input and says how many it left out."""
    from realtime.replay import replay

    rec = load(good)
    n = len(rec)
    rec.columns["action"] = rec["action"].copy()
    rec.columns["action"][n - 7 :] = np.nan  # the estimator topic's last batch did not make it
    res = replay(rec)
    assert res.cycles == n - 7
    assert f"7 of {n} cycles" in res.incomplete
    assert all(v == 0.0 for v in res.max_abs_diff.values())  # the rows it did replay are exact
