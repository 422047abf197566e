"""Recording a real in-process trial (built-in emulator, flat out): every channel has one message
per cycle (or per frame/event), metadata and attachments intact, the loaded data equal to the
loop's own records, replay bit-exact; the hand-off counts what it cannot deliver."""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from recorded import HEARTBEAT, relaxed_config

from hman_driver.config import config_dir, default_config_path, load_config
from realtime.cli import main
from realtime.cli.common import target
from realtime.record import COLUMNS
from realtime.replay import replay
from realtime.trial import Trial, TrialResult
from realtime.trial_meta import config_attachments, trial_metadata, utc_iso
from recognition.recording import (
    BATCH_CYCLES,
    CYCLE_TOPICS,
    RESOLVED_CONFIG,
    Recorder,
    Recording,
    decode_batch,
    load,
)

OVERRIDES = {"actions": {"indentation": {"duration_s": 1.0}}, **HEARTBEAT}
ACTIONS = ["tap", "indentation"]


class Run:
    """One recorded trial and what the test saw of it directly."""

    result: TrialResult
    frames: int
    path: Path
    report: object
    rec: Recording
    cfg: object


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    path = tmp_path_factory.mktemp("rec") / "trial.mcap"
    cfg = load_config(overrides=OVERRIDES)
    args = argparse.Namespace(interface=None, channel=None, object="sponge", seed=3, trial=1, config=None)
    out = Run()
    with target(args, cfg) as tgt:
        rec = Recorder(
            path,
            columns=COLUMNS,
            metadata=trial_metadata(
                obj="sponge",
                trial=1,
                actions=ACTIONS,
                seed=3,
                target=tgt.description,
                emulated=True,
                pace="flat-out",
                cfg=cfg,
                config_path=None,
            ),
            attachments=config_attachments(cfg, None, emulated=True),
            blocking=True,
        ).start()
        with rec, tgt.robot() as robot:
            robot.setup()
            trial = Trial(robot, cfg, ACTIONS, pace="flat-out", on_cycle=rec.on_cycle)
            rec.begin(robot, trial)
            before = robot.stats.frames_rx + robot.stats.frames_tx
            out.result = trial.run()
            rec.detach()
            out.frames = robot.stats.frames_rx + robot.stats.frames_tx - before
            out.report = rec.finish(out.result)
    out.path, out.cfg = path, cfg
    out.rec = load(path, frames=True)
    return out


def test_the_trial_ran(run: Run) -> None:
    assert run.result.completed, run.result.reason
    assert run.result.timing.cycles == len(run.result.series) > 4000
    assert run.report.complete, run.report.warnings()  # type: ignore[attr-defined]


