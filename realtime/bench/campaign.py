"""``hman bench campaign``: what one campaign trial costs, and where a cycle's time goes.

Three runs of the same trial (``hman campaign``'s own code path, :func:`campaign_cmd.run_one`
for the recorded one):

1. recorded, untouched: trial-seconds simulated per wall-second and per CPU-second (the loop's
   process plus the recorder process), MB per minute of robot time, and the time to decode the
   file for recognition;
2. not recorded, with stage timers: microseconds per cycle in each stage (emulator physics,
   emulated drives, emulated force sensor, emulator dispatch, bus/codecs on the master side,
   estimator, controller + actions, supervisor, the rest of the loop);
3. recorded, with stage timers: the recorder's loop-side share (``on_cycle`` + ``on_frame``).

The stage timers wrap each stage's entry points (class attributes, restored afterwards) with
``perf_counter``; nested stages are subtracted from their callers, so the stages add up to the
cycle. Each wrapped call costs about a microsecond more, which the "timer overhead" line
estimates. These are wall-clock splits: on a shared machine they include being preempted, which
is why the CPU-time totals are printed beside them.
"""

from __future__ import annotations

import contextlib
import math
import resource
import tempfile
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

#: (stage, "module:Class", methods): a stage's entry points; a missing class or method is
#: skipped (the emulated nodes are being rewritten), so the bench never breaks on a rename.
STAGES: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("emulator physics", "sim_backend.physics.plant:Plant", ("step",)),
    (
        "emulated drives",
        "sim_backend.nodes.drive:EmulatedDrive",
        ("handle_frame", "on_sync", "set_feedback", "poll"),
    ),
    ("emulated force sensor", "sim_backend.nodes.netft:EmulatedNetFt", ("on_frame",)),
    ("emulator dispatch", "sim_backend.emulator:Emulator", ("handle", "poll")),
    ("bus/codecs (master)", "hman_driver.robot:HMan", ("sync", "read", "write")),
    ("estimator", "estimation.dekf:DualEKF", ("step", "period", "predict", "update_position", "update_force")),
    ("estimator", "estimation.restitution:RestitutionEstimator", ("update",)),
    ("controller + actions", "realtime.controller:InteractionController", ("for_setpoint", "__call__")),
    ("supervisor", "realtime.supervisor:Supervisor", ("check",)),
    ("recorder (loop side)", "recognition.recording.recorder:Recorder", ("on_cycle", "on_frame")),
)
LOOP_REST = "loop (trial.py, pacing, timing)"


class StageTimer:
    """Exclusive wall time per stage, from wrappers around the stages' entry points."""

    def __init__(self, clock: Any = time.perf_counter) -> None:
        self._clock = clock
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._stack: list[float] = []  # time spent in nested stages of the running call

    def wrap(self, stage: str, fn: Any) -> Any:
        perf, stack, seconds, calls = self._clock, self._stack, self.seconds, self.calls

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = perf()
            stack.append(0.0)
            try:
                return fn(*args, **kwargs)
            finally:
                dt = perf() - t0
                seconds[stage] += dt - stack.pop()
                calls[stage] += 1
                if stack:
                    stack[-1] += dt

        return timed

    @contextlib.contextmanager
    def installed(self) -> Iterator[StageTimer]:
        """Wrap every stage's entry points for the duration of the block."""
        import importlib

        from ..actions.base import Action

        saved: list[tuple[type, str, Any]] = []
        targets: list[tuple[str, type, str]] = []
        for stage, where, methods in STAGES:
            mod, _, cls_name = where.partition(":")
            try:
                cls = getattr(importlib.import_module(mod), cls_name)
            except (ImportError, AttributeError):
                continue
            targets += [(stage, cls, m) for m in methods if m in vars(cls)]
        for cls in _subclasses(Action):
            if "step" in vars(cls):
                targets.append(("controller + actions", cls, "step"))
        try:
            for stage, cls, m in targets:
                saved.append((cls, m, vars(cls)[m]))
                setattr(cls, m, self.wrap(stage, vars(cls)[m]))
            yield self
        finally:
            for cls, m, fn in reversed(saved):
                setattr(cls, m, fn)

    def overhead_s(self, calls: int = 20_000) -> float:
        """One wrapped call's extra cost (seconds), measured on an empty function."""

        def empty() -> None:
            return None

        timed = StageTimer().wrap("x", empty)
        perf = time.perf_counter
        t0 = perf()
        for _ in range(calls):
            empty()
        bare = perf() - t0
        t0 = perf()
        for _ in range(calls):
            timed()
        return max(0.0, (perf() - t0 - bare) / calls)


