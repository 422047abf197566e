"""Crash safety of `hman run --record`, in subprocesses: SIGKILL mid-run loses at most the last
flush interval (recovered by `hman recover`), SIGTERM and Ctrl-C close the file cleanly, and a
killed loop still leaves a finished file behind (the recorder process closes it)."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from recorded import relaxed_config

from realtime.cli import main
from realtime.replay import replay
from recognition.recording import MAGIC, RecordingError, load
from recognition.recording.handoff import HANDOFF_CYCLES as BATCH_CYCLES

ROOT = Path(__file__).resolve().parents[1]
MAX_LOSS_S = 0.25  # the bound: data lost on a SIGKILL
pytestmark = pytest.mark.slow


class Run:
    """`hman run … --record PATH --progress S` in its own session, stdout read by a thread."""

    def __init__(self, tmp: Path, pace: str, actions: str = "tap,indentation", *extra: str) -> None:
        self.path = tmp / "run.mcap"
        cmd = [
            sys.executable,
            "-c",
            "import sys; from realtime.cli import main; sys.exit(main())",
            "run",
            "--object",
            "sponge",
            "--actions",
            actions,
            "--pace",
            pace,
            "--record",
            str(self.path),
            "--progress",
            "0.01",
            "--config",
            str(relaxed_config(tmp / "cfg")),
            *extra,
        ]
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        self.p = subprocess.Popen(
            cmd,
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.out: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()
        self.last: tuple[float, float] | None = None  # (robot t, wall) of the last progress line

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.put(line)
        self.lines.put(None)

    def wait_for(self, t_min: float, grown_by: int, timeout: float = 60.0) -> None:
        """Until the run reports robot time ≥ ``t_min`` and the file grew ``grown_by`` bytes
        past its size at the first progress line (several flushed chunks)."""
        deadline = time.monotonic() + timeout
        base = None
        while True:
            left = deadline - time.monotonic()
            assert left > 0, f"run did not get there: {''.join(self.out)[-2000:]}"
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                continue
            assert line is not None, f"run ended early: {''.join(self.out)[-2000:]}{self.stderr()}"
            self.out.append(line)
            if not line.startswith("progress "):
                continue
            f = dict(kv.split("=") for kv in line.split()[1:])
            self.last = (float(f["t"]), float(f["wall"]))
            size = self.path.stat().st_size if self.path.exists() else 0
            base = size if base is None else base
            if self.last[0] >= t_min and size >= base + grown_by:
                return

    def stderr(self) -> str:
        return self.p.stderr.read() if self.p.stderr and self.p.poll() is not None else ""

    def finish(self, timeout: float = 60.0) -> tuple[int, str, str]:
        code = self.p.wait(timeout)
        while (line := self.lines.get(timeout=timeout)) is not None:
            self.out.append(line)
        return code, "".join(self.out), self.p.stderr.read() if self.p.stderr else ""


def _recover(src: Path, dst: Path, capsys: pytest.CaptureFixture[str]) -> str:
    assert main(["recover", str(src), "-o", str(dst)]) == 0
    return capsys.readouterr().out


@pytest.mark.parametrize(
    "pace, extra", [("realtime", ()), ("flat-out", ()), ("flat-out", ("--record-in-process",))]
)
def test_sigkill_mid_run_is_recovered_up_to_the_last_flush(
    tmp_path: Path, pace: str, extra: tuple[str, ...], capsys: pytest.CaptureFixture[str]
) -> None:
    """(With ``--record-in-process`` there is one process: the kill is the loop's and the writer's.)"""
    run = Run(tmp_path, pace, "tap,indentation", *extra)
    run.wait_for(t_min=0.6, grown_by=150_000)
    kill_wall = time.time()
    os.killpg(run.p.pid, signal.SIGKILL)  # the loop and the recorder process: nothing closes the file
    run.p.wait(30)
    assert run.last is not None
    t_reached = run.last[0]  # the run had got at least this far
    with pytest.raises(RecordingError, match=r"truncated or unfinished.*hman recover"):
        load(run.path)
    out = _recover(run.path, tmp_path / "recovered.mcap", capsys)
    assert "cut short" in out
    rec = load(tmp_path / "recovered.mcap")
    assert rec.status is not None and rec.status["status"] == "truncated"
    assert rec.trial["object"] == "sponge" and "config/hman.yaml" in rec.attachments
    counts = {t: rec.counts[t] for t in ("/hman/robot_state", "/hman/wrench", "/hman/dekf", "/hman/timing")}
    assert len(set(counts.values())) == 1, counts  # a cycle's messages are never split
    assert np.all(np.diff(rec["cycle"]) == 1)  # no hole up to the cut
    lost_wall = kill_wall - rec["wall"][-1]
    lost_robot = t_reached - rec["t"][-1]
    print(f"{pace}: lost {lost_wall * 1e3:.0f} ms of wall time, ≥ {lost_robot * 1e3:.0f} ms of robot time")
    assert lost_wall <= MAX_LOSS_S
    if pace == "realtime":  # robot time runs at wall-clock speed: the same bound holds for it
        assert lost_robot <= MAX_LOSS_S
    # what was recovered is still a faithful record of the loop: the estimator replays exactly
    res = replay(rec)
    assert res.incomplete == "" and res.exact, res.max_abs_diff


@pytest.mark.parametrize("how", ["SIGTERM", "Ctrl-C"])
def test_sigterm_and_ctrl_c_close_the_file_cleanly(tmp_path: Path, how: str) -> None:
    run = Run(tmp_path, "realtime")
    run.wait_for(t_min=0.3, grown_by=50_000)
    if how == "SIGTERM":
        os.kill(run.p.pid, signal.SIGTERM)  # what a service manager sends
    else:
        os.killpg(run.p.pid, signal.SIGINT)  # a terminal's Ctrl-C reaches the whole group
    code, out, err = run.finish()
    assert code == 1, out + err
    assert "Traceback" not in err, err
    reason = "interrupted (SIGTERM)" if how == "SIGTERM" else "interrupted (Ctrl-C)"
    assert f"trial aborted: {reason}" in out
    assert "dropped 0 cycles, 0 frames" in out
    rec = load(run.path)  # the indexed reader: a finished file
    assert rec.status is not None and rec.status["status"] == "aborted"
    assert rec.status["reason"] == reason
    c = rec.status["recorder"]
    assert c["cycles_received"] == c["cycles_sent"] == len(rec) and c["frames_missing"] == 0
    with pytest.raises(ProcessLookupError):
        os.killpg(run.p.pid, 0)  # the recorder process is gone too


def test_a_killed_loop_leaves_a_finished_file(tmp_path: Path) -> None:
    """SIGKILL of the loop's process only: the recorder sees the pipe close and finishes the file."""
    run = Run(tmp_path, "realtime")
    run.wait_for(t_min=0.3, grown_by=50_000)
    os.kill(run.p.pid, signal.SIGKILL)
    run.p.wait(30)
    deadline = time.monotonic() + 30
    while True:  # the recorder writes the summary and the closing magic, then exits
        with run.path.open("rb") as f:
            f.seek(-len(MAGIC), os.SEEK_END)
            if f.read() == MAGIC:
                break
        assert time.monotonic() < deadline, "the recorder did not finish the file"
    rec = load(run.path)
    assert rec.status is not None and rec.status["status"] == "aborted"
    assert "ended without closing the recording" in rec.status["reason"]
    # all the loop handed over is in: only the batch still in its buffer (≤ 10 cycles) is lost
    assert run.last is not None and rec["t"][-1] >= run.last[0] - BATCH_CYCLES * rec.period_s - 1e-9
    assert replay(rec).exact


