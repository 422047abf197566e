"""Campaign planning, resuming and failure reporting, with a stand-in runner (no trials run)."""

from __future__ import annotations

from pathlib import Path

from realtime import campaign
from realtime.campaign import TrialOutcome, TrialSpec


def fake_runner(spec: TrialSpec) -> TrialOutcome:
    """Fails sponge t01, 'records' the rest (no file: the summary is what is under test)."""
    if spec.object == "sponge" and spec.trial == 1:
        return TrialOutcome(spec, "failed", "RunError: recorder: it broke")
    return TrialOutcome(spec, "completed", wall_s=1.0, robot_s=10.0, estimates={"restitution": 0.5})


def test_plan_is_trial_major_with_paths_seeds_and_run_arguments(tmp_path: Path) -> None:
    specs = campaign.plan(tmp_path, ["steel", "sponge"], 3, seed=4, indentation_s=6.0, sliding_s=2.0)
    assert [(s.object, s.trial) for s in specs[:3]] == [("steel", 0), ("sponge", 0), ("steel", 1)]
    assert specs[2].path == tmp_path / "steel" / "steel-t01.mcap"
    assert specs[0].seed == specs[2].seed == campaign.trial_seed(4, "steel")
    assert campaign.plan(tmp_path, ["steel"], 1, seed=4)[0].seed == specs[0].seed  # reproducible
    argv = specs[2].run_argv()
    assert argv[argv.index("--trial") + 1] == "1" and argv[argv.index("--pace") + 1] == "flat-out"
    assert argv[argv.index("--indentation-s") + 1] == "6.0" and str(specs[2].path) in argv


def test_failures_are_reported_and_counted(tmp_path: Path) -> None:
    specs = campaign.plan(tmp_path, ["steel", "sponge"], 2)
    seen: list[tuple[int, int]] = []
    summary = campaign.run_campaign(
        specs, fake_runner, jobs=1, on_outcome=lambda o, d, t: seen.append((d, t))
    )
    assert seen == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert summary.count("completed") == 3 and [o.spec.trial for o in summary.failed] == [1]
    text = "\n".join(summary.lines())
    assert "3 recorded, 0 already there, 0 aborted, 1 failed" in text
    assert "not in the data set" in text and "sponge-t01.mcap" in text and "it broke" in text


def test_resume_skips_only_completed_recordings(tmp_path: Path) -> None:
    specs = campaign.plan(tmp_path, ["steel"], 2)
    specs[0].path.parent.mkdir(parents=True)
    specs[0].path.write_bytes(b"\x89MCAP0\r\n truncated")  # an unfinished file is run again
    assert campaign.recorded_status(specs[0].path) is None
    assert campaign.recorded_status(tmp_path / "missing.mcap") is None
    summary = campaign.run_campaign(specs, fake_runner)
    assert summary.count("completed") == 2 and summary.count("skipped") == 0


def test_an_interrupted_trial_stops_an_in_process_campaign(tmp_path: Path) -> None:
    def interrupted(spec: TrialSpec) -> TrialOutcome:
        return TrialOutcome(spec, "aborted", "interrupted (Ctrl-C)")

    summary = campaign.run_campaign(campaign.plan(tmp_path, ["steel"], 3), interrupted)
    assert summary.interrupted and len(summary.outcomes) == 1
    assert "2 not run (stopped)" in summary.lines()[0]


def test_a_worker_loads_a_trials_config_once_and_again_when_its_file_changes(tmp_path: Path) -> None:
    import os
    import shutil

    from hman_driver.config import default_config_path
    from realtime.cli import campaign_cmd

    cfg_file = tmp_path / "hman.yaml"
    shutil.copy(default_config_path(), cfg_file)
    # the shipped config names its EDS relative to itself
    shutil.copy(default_config_path().parent / "drive.eds", tmp_path / "drive.eds")
    spec = TrialSpec("sponge", 0, 1, tmp_path / "t.mcap", indentation_s=3.0, config=str(cfg_file))
    first = campaign_cmd.trial_config(campaign_cmd.run_args(spec.run_argv()))
    again = campaign_cmd.trial_config(campaign_cmd.run_args(spec.run_argv()))
    assert again is first and first.actions.indentation.duration_s == 3.0
    other = TrialSpec("sponge", 0, 1, tmp_path / "t.mcap", indentation_s=4.0, config=str(cfg_file))
    assert campaign_cmd.trial_config(campaign_cmd.run_args(other.run_argv())).actions.indentation.duration_s == 4.0
    st = cfg_file.stat()
    os.utime(cfg_file, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # the file edited mid-campaign
    reloaded = campaign_cmd.trial_config(campaign_cmd.run_args(spec.run_argv()))
    assert reloaded is not first and reloaded == first
