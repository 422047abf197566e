"""Recording in the loop's process (``Recorder(in_process=True)``, ``hman run --record-in-process``):
the same file as the recorder process writes, no second process, and a writer failure that never
reaches the loop. (Its SIGKILL behaviour: tests/test_recording_crash.py.)"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest
from recorded import HEARTBEAT

from hman_driver.config import load_config
from realtime.cli.common import target
from realtime.record import COLUMNS
from realtime.trial import Trial
from realtime.trial_meta import config_attachments, trial_metadata
from recognition.recording import Recorder, load
from recognition.recording.inline import InProcessWriter
from recognition.recording.writer import RecordingWriter

ACTIONS = ["tap"]


def _trial(path: Path, **recorder: object):  # type: ignore[no-untyped-def]
    cfg = load_config(overrides=HEARTBEAT)
    args = argparse.Namespace(interface=None, channel=None, object="sponge", seed=2, trial=0, config=None)
    with target(args, cfg) as tgt:
        rec = Recorder(
            path,
            columns=COLUMNS,
            metadata=trial_metadata(
                obj="sponge", trial=0, actions=ACTIONS, seed=2, target=tgt.description, emulated=True,
                pace="flat-out", cfg=cfg, config_path=None,
            ),
            attachments=config_attachments(cfg, None, emulated=True),
            blocking=True,
            in_process=True,
            **recorder,  # type: ignore[arg-type]
        ).start()
        assert isinstance(rec.process, InProcessWriter)
        with rec, tgt.robot() as robot:
            robot.setup()
            trial = Trial(robot, cfg, ACTIONS, pace="flat-out", on_cycle=rec.on_cycle)
            rec.begin(robot, trial)
            result = trial.run()
            report = rec.finish(result)
    return result, report


def test_in_process_recording_equals_the_loop_records(tmp_path: Path) -> None:
    result, report = _trial(tmp_path / "inline.mcap")
    assert result.completed and report.complete, report.warnings()
    assert report.affinity == "in the loop's process"
    rec = load(tmp_path / "inline.mcap")
    assert rec.status is not None and rec.status["status"] == "completed"
    assert len(rec) == len(result.series) > 1000
    for name in COLUMNS:
        if name in ("t", "wall"):
            np.testing.assert_allclose(rec[name], result.series[name], atol=1e-6, rtol=0)
        else:
            np.testing.assert_array_equal(rec[name], result.series[name], err_msg=name)


def test_a_writer_failure_is_counted_not_raised(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = RecordingWriter.write_ready
    calls = {"n": 0}

    def failing(self: RecordingWriter, *args: object, **kwargs: object) -> None:
        calls["n"] += 1
        if calls["n"] == 20:  # (batches and flushes): before the writer took the cycles
            raise RuntimeError("disk on fire")
        real(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(RecordingWriter, "write_ready", failing)
    result, report = _trial(tmp_path / "failing.mcap")
    assert result.completed  # the trial ran to its end
    assert "disk on fire" in report.error and report.dropped > 0 and not report.complete
    rec = load(tmp_path / "failing.mcap")  # still a finished, indexed file with what came before
    assert 0 < len(rec) < len(result.series)
    assert rec.status is not None and "RECORDER FELL BEHIND" in rec.status["reason"]
    # every cycle handed over is accounted for: written, or dropped after the failure
    counts = rec.status["recorder"]
    assert counts["cycles_sent"] == len(result.series)
    assert counts["cycles_sent"] == counts["cycles_dropped"] + len(rec) and counts["cycles_missing"] == 0


def test_in_process_needs_back_pressure() -> None:
    with pytest.raises(ValueError, match="flat-out"):
        Recorder("x.mcap", columns=COLUMNS, in_process=True, blocking=False)
