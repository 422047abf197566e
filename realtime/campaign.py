"""A recording campaign: N flat-out trials per object on the emulator, one MCAP file per trial.

The data set for object recognition (docs/recognition.md). Trial ``k`` of an object is the
emulator's ``trial = k`` (the object's trial-to-trial variation) with a seed derived from the
campaign seed and the object's name, so a campaign is reproducible file for file and every object
gets its own random streams. Files are ``OUT/<object>/<object>-tNN.mcap``.

This module plans, resumes and schedules; it does not start the emulator. Running one trial is
the caller's ``runner`` (the CLI passes ``hman run``'s own code path), a picklable module-level
function ``runner(spec) -> TrialOutcome`` so worker processes can call it.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import queue
import signal
import time
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from recognition.recording import (
    META_STATUS,
    META_TRIAL,
    RESOLVED_CONFIG,
    RecordingError,
    check_file,
    open_indexed,
)

DEFAULT_ACTIONS = ("tap", "indentation", "sliding")
STOP_GRACE_S = 120.0  # how long a stopped campaign waits for running trials to close their files


@dataclass(frozen=True)
class TrialSpec:
    """One trial of the campaign and the ``hman run`` arguments that reproduce it."""

    object: str
    trial: int
    seed: int
    path: Path
    actions: tuple[str, ...] = DEFAULT_ACTIONS
    indentation_s: float | None = None
    sliding_s: float | None = None
    config: str | None = None

    def run_argv(self) -> list[str]:
        """``hman run`` arguments for this trial (flat out on the built-in emulator)."""
        argv = ["--object", self.object, "--trial", str(self.trial), "--seed", str(self.seed)]
        argv += ["--actions", ",".join(self.actions), "--pace", "flat-out", "--record", str(self.path)]
        argv.append("--force")  # the campaign re-records a trial it found unfinished
        if self.indentation_s is not None:
            argv += ["--indentation-s", repr(self.indentation_s)]
        if self.sliding_s is not None:
            argv += ["--sliding-s", repr(self.sliding_s)]
        if self.config is not None:
            argv += ["--config", self.config]
        return argv


@dataclass
class TrialOutcome:
    """How a trial ended: ``completed``, ``skipped`` (already recorded), ``aborted`` or ``failed``."""

    spec: TrialSpec
    status: str
    reason: str = ""
    wall_s: float = 0.0
    robot_s: float = 0.0
    estimates: dict[str, float] = field(default_factory=dict)
    recording: str = ""  # the recorder's one-line report
    #: the last recorded cycle's x⊥, x∥ (m, from home) and f⊥ (N): where the trial left the finger
    end_pose: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status in ("completed", "skipped")

    @property
    def interrupted(self) -> bool:
        return self.reason.startswith("interrupted")

    def line(self, done: int = 0, total: int = 0) -> str:
        """The progress line: object, trial, wall time, estimates, status."""
        head = f"[{done:>{len(str(total))}d}/{total}] " if total else ""
        e = self.estimates
        est = "  ".join(
            f"{sym}={e[k]:.4g}"
            for k, sym in (("restitution", "ψ"), ("stiffness", "κ"), ("viscosity", "d"), ("friction", "μ"))
            if k in e and np.isfinite(e[k])
        )
        tail = f": {self.reason}" if self.reason and self.status != "skipped" else ""
        return (
            f"{head}{self.spec.object:<32s} t{self.spec.trial:02d}  {self.wall_s:6.1f} s  "
            f"{est:<52s} {self.status}{tail}"
        )


@dataclass
class CampaignSummary:
    outcomes: list[TrialOutcome]
    wall_s: float
    planned: int
    interrupted: bool = False

    def count(self, status: str) -> int:
        return sum(o.status == status for o in self.outcomes)

    @property
    def failed(self) -> list[TrialOutcome]:
        return [o for o in self.outcomes if not o.ok]

    def lines(self) -> list[str]:
        ran = [o for o in self.outcomes if o.status != "skipped"]
        per = np.mean([o.wall_s for o in ran]) if ran else float("nan")
        robot = sum(o.robot_s for o in ran)
        out = [
            f"campaign: {self.planned} trials planned; {self.count('completed')} recorded, "
            f"{self.count('skipped')} already there, {self.count('aborted')} aborted, "
            f"{self.count('failed')} failed"
            + (f", {self.planned - len(self.outcomes)} not run (stopped)" if self.interrupted else ""),
            f"wall time {self.wall_s:.1f} s; {per:.1f} s per trial (one worker) for "
            f"{robot:.1f} s of robot time",
        ]
        for o in self.failed:
            out.append(f"  not in the data set: {o.spec.path} ({o.status}: {o.reason})")
        return out


def trial_seed(base_seed: int, obj: str) -> int:
    """The emulator seed of an object's trials: from the campaign seed and the object's name
    (crc32, stable across runs and Python versions). The trial index goes in as the emulator's
    ``trial``, so ``SeedSequence([seed, trial])`` differs for every (object, trial)."""
    return int(np.random.SeedSequence([base_seed, zlib.crc32(obj.encode())]).generate_state(1)[0])


def trial_path(out: str | Path, obj: str, trial: int) -> Path:
    return Path(out) / obj / f"{obj}-t{trial:02d}.mcap"


def plan(
    out: str | Path,
    objects: Sequence[str],
    trials: int,
    *,
    seed: int = 0,
    actions: Sequence[str] = DEFAULT_ACTIONS,
    indentation_s: float | None = None,
    sliding_s: float | None = None,
    config: str | None = None,
) -> list[TrialSpec]:
    """Every (object, trial) of the campaign, trial-major so an interrupted campaign has every
    object about equally far."""
    return [
        TrialSpec(
            obj,
            k,
            trial_seed(seed, obj),
            trial_path(out, obj, k),
            tuple(actions),
            indentation_s,
            sliding_s,
            config,
        )
        for k in range(trials)
        for obj in objects
    ]


def recorded_status(path: str | Path) -> str | None:
    """The closing status of a recording (``completed``, ``aborted``, …), read from its summary
    and ``hman.status`` metadata only (no data); None if it is missing, unfinished or damaged."""
    try:
        check_file(path)
        with Path(path).open("rb") as f:
            reader, _ = open_indexed(path, f)
            for m in reader.iter_metadata():
                if m.name == META_STATUS:
                    return str(m.metadata.get("status", "")) or None
    except (RecordingError, OSError, ValueError):
        return None
    return None


class CampaignMismatch(ValueError):
    """Recorded trials of the output folder were made with other settings; ``str()`` is one line."""


def recorded_settings(path: str | Path) -> dict[str, str]:
    """What a finished recording ran with: seed and actions (``hman.trial``), indentation and
    sliding durations (its effective config), as strings; {} where it does not say."""
    with Path(path).open("rb") as f:
        reader, _ = open_indexed(path, f)
        trial = next((dict(m.metadata) for m in reader.iter_metadata() if m.name == META_TRIAL), {})
        plain = next((json.loads(a.data) for a in reader.iter_attachments() if a.name == RESOLVED_CONFIG), {})
    out = {k: trial[k] for k in ("seed", "actions") if k in trial}
    actions = plain.get("actions", {})
    for key, name in (("indentation_s", "indentation"), ("sliding_s", "sliding")):
        d = actions.get(name, {}).get("duration_s")
        if d is not None:
            out[key] = repr(float(d))
    return out


def settings_mismatch(spec: TrialSpec, path: Path, durations: Mapping[str, float]) -> str:
    """"" if the recording at ``path`` was made as ``spec`` asks (``durations``: the effective
    indentation_s and sliding_s), else what differs."""
    want = {"seed": str(spec.seed), "actions": ",".join(spec.actions)}
    want |= {k: repr(float(v)) for k, v in durations.items()}
    got = recorded_settings(path)
    diff = [f"{k} {got[k]} (this campaign: {v})" for k, v in want.items() if k in got and got[k] != v]
    return ", ".join(diff)
#: A pluggable executor: ``schedule(todo, runner, report)`` runs ``runner`` on every spec of
#: ``todo`` somewhere, calls ``report(outcome)`` as each finishes (in this process) and returns
#: True if Ctrl-C stopped it. The local pool is the default; ``realtime.cluster`` has Dask's.
Scheduler = Callable[
    [Sequence[TrialSpec], Callable[[TrialSpec], TrialOutcome], Callable[[TrialOutcome], None]], bool
]


def _ignore_sigint() -> None:
    # Ctrl-C reaches the whole process group: the parent decides and stops workers with SIGTERM,
    # which `hman run`'s code path turns into a clean abort that closes the recording.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _worker(runner: Callable[[TrialSpec], TrialOutcome], tasks: mp.Queue, results: mp.Queue, stop) -> None:  # type: ignore[no-untyped-def]
    _ignore_sigint()
    while not stop.is_set():
        try:
            spec = tasks.get(timeout=0.2)
        except queue.Empty:
            continue
        if spec is None:
            return
        try:
            outcome = runner(spec)
        except BaseException as exc:  # a worker reports, it never dies with a trial
            outcome = TrialOutcome(spec, "failed", f"{type(exc).__name__}: {exc}")
        results.put(outcome)


def run_campaign(
    specs: Sequence[TrialSpec],
    runner: Callable[[TrialSpec], TrialOutcome],
    *,
    jobs: int = 1,
    resume: bool = True,
    on_outcome: Callable[[TrialOutcome, int, int], None] | None = None,
    durations: Mapping[str, float] | None = None,
    scheduler: Scheduler | None = None,
) -> CampaignSummary:
    """Run ``specs`` with ``runner`` in ``jobs`` worker processes (1: in this process), or with
    ``scheduler`` (e.g. :func:`realtime.cluster.dask_scheduler`; ``jobs`` is then unused).

    Resumable: a trial whose file exists and closed as completed is skipped; if it was recorded
    with another seed, actions or (``durations``: the effective ``indentation_s``/``sliding_s``)
    durations, :class:`CampaignMismatch` is raised before anything runs (``resume=False``
    re-records every trial). ``on_outcome(o,
    done, total)`` is called as each trial finishes (in completion order). Ctrl-C stops the
    campaign: running trials abort and close their files (resume re-runs them)."""
    t0 = time.perf_counter()
    outcomes: list[TrialOutcome] = []
    total = len(specs)

    def report(o: TrialOutcome) -> None:
        outcomes.append(o)
        if on_outcome is not None:
            on_outcome(o, len(outcomes), total)

    todo: list[TrialSpec] = []
    done: list[TrialSpec] = []
    for spec in specs:
        if resume and recorded_status(spec.path) == "completed":
            why = settings_mismatch(spec, spec.path, durations or {})
            if why:
                raise CampaignMismatch(
                    f"{spec.path} was recorded with {why}; resume with the same options, give another "
                    "--out, or --no-resume to re-record every trial"
                )
            done.append(spec)
        else:
            todo.append(spec)
    for spec in done:
        report(TrialOutcome(spec, "skipped", "already recorded"))
    interrupted = False
    if scheduler is not None:
        interrupted = scheduler(todo, runner, report) if todo else False
    elif jobs <= 1 or len(todo) <= 1:
        for spec in todo:
            try:
                o = runner(spec)
            except KeyboardInterrupt:
                o = TrialOutcome(spec, "aborted", "interrupted (Ctrl-C)")
            report(o)
            if o.interrupted:
                interrupted = True
                break
    else:
        interrupted = _run_parallel(todo, runner, jobs, report)
    return CampaignSummary(outcomes, time.perf_counter() - t0, total, interrupted)


def _run_parallel(
    todo: Iterable[TrialSpec],
    runner: Callable[[TrialSpec], TrialOutcome],
    jobs: int,
    report: Callable[[TrialOutcome], None],
) -> bool:
    """Worker processes fed from a queue (spawned: a clean interpreter, no forked loop state).
    Returns True if Ctrl-C stopped the campaign."""
    ctx = mp.get_context("spawn")
    tasks: mp.Queue = ctx.Queue()
    results: mp.Queue = ctx.Queue()
    stop = ctx.Event()
    todo = list(todo)
    n = min(jobs, len(todo))
    for spec in todo:
        tasks.put(spec)
    for _ in range(n):
        tasks.put(None)
    workers = [
        ctx.Process(target=_worker, args=(runner, tasks, results, stop), daemon=False) for _ in range(n)
    ]
    for w in workers:
        w.start()
    pending = len(todo)
    interrupted = False
    deadline = None
    try:
        while pending:
            try:
                try:
                    o = results.get(timeout=0.5)
                except queue.Empty:
                    if not any(w.is_alive() for w in workers):
                        break  # every worker is gone (stopped, or killed from outside)
                    if deadline is not None and time.monotonic() > deadline:
                        break
                    continue
                pending -= 1
                report(o)
            except KeyboardInterrupt:
                if interrupted:
                    raise  # a second Ctrl-C: stop waiting
                interrupted = True
                stop.set()  # no worker takes a new trial
                for w in workers:  # a running trial aborts cleanly and closes its file
                    if w.pid is not None and w.is_alive():
                        with contextlib.suppress(ProcessLookupError):
                            os.kill(w.pid, signal.SIGTERM)
                deadline = time.monotonic() + STOP_GRACE_S
    finally:
        stop.set()
        for w in workers:
            w.join(timeout=5.0)
            if w.is_alive():
                w.terminate()
                w.join(timeout=5.0)
    return interrupted