def _subclasses(cls: type) -> list[type]:
    out = []
    for sub in cls.__subclasses__():
        out += [sub, *_subclasses(sub)]
    return out


def _cpu_s() -> tuple[float, float]:
    """(this process's CPU seconds, finished children's CPU seconds: the recorder processes)."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime


def _run(
    obj: str, trial: int, seed: int, path: Path | None, config: str | None, in_process: bool = False
) -> tuple[Any, float, float, float]:
    """One trial as ``hman campaign`` runs it; returns (TrialRun, wall s, own CPU s, recorder CPU s).
    ``in_process``: ``--record-in-process`` (the file written in this process, no recorder process)."""
    from ..campaign import TrialSpec
    from ..cli import campaign_cmd, run_cmd
    from ..cli.common import load

    spec = TrialSpec(obj, trial, seed, path or Path("unused.mcap"), config=config)
    argv = spec.run_argv()
    if path is None:
        i = argv.index("--record")
        argv[i : i + 2] = ["--no-record"]
    elif in_process:
        argv.append("--record-in-process")
    args = campaign_cmd.run_args(argv)
    cfg = load(args, run_cmd.overrides_from(args))
    cpu0, kids0 = _cpu_s()
    t0 = time.perf_counter()
    with campaign_cmd.argv_as(["hman", "run", *argv]):
        done = run_cmd.run_trial(args, cfg, run_cmd.parse_actions(args.actions), status=None, say=None)
    wall = time.perf_counter() - t0
    cpu1, kids1 = _cpu_s()
    return done, wall, cpu1 - cpu0, kids1 - kids0


def _cycles(done: Any) -> int:
    return len(done.result.series)


def bench(
    obj: str = "sponge", trial: int = 0, seed: int = 0, config: str | None = None, in_process: bool = False
) -> dict[str, Any]:
    """The three runs described in the module docstring, as one dict (``in_process``: the
    recorded runs write the file in the loop's process, ``hman run --record-in-process``)."""
    from recognition.recording import load as load_recording

    out: dict[str, Any] = {"object": obj, "trial": trial, "seed": seed, "in_process": in_process}
    with tempfile.TemporaryDirectory(prefix="hman-bench-campaign-") as tmp:
        path = Path(tmp) / f"{obj}-t{trial:02d}.mcap"
        done, wall, cpu, rec_cpu = _run(obj, trial, seed, path, config, in_process)
        robot_s = float(done.result.series["t"][-1]) if _cycles(done) else 0.0
        size = path.stat().st_size if path.exists() else 0
        t0 = time.perf_counter()
        c0 = time.process_time()
        load_recording(path)
        decode_wall, decode_cpu = time.perf_counter() - t0, time.process_time() - c0
    out["recorded"] = {
        "status": done.result.status,
        "cycles": _cycles(done),
        "robot_s": robot_s,
        "wall_s": wall,  # run_trial's whole trial: set-up, loop, shut-down, closing the file
        "cpu_s": cpu,
        "recorder_cpu_s": rec_cpu,
        "trial_s_per_wall_s": robot_s / wall if wall > 0 else 0.0,
        "trial_s_per_cpu_s": robot_s / (cpu + rec_cpu) if cpu + rec_cpu > 0 else 0.0,
        "bytes": size,
        "mb_per_min": size / 1e6 / (robot_s / 60.0) if robot_s > 0 else 0.0,
        "decode_wall_s": decode_wall,
        "decode_cpu_s": decode_cpu,
    }
    out["stages"] = _stage_run(obj, trial, seed, None, config)
    with tempfile.TemporaryDirectory(prefix="hman-bench-campaign-") as tmp:
        rec = _stage_run(obj, trial, seed, Path(tmp) / "staged.mcap", config, in_process)
    out["recorder_loop_side_us_per_cycle"] = rec["us_per_cycle"].get("recorder (loop side)", 0.0)
    out["recorded_cycle_us"] = rec["cycle_us"]
    out["recorded_cycle_cpu_us"] = rec["cycle_cpu_us"]
    out["timer_overhead_us_per_call"] = 1e6 * StageTimer().overhead_s()
    return out


def _stage_run(
    obj: str, trial: int, seed: int, path: Path | None, config: str | None, in_process: bool = False
) -> dict[str, Any]:
    """One trial with the stage timers in; µs per cycle per stage (the loop's rest included)."""
    from ..trial import Trial

    timer = StageTimer()
    loop: dict[str, float] = {}
    real_run = Trial.run

    def timed_run(self: Trial, *a: Any, **k: Any) -> Any:
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            return real_run(self, *a, **k)
        finally:
            loop["wall"], loop["cpu"] = time.perf_counter() - t0, time.process_time() - c0

    Trial.run = timed_run  # type: ignore[method-assign]
    try:
        with timer.installed():
            done, _, _, _ = _run(obj, trial, seed, path, config, in_process)
    finally:
        Trial.run = real_run  # type: ignore[method-assign]
    n = max(1, _cycles(done))
    # Set-up and shut-down also go through some of these entry points: count the loop's only.
    # They are a few hundred calls against ~10⁵ in the loop, so the bench does not separate them.
    us = {k: 1e6 * v / n for k, v in timer.seconds.items()}
    us[LOOP_REST] = max(0.0, 1e6 * loop["wall"] / n - sum(us.values()))
    return {
        "cycles": n,
        "cycle_us": 1e6 * loop["wall"] / n,
        "cycle_cpu_us": 1e6 * loop["cpu"] / n,
        "us_per_cycle": dict(sorted(us.items(), key=lambda kv: -kv[1])),
        "calls_per_cycle": {k: v / n for k, v in timer.calls.items()},
    }


def table(r: dict[str, Any]) -> str:
    rec, st = r["recorded"], r["stages"]
    inline = r.get("in_process", False)
    how = "recorded in the loop's process" if inline else "recorded by a recorder process"
    per_cycle = 1e6 / max(1, rec["cycles"])
    lines = [
        f"campaign trial: {r['object']} trial {r['trial']} seed {r['seed']}, {how}, {rec['status']}: "
        f"{rec['cycles']} cycles = {rec['robot_s']:.2f} s of robot time",
        f"  wall {rec['wall_s']:.2f} s → {rec['trial_s_per_wall_s']:.2f} trial-s per wall-s; CPU {rec['cpu_s']:.2f} s "
        f"(loop process) + {rec['recorder_cpu_s']:.2f} s (recorder process) → {rec['trial_s_per_cpu_s']:.2f} "
        "trial-s per CPU-s",
        f"  CPU per cycle: {rec['cpu_s'] * per_cycle:.1f} µs loop process + {rec['recorder_cpu_s'] * per_cycle:.1f} µs "
        "recorder process (set-up, shut-down and the file's closing included)",
        f"  recording {rec['bytes'] / 1e6:.2f} MB = {rec['mb_per_min']:.1f} MB per minute of robot time; decode "
        f"{rec['decode_wall_s']:.2f} s wall, {rec['decode_cpu_s']:.2f} s CPU",
        f"per-cycle cost by stage (not recorded; wall µs per cycle, timers in; cycle {st['cycle_us']:.1f} µs wall, "
        f"{st['cycle_cpu_us']:.1f} µs CPU):",
    ]
    total = sum(st["us_per_cycle"].values()) or 1.0
    # Preemption by other processes lands in whichever stage runs: scale the wall split by the
    # loop's CPU/wall ratio for a CPU estimate (assumes the preemption is spread evenly).
    cpu_scale = st["cycle_cpu_us"] / st["cycle_us"] if st["cycle_us"] > 0 else 1.0
    lines.append(f"  {'stage':34s} {'wall':>7s}     {'≈CPU':>7s}     share")
    for k, v in st["us_per_cycle"].items():
        calls = st["calls_per_cycle"].get(k)
        tail = f"  ({calls:.1f} calls)" if calls is not None else ""
        lines.append(f"  {k:34s} {v:7.1f} µs  {v * cpu_scale:7.1f} µs  {100 * v / total:5.1f} %{tail}")
    lines.append(
        f"  recorder (loop side), recorded run  {r['recorder_loop_side_us_per_cycle']:7.1f} µs "
        f"(recorded cycle {r['recorded_cycle_us']:.1f} µs wall, {r.get('recorded_cycle_cpu_us', math.nan):.1f} µs "
        "CPU of the loop's process)"
    )
    lines.append(
        f"  timer overhead ≈ {r['timer_overhead_us_per_call']:.2f} µs per wrapped call (included in the stages); "
        "wall-clock on a possibly shared machine: compare the CPU figures"
    )
    return "\n".join(lines)
