"""Bad input to inspect / replay / recover and to recognition's loader: one clear line that names
the file and what is wrong (with the `hman recover` hint where it helps), exit code 2, no
traceback."""

from __future__ import annotations

import io
import os
from collections.abc import Callable
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from recorded import record_tap

from realtime.cli import main
from recording import RecordingError, load, recover

HINT = "hman recover"


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real recording (flat-out tap on the built-in emulator, through `hman run`)."""
    return record_tap(tmp_path_factory.mktemp("good"), "steel")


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
    chunk = summary.chunk_indexes[len(summary.chunk_indexes) // 2]
    mid = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[mid : mid + 64] = bytes(b ^ 0xFF for b in data[mid : mid + 64])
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
