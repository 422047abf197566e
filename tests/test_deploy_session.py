"""``hman session`` end to end on the built-in emulator: with --yes, with scripted answers
(mount, note, skip, end of input = stop), resuming, and refusing a resume with another config."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest

from hman_driver.config import config_dir
from realtime import campaign
from realtime.cli import main
from recognition.dataset import load_campaign

SHORT = ["--pace", "flat-out", "--indentation-s", "0.5", "--sliding-s", "0.3"]


def manifest(out: Path) -> dict:
    return json.loads((out / "session.json").read_text())


def test_a_session_with_yes_records_the_campaign_layout_and_resumes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "s"
    argv = ["session", "--objects", "sponge,steel", "--trials", "2", "--out", str(out), "--yes", *SHORT]
    assert main(argv) == 0, capsys.readouterr().out
    # the same files as `hman campaign` would write, each closed as completed
    planned = [s.path for s in campaign.plan(out, ["sponge", "steel"], 2)]
    assert sorted(p.relative_to(out).as_posix() for p in planned) == [
        "sponge/sponge-t00.mcap", "sponge/sponge-t01.mcap", "steel/steel-t00.mcap", "steel/steel-t01.mcap",
    ]  # fmt: skip
    assert [campaign.recorded_status(p) for p in planned] == ["completed"] * 4
    m = manifest(out)
    assert m["objects"] == ["sponge", "steel"] and m["trials"] == 2 and m["operator"]
    assert m["config"] == str(config_dir() / "hman.yaml")
    assert sorted((e["object"], e["trial"], e["status"]) for e in m["entries"]) == [
        ("sponge", 0, "completed"), ("sponge", 1, "completed"), ("steel", 0, "completed"), ("steel", 1, "completed"),
    ]  # fmt: skip
    ds = load_campaign(out)  # what `hman recognise` reads
    assert sorted(t.object for t in ds.trials) == ["sponge", "sponge", "steel", "steel"]
    capsys.readouterr()
    assert main(argv) == 0  # again: nothing left to record
    text = capsys.readouterr().out
    assert "sponge: all 2 trial(s) recorded" in text and "steel: all 2 trial(s) recorded" in text
    assert "mount" not in text
    assert len(manifest(out)["runs"]) == 2


def test_scripted_answers_mount_note_skip_and_stop(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "s"
    # sponge: Enter, then its note; steel: s; glass: end of input (= q)
    monkeypatch.setattr("sys.stdin", io.StringIO("\nfinger touched the edge\ns\n"))
    argv = ["session", "--objects", "sponge,steel,glass", "--trials", "1", "--out", str(out), *SHORT]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "stopped by the operator" in text
    entries = {e["object"]: e for e in manifest(out)["entries"]}
    assert set(entries) == {"sponge", "steel"}
    assert (
        entries["sponge"]["status"] == "completed" and entries["sponge"]["note"] == "finger touched the edge"
    )
    assert entries["steel"]["status"] == "skipped"
    assert not (out / "steel").exists() and not (out / "glass").exists()
    # resumed: sponge is done; steel and glass are asked for again
    monkeypatch.setattr("sys.stdin", io.StringIO("q\n"))
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "sponge: all 1 trial(s) recorded" in text and "mount steel" in text


def test_a_resume_with_another_overlay_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "s"
    out.mkdir()
    (out / "session.json").write_text(
        json.dumps({"operator": "a", "started": "x", "config": str(config_dir() / "hman.yaml"),
                    "config_overlays": [], "target": "built-in emulator", "objects": ["sponge"], "trials": 1})
    )  # fmt: skip
    overlay = str(config_dir() / "first-run.yaml")
    rc = main(["session", "--objects", "sponge", "--trials", "1", "--out", str(out), "--yes",
               "--config-overlay", overlay, *SHORT])  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "give the same --config/--config-overlay to resume" in err
