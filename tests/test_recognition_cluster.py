"""`hman campaign --scheduler`: trials as tasks on a Dask cluster (a LocalCluster here), with
the local pool's resume and progress."""

from __future__ import annotations

from pathlib import Path

import pytest

from realtime import campaign
from realtime.campaign import TrialOutcome, TrialSpec
from realtime.cli import main

distributed = pytest.importorskip("distributed")  # the `cluster` extra; ./dev installs it
from realtime import cluster  # noqa: E402


@pytest.fixture(scope="module")
def local_cluster():  # type: ignore[no-untyped-def]
    # one worker thread: tasks run one at a time, in the order the scheduler picks them
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None
    ) as lc:
        yield lc


def fake_run(spec: TrialSpec) -> TrialOutcome:
    """Stands in for a trial: fails for trial 1 of 'cork', else reports completed."""
    if spec.object == "cork" and spec.trial == 1:
        raise RuntimeError("the emulator fell over")
    return TrialOutcome(spec, "completed", estimates={"stiffness": 1e3 * (spec.trial + 1)})


def test_dask_runs_every_trial_in_trial_major_order_and_reports_failures(
    local_cluster, tmp_path: Path
) -> None:  # type: ignore[no-untyped-def]
    specs = campaign.plan(tmp_path, ["steel", "cork", "sponge"], 3, seed=1, actions=("tap",))
    seen: list[tuple[int, int]] = []
    with distributed.Client(local_cluster) as client:
        summary = campaign.run_campaign(
            specs,
            fake_run,
            on_outcome=lambda o, done, total: seen.append((done, total)),
            scheduler=cluster.dask_scheduler(None, client),
        )
    assert seen == [(k, 9) for k in range(1, 10)]
    assert summary.count("completed") == 8 and summary.count("failed") == 1
    (failed,) = summary.failed
    assert (failed.spec.object, failed.spec.trial) == ("cork", 1)
    assert failed.reason == "RuntimeError: the emulator fell over"
    # one worker thread, priorities in plan order: trial-major, as the local pool
    assert [(o.spec.trial, o.spec.object) for o in summary.outcomes] == [(s.trial, s.object) for s in specs]


def test_hman_campaign_on_a_scheduler_records_and_resumes(
    local_cluster, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "campaign"
    argv = ["campaign", "--out", str(out), "--objects", "sponge", "--trials", "1", "--seed", "3"]
    argv += ["--scheduler", local_cluster.scheduler_address]
    # the tap alone keeps the trials short (the full sequence is what the local pool's tests run)
    real_plan = campaign.plan
    monkeypatch.setattr(campaign, "plan", lambda *a, **k: real_plan(*a, **{**k, "actions": ("tap",)}))
    assert main(argv) == 0
    first = capsys.readouterr().out
    assert main(argv) == 0
    second = capsys.readouterr().out
    assert f"with the Dask cluster at {local_cluster.scheduler_address}" in first
    assert "1 recorded, 0 already there, 0 aborted, 0 failed" in first
    assert campaign.recorded_status(out / "sponge" / "sponge-t00.mcap") == "completed"
    assert f"{'sponge':<32s} t00" in first  # the trial's progress line
    assert "0 recorded, 1 already there" in second


def test_an_unreachable_scheduler_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    argv = ["campaign", "--out", str(tmp_path), "--objects", "steel", "--trials", "1"]
    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 1.0)
    assert main([*argv, "--scheduler", "tcp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert (
        err.startswith("hman campaign: cannot reach the Dask scheduler at tcp://127.0.0.1:9")
        and "Traceback" not in err
    )
    assert err.count("\n") == 1


def test_guarded_turns_an_exception_into_a_failed_outcome(tmp_path: Path) -> None:
    spec = campaign.plan(tmp_path, ["cork"], 2, actions=("tap",))[1]
    o = cluster.guarded(fake_run, spec)
    assert o.status == "failed" and not o.ok and o.spec is spec