def test_sigkill_after_the_tap_keeps_its_restitution(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """ψ is written the cycle it is measured (format 1 wrote it at the end: a SIGKILL lost it)."""
    run = Run(tmp_path, "flat-out")
    run.wait_for(t_min=7.0, grown_by=100_000)  # the tap's ψ is in at ≈ 4.7 s on the sponge
    os.killpg(run.p.pid, signal.SIGKILL)
    run.p.wait(30)
    _recover(run.path, tmp_path / "recovered.mcap", capsys)
    rec = load(tmp_path / "recovered.mcap")
    assert rec.status is not None and rec.status["status"] == "truncated"
    assert len(rec.taps) == 1 and rec.taps[0]["ok"] and rec.taps[0]["psi"] > 0
    assert rec.taps[0]["contact_time"] < rec["t"][-1]


def test_a_second_quick_ctrl_c_keeps_the_report_and_the_closing_status(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Ctrl-C, then another while the robot is shut down: the trial's report and a closing status
    with its timing and estimates (format 1 lost both). In-process, signals to this process."""
    import realtime.cli.run_cmd as run_cmd
    from recognition.recording import Recorder

    def first_ctrl_c(on_cycle, every_s):  # type: ignore[no-untyped-def]
        n = [0]

        def cycle(row):  # type: ignore[no-untyped-def]
            on_cycle(row)
            n[0] += 1
            if n[0] == 4750:  # after the tap's ψ (≈ 4.7 s), before the trial ends (≈ 4.85 s)
                os.kill(os.getpid(), signal.SIGINT)

        return cycle

    detach = Recorder.detach

    def second_ctrl_c(self):  # type: ignore[no-untyped-def]
        os.kill(os.getpid(), signal.SIGINT)  # during the shut-down and closing
        detach(self)

    monkeypatch.setattr(run_cmd, "with_progress", first_ctrl_c)
    monkeypatch.setattr(Recorder, "detach", second_ctrl_c)
    path = tmp_path / "run.mcap"
    argv = ["run", "--object", "sponge", "--actions", "tap", "--pace", "flat-out", "--progress", "1"]
    argv += ["--config", str(relaxed_config(tmp_path / "cfg")), "--record", str(path)]
    assert main(argv) == 1
    out, err = capsys.readouterr()
    assert "trial aborted: interrupted (Ctrl-C)" in out and "estimates" in out
    assert "already stopping" in err and "Traceback" not in err
    rec = load(path)
    assert rec.status is not None and rec.status["status"] == "aborted"
    assert rec.status["reason"] == "interrupted (Ctrl-C)"
    assert rec.status["timing"] is not None and rec.status["timing"]["cycles"] == len(rec) >= 4750
    assert rec.status["estimates"]["restitution"] == pytest.approx(rec.taps[0]["psi"])
