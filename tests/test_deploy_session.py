"""``hman session`` end to end on the built-in emulator: with --yes, with scripted answers
(mount, note, skip, end of input = stop), resuming, and refusing a resume with another config;
each trial ends off the object at the home pose (``Home``), recorded in the manifest, and a trial
that did not get home is handled before the next one's set-up."""

from __future__ import annotations

import datetime as dt
import io
import json
from pathlib import Path

import numpy as np
import pytest

from hman_driver.config import config_dir, load_config
from realtime import campaign
from realtime.actions import ActionError, Context, Home
from realtime.cli import main, session_cmd
from recognition.dataset import load_campaign
from recognition.recording import load
from tests.test_realtime_supervisor import state

HOME = load_config().actions.home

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
    entries = {(e["object"], e["trial"]): e for e in m["entries"]}
    for p in planned:
        rec = load(p)
        assert rec.sequence[-1] == "home"
        h = np.flatnonzero(rec["action"] == len(rec.sequence) - 1)
        # the sliding left the finger 1 cm off the surface (3 cm from home) and 0.3 s × 0.04 m/s along ∥
        assert rec["x_n"][h[0]] > 0.015 and rec["x_t"][h[0]] > 0.01
        # ... and the trial ends off the object, at home, speed-limited on the way
        assert abs(rec["f_n"][-1]) < 0.1 and np.all(rec["f_n"][h] < 0.3)
        assert abs(rec["x_n"][-1]) <= HOME.tolerance_m and abs(rec["x_t"][-1]) <= HOME.tolerance_m
        assert np.hypot(rec["v_n"][h], rec["v_t"][h]).max() < 1.2 * HOME.speed_m_per_s
        e = entries[(rec.trial["object"], int(rec.trial["trial"]))]
        assert e["home"] == {
            "reached": True,
            "x_normal_m": pytest.approx(rec["x_n"][-1], abs=1e-6),
            "x_tangential_m": pytest.approx(rec["x_t"][-1], abs=1e-6),
            "force_normal_n": pytest.approx(rec["f_n"][-1], abs=1e-6),
        }
    # t01 was set up after t00 had ended at home
    t00_end = dt.datetime.fromisoformat(entries[("sponge", 0)]["time"])
    assert t00_end <= dt.datetime.fromisoformat(load(planned[1]).trial["start_time"]).replace(microsecond=0)
    assert m["pause_s"] == 0.0 and m["version"] == 2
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


def not_home(spec: campaign.TrialSpec, argv: list[str]) -> campaign.TrialOutcome:
    """A trial stopped by the supervisor before its way home (run_one's result for it)."""
    assert argv[-1] == "--home" or "--home" in argv
    pose = {"x_normal_m": 0.031, "x_tangential_m": 0.012, "force_normal_n": 3.9}
    return campaign.TrialOutcome(spec, "aborted", "SafetyStop: normal force", end_pose=pose)


def test_a_trial_that_did_not_get_home_asks_for_the_finger_or_stops(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(session_cmd, "run_one", not_home)
    # the operator: Enter (mount), Enter (no note), then q at "move it to the home pose"
    monkeypatch.setattr("sys.stdin", io.StringIO("\n\nq\n"))
    out = tmp_path / "s"
    assert main(["session", "--objects", "sponge", "--trials", "2", "--out", str(out), *SHORT]) == 1
    text = capsys.readouterr().out
    assert "the finger did not get back home (x_normal_m = +0.0310" in text
    [entry] = manifest(out)["entries"]  # t01 never started
    assert entry["home"] == {"reached": False, "x_normal_m": 0.031, "x_tangential_m": 0.012, "force_normal_n": 3.9}
    # --yes on the robot: no one to move the finger, so the session stops (exit 1)
    robot = ["--interface", "socketcan", "--channel", "can0", "--yes"]
    argv = ["session", "--objects", "sponge", "--trials", "2", "--out", str(tmp_path / "r"), *robot]
    assert main(argv) == 1
    text = capsys.readouterr().out
    assert "stopped: move the finger home by hand" in text and len(manifest(tmp_path / "r")["entries"]) == 1


def test_home_is_force_limited_and_ends_within_tolerance() -> None:
    ctx = Context()
    home = Home(HOME, contact_force_n=0.3)
    home.begin(0.0, state(x_normal=0.03, x_tangential=0.02, force_normal=2.0), ctx)
    sp = home.step(0.001, state(x_normal=0.03, x_tangential=0.02, force_normal=1.9), ctx)
    assert sp.r_normal < 0.03 and sp.r_tangential == 0.02 and not sp.done  # lifting along −⊥ first
    with pytest.raises(ActionError, match="while lifting off"):
        home.step(0.002, state(x_normal=0.03, x_tangential=0.02, force_normal=2.4), ctx)
    home.phase, home.t_phase = "return", 0.0
    with pytest.raises(ActionError, match="touches something on its way home"):
        home.step(0.01, state(x_normal=0.0, x_tangential=0.02, force_normal=0.4), ctx)
    home.phase, home.t_phase, home.t_in = "settle", 1.0, None
    at_home = state(x_normal=0.0, x_tangential=0.0005, force_normal=0.0)
    assert not home.step(1.0, at_home, ctx).done
    assert home.step(1.001 + HOME.settle_s, at_home, ctx).done
    home.t_in = None
    with pytest.raises(ActionError, match=r"not within actions\.home\.tolerance_m"):
        home.step(1.0 + HOME.settle_s + 2.5, state(x_normal=0.004, x_tangential=0.0, force_normal=0.0), ctx)