def test_every_channel_has_the_expected_number_of_messages(run: Run) -> None:
    n = len(run.result.series)
    # the indexed reader's own statistics, independent of our loader
    with run.path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    counts = {summary.channels[c].topic: k for c, k in summary.statistics.channel_message_counts.items()}
    # batches of at most BATCH_CYCLES cycles (shorter where a chunk was finished): far fewer
    # messages than cycles, the same number on every per-cycle topic and for the frames
    batches = counts[CYCLE_TOPICS[0].topic]
    assert -(-n // BATCH_CYCLES) <= batches < n // 10
    for t in CYCLE_TOPICS:
        assert counts[t.topic] == batches, t.topic
    # the frames after the last cycle (the release's zero torque) go with the last batch, or on
    # their own when the recorder's flush timer wrote that batch first (wall-clock timing)
    assert counts["/hman/can"] in (batches, batches + 1)
    for t in CYCLE_TOPICS:  # every cycle in them, once, in order
        with run.path.open("rb") as f:
            cycles = np.concatenate(
                [decode_batch(t.topic, m.data)[0] for _, _, m in make_reader(f).iter_messages(topics=[t.topic])]
            )
        assert cycles.tolist() == list(range(int(cycles[0]), int(cycles[0]) + n)), t.topic
    assert run.rec.frames is not None and len(run.rec.frames) == run.frames  # every frame, both ways
    loop_events = sum(1 for e in run.rec.events if e["source"] in ("action", "supervisor"))
    assert loop_events == len(run.result.events)
    starts = [e["action"] for e in run.rec.events if e["source"] == "trial" and e["what"] == "start"]
    ends = [e["action"] for e in run.rec.events if e["source"] == "trial" and e["what"] == "end"]
    assert starts == ends == ["surface_search", *ACTIONS]
    assert counts["/hman/restitution"] == 1
    assert counts["/hman/status"] == 1
    assert counts["/hman/context"] >= 1
    # duration and rate: robot time covers the cycles at the loop's period
    t = run.rec["t"]
    assert np.allclose(np.diff(t), run.cfg.period_s, atol=1e-9)  # type: ignore[attr-defined]
    assert run.report.duration_s == pytest.approx(n * run.cfg.period_s)  # type: ignore[attr-defined]


def test_loaded_columns_equal_the_loop_records(run: Run) -> None:
    s = run.result.series
    for name in COLUMNS:
        if name == "t":
            np.testing.assert_allclose(run.rec[name], s[name], atol=1e-9)
        elif name == "wall":  # log time in ns
            np.testing.assert_allclose(run.rec[name], s[name], atol=1e-6, rtol=0)
        else:
            np.testing.assert_array_equal(run.rec[name], s[name], err_msg=name)
    # derived fields
    assert set(np.unique(run.rec["drives_fresh"])) <= {0.0, 1.0}
    assert np.all(np.isfinite(run.rec["qd1"]))


def test_the_sensor_frame_wrench_comes_back_from_the_gauge_frames(run: Run) -> None:
    """The recorder left fx … tz out of every batch (the gauge frames give them back); the reader
    recomputes them on first use, without being asked for the frames, equal to the loop's."""
    st = run.rec.status
    assert st is not None and st["recorder"]["wrench_batches_written"] == 0
    assert st["recorder"]["wrench_batches_from_gauges"] == run.rec.counts["/hman/wrench"]
    rec = load(run.path)
    assert rec.frames is None and rec.gauge_rows is not None and rec.gauge_rows.size == len(rec)
    for name in ("fx", "fy", "fz", "tx", "ty", "tz"):
        np.testing.assert_array_equal(rec[name], run.result.series[name], err_msg=name)
    assert rec.gauge_rows is None  # computed once


def test_log_times_are_the_first_cycles_wall_clock(run: Run) -> None:
    """A batch's log time is its first cycle's wall clock; every cycle's is in `wall`."""
    with run.path.open("rb") as f:
        reader = make_reader(f)
        walls = {}
        for _, _ch, msg in reader.iter_messages(topics=["/hman/timing"]):
            walls[int(decode_batch("/hman/timing", msg.data)[0][0])] = msg.log_time
    cyc = run.rec["cycle"].astype(int)
    series_wall = dict(zip(cyc.tolist(), run.result.series["wall"].tolist(), strict=True))
    lt = np.array(sorted(walls.items()), dtype=float)
    np.testing.assert_allclose(lt[:, 1] * 1e-9, [series_wall[int(c)] for c in lt[:, 0]], atol=1e-6, rtol=0)
    assert np.all(np.diff(lt[:, 1]) >= 0)
    assert run.rec["wall"].tolist() == run.result.series["wall"].tolist()  # bit for bit


def test_frames_both_ways(run: Run) -> None:
    frames = run.rec.frames
    assert frames is not None and len(frames) == run.frames
    rx = sum(1 for f in frames if f[4])
    assert 0 < rx < len(frames)
    sync_id = run.cfg.can.sync_cob_id  # type: ignore[attr-defined]
    syncs = [f for f in frames if f[3] == sync_id and not f[4]]
    assert len(syncs) == len(run.result.series)  # one SYNC per cycle
    assert all(f[5] == b"" for f in syncs)


def test_metadata_and_attachments_intact(run: Run) -> None:
    meta = run.rec.trial
    assert meta["object"] == "sponge" and meta["trial"] == "1" and meta["seed"] == "3"
    assert meta["actions"] == "tap,indentation"
    assert meta["sequence"] == "surface_search,tap,indentation"
    assert meta["emulated"] == "true" and meta["pace"] == "flat-out"
    assert meta["software_version"] and meta["start_time"].endswith("Z")
    # what the emulated force sensor's set-up read (sim_backend/nodes/netft.py)
    assert (meta["force_sensor_serial"], meta["force_sensor_firmware"]) == ("EMULATED", "3.8 build 0")
    assert (meta["force_sensor_calibration_slot"], meta["force_sensor_units"]) == ("0", "N, N·mm")
    assert meta["force_sensor_counts_per_force"] == meta["force_sensor_counts_per_torque"] == "1000000"
    att = run.rec.attachments
    assert att["config/hman.yaml"] == default_config_path().read_bytes()
    assert att["config/objects.yaml"] == (config_dir() / "objects.yaml").read_bytes()
    assert att["config/drive.eds"] == (config_dir() / "drive.eds").read_bytes()
    resolved = json.loads(att[RESOLVED_CONFIG])
    assert resolved["actions"]["indentation"]["duration_s"] == 1.0  # the override is in it
    st = run.rec.status
    assert st is not None and st["status"] == "completed"
    assert st["timing"]["cycles"] == len(run.result.series)
    assert st["recorder"]["cycles_received"] == st["recorder"]["cycles_sent"] == len(run.result.series)
    assert st["recorder"]["frames_missing"] == st["recorder"]["cycles_dropped"] == 0
    assert st["estimates"]["restitution"] == pytest.approx(run.result.estimates["restitution"])
    assert run.rec.restitution is not None
    assert run.rec.restitution["psi"] == run.result.restitution.psi  # type: ignore[union-attr]


def test_utc_times_are_iso_8601_with_a_z() -> None:
    """The one formatter of the recording's start_time and the session manifest's times."""
    when = dt.datetime(2026, 12, 18, 16, 20, 5, 123456, tzinfo=dt.UTC)
    assert utc_iso(when) == "2026-12-18T16:20:05Z"
    assert utc_iso(when, timespec="auto") == "2026-12-18T16:20:05.123456Z"


def test_replay_reproduces_the_estimates_exactly(run: Run) -> None:
    res = replay(run.rec)
    assert res.incomplete == ""
    assert res.max_abs_diff == {"f0": 0.0, "kappa": 0.0, "d": 0.0, "mu": 0.0}
    assert res.steps == int(run.rec["drives_fresh"].sum())
    for k, v in run.result.estimates.items():
        assert res.estimates_replayed[k] == pytest.approx(v, rel=1e-12), k


def test_replay_with_another_config_shows_another_estimator(run: Run) -> None:
    other = load_config(overrides={**OVERRIDES, "estimator": {"rebase_kappa_std": 0.1}})
    res = replay(run.rec, other, "other")
    assert res.max_abs_diff["kappa"] > 0.0
    assert all(math.isfinite(v) for v in res.max_abs_diff.values())


def test_hman_run_inspect_replay_in_process(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "cli.mcap"
    cfg = str(relaxed_config(tmp_path / "cfg"))
    run = [
        "run",
        "--object",
        "steel",
        "--actions",
        "tap",
        "--pace",
        "flat-out",
        "--seed",
        "5",
        "--config",
        cfg,
    ]
    code = main([*run, "--record", str(path)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert f"recording {path}" in out and "dropped 0 cycles, 0 frames" in out
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "/hman/robot_state" in out and "status: completed" in out and "config/hman.yaml" in out
    assert "steel" in out
    assert main(["replay", str(path)]) == 0
    assert "exactly" in capsys.readouterr().out
    pytest.importorskip("matplotlib")
    png = tmp_path / "plot.png"
    assert main(["inspect", str(path), "--plot", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_default_path_and_no_record(tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.chdir(tmp_path)
    cfg = str(relaxed_config(tmp_path / "cfg"))
    common = ["run", "--object", "steel", "--actions", "tap", "--pace", "flat-out", "--config", cfg]
    assert main([*common, "--no-record"]) == 0
    assert not (tmp_path / "recordings").exists()
    capsys.readouterr()
    assert main(common) == 0
    files = list((tmp_path / "recordings").glob("steel-*.mcap"))
    assert len(files) == 1 and len(files[0].stem) == len("steel-20260101T000000Z")
    load(files[0])


def _stopped(pid: int) -> bool:
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()[0] == "T"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc to see the recorder stopped")
def test_a_recorder_that_falls_behind_is_counted_not_silent(tmp_path: Path) -> None:
    """Stop the recorder process: the pipe fills, the backlog fills, the rest is dropped; every
    record is accounted for (received + dropped = sent) and the status says so."""
    path = tmp_path / "behind.mcap"
    rec = Recorder(path, columns=COLUMNS, backlog_cycles=200).start()
    rec.begin(None, sequence=["x"], period_s=1e-3)
    pid = rec.ready["pid"]
    os.kill(pid, signal.SIGSTOP)
    deadline = time.monotonic() + 10
    while not _stopped(pid):
        assert time.monotonic() < deadline, "recorder did not stop"
    row = [0.0] * len(COLUMNS)
    n = 0
    while rec.counts["cycles_dropped"] < 50:  # the pipe (≈ 2000 cycles) and the backlog are full
        row[0] = n * 1e-3
        row[1] = 1.7e9 + n * 1e-3
        rec.on_frame(time.time(), 0x80, b"", False)
        rec.on_cycle(tuple(row))
        n += 1
        assert n < 100_000
    os.kill(pid, signal.SIGCONT)
    report = rec.finish()
    c = report.counts
    assert c["cycles_sent"] == n
    assert c["cycles_dropped"] >= 50 and c["backlog_max"] > 0
    assert c["cycles_received"] + c["cycles_dropped"] == n and c["cycles_missing"] == 0
    assert c["frames_received"] + c["frames_dropped"] == c["frames_sent"] == n
    assert report.behind and not report.complete
    assert any("RECORDER FELL BEHIND" in w for w in report.warnings())
    r = load(path)
    assert len(r) == c["cycles_received"]
    assert "RECORDER FELL BEHIND" in r.status["reason"]  # type: ignore[index]
    assert any(e["source"] == "recorder" and "missing" in e["what"] for e in r.events)


def test_run_on_the_emulator_prints_estimates_beside_the_truth(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """On the built-in emulator `hman run` knows what it drew: each estimate is printed beside
    that truth with its relative error (rest_force depends on the pose: no truth)."""
    from hman_driver.config import load_objects

    cfg = str(relaxed_config(tmp_path / "cfg"))
    args = ["run", "--object", "sponge", "--actions", "tap,indentation", "--indentation-s", "2"]
    assert main([*args, "--pace", "flat-out", "--no-record", "--seed", "1", "--config", cfg]) == 0
    out = capsys.readouterr().out.splitlines()
    head = out.index("estimates vs the emulated object (this trial's draw):")
    rows = {ln.split()[0]: ln.split()[1:] for ln in out[head + 2 :]}
    assert set(rows) >= {"restitution", "stiffness", "viscosity", "rest_force"}
    est, truth, err = (float(x.rstrip("%")) for x in rows["restitution"])
    sponge = load_objects().objects["sponge"]
    assert abs(truth - sponge.restitution) <= 4 * sponge.spread * sponge.restitution  # a draw of it
    # est and truth are printed to 4 decimals: recomputing the error from them is good to ±1e-4/truth
    assert err == pytest.approx(100 * (est - truth) / truth, abs=100 * 1e-4 / truth + 0.01)
    assert abs(err) < 5.0
    assert rows["rest_force"][1] == "—"


def test_replay_follows_the_friction_reopen_of_a_sliding(tmp_path: Path) -> None:
    """A sliding re-opens P_μμ (estimator.reopen_friction_on_sliding): the loop says so in its
    events, the replay does the same at the same cycle (μ̂ bit-exact), and a replay with the
    re-open switched off gives another μ̂, so the replay's re-open is what makes it exact."""
    path = tmp_path / "slide.mcap"
    run = ["run", "--object", "sponge", "--actions", "tap,sliding", "--sliding-s", "0.5"]
    run += ["--pace", "flat-out", "--seed", "2", "--config", str(relaxed_config(tmp_path / "cfg"))]
    assert main([*run, "--record", str(path)]) == 0
    rec = load(path)
    reopened = [e for e in rec.events if e["action"] == "estimator" and "μ re-opened" in e["what"]]
    assert len(reopened) == 1, rec.events
    res = replay(rec)
    assert res.incomplete == ""
    assert res.max_abs_diff["mu"] == 0.0
    off = load_config(overrides={**HEARTBEAT, "estimator": {"reopen_friction_on_sliding": False}})
    assert replay(rec, off, "off").max_abs_diff["mu"] > 1e-6


def test_a_closed_recording_is_compacted_into_large_chunks(run: Run) -> None:
    """The recorder finishes a chunk every 100 ms while the trial runs (what a SIGKILL can
    lose), then rewrites the closed file with large chunks (they compress better)."""
    with run.path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.chunk_count <= run.path.stat().st_size // (1 << 20) + 1
    assert not run.path.with_name(run.path.name + ".compact").exists()
