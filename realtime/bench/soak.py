"""``hman bench soak``: recorded trials back to back on one built-in emulator, paced at the loop
rate, each with a random fault of :data:`sim_backend.faults.KINDS` (or none), for a duration.

Each trial is the fault matrix's (:mod:`realtime.fault_matrix`: ``hman run``'s own path, the
sponge 8 mm from home, surface search + 2 s indentation, recorder, supervisor, shutdown) with a
random kind, random arguments (:data:`DRAWS`) and a random injection time (:data:`WINDOWS`).
The supervisor must detect it and reach the safe state; the fault is then cleared
(:meth:`~sim_backend.faults.FaultInjector.clear`: the emulator healthy again, the finger put back
home) and the next trial's bring-up resets and re-enables the drives as it would on the robot
(fault reset, NMT start, enable). One trial in five has no fault and must complete.

Bounded: a trial gets :data:`TRIAL_BOUND_S` of wall time, then it is stopped as Ctrl-C stops it
(zero torque, shutdown, the recording closed) and is a failure row; one that still has not returned
:data:`GRACE_S` later ends the process. A trial starts only if it fits before the end, so the
soak ends by its duration plus at most ``TRIAL_BOUND_S + GRACE_S`` whatever happens.

At the end: per kind the matrix's numbers over every injection, the no-fault trials, the loop's
timing over every cycle of the soak (:class:`realtime.stats.CycleTimer`, as ``hman bench loop``
and every trial report it) and the process's resources before, after the first trial and at the
end, so that a leak shows.
"""

from __future__ import annotations

import dataclasses
import os
import random
import resource
import shutil
import signal
import statistics
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hman_driver.codecs.netft import STATUS_BITS

from .. import fault_matrix
from ..stats import CycleTimer, Quantiles
from ..supervisor import REACTIONS

DURATION_S = 600.0
#: wall s per trial: a healthy one takes ~5 s on an idle machine (4.2 s of robot time + set-up),
#: up to 19 s measured flat out at load 14 on 2 CPUs; the bound is for a hang, not for slowness
TRIAL_BOUND_S = 60.0
GRACE_S = 10.0  # after the stop at its bound, a trial that has not returned ends the process
NO_FAULT_PER_DECK = 4  # trials without a fault among each round of the 16 kinds (one in five)
MAX_FAILED_STARTS = 3  # trials in a row whose bring-up failed: the emulator did not come back, stop
FIRST_ESTIMATE_S = 6.0  # wall s a trial is expected to take before one has been measured
LAST_INJECTION_S = 3.5  # the trial ends at ~4.16 s of robot time; the slowest detection takes ~0.2 s

#: (earliest, latest) injection, s into the trial, where the kind must be detected by design; the
#: others use (0.1, LAST_INJECTION_S). Measured on the matrix's trial, flat out (lockstep: the same
#: cycles as paced):
WINDOWS: dict[str, tuple[float, float]] = {
    # A surface giving way is caught by the surface search's probe-depth limit ("action"), and in
    # the indentation's entry (1.70 to ~2.2 s) by its travel bound (actions.indentation.
    # max_entry_travel_m, "action": injected at 1.9, 2.0, 2.1 s, stopped 5.0 mm beyond the
    # surface; before that bound the finger crept on to the workspace limit, 25.8 s later). Later,
    # in the indentation proper, nothing is unsafe about a softer surface and nothing stops:
    # injected at 2.5, 3.0, 3.5 s the trial completed.
    "surface-gives-way": (0.1, 2.0),
    # ignore-torque: the whole trial (the default). The read-back of 0x6071 (hman_driver.readback)
    # finds it within a read-back or two wherever it comes; the torque-following check alone
    # needed the command to move safety.max_torque_error_nm away from the drive's last target
    # (injected at 3.0, 3.5 s never, the trial completed).
}

_CRITICAL_BITS = tuple(b for b, (_, critical) in STATUS_BITS.items() if critical)

#: argument name (sim_backend.faults.KINDS) → a random value within what must be detected
DRAWS: dict[str, Callable[[random.Random, Any], str]] = {
    "p": lambda r, cfg: f"{r.uniform(0.02, 1.0):.3f}",
    # frames in a burst: up to 3 frames of a dropped id set come per cycle (two sync TPDOs and an
    # event TPDO; the sensor's two reply halves), and more than max_missed_cycles cycles must go
    "burst": lambda r, cfg: str(r.randint(4 * (cfg.safety.max_missed_cycles + 1), 200)),
    # a shorter delay only makes the TPDOs late, not missing
    "cycles": lambda r, cfg: str(r.randint(cfg.safety.max_missed_cycles + 1, 50)),
    "bit": lambda r, cfg: str(r.choice(_CRITICAL_BITS)),  # non-critical bits stop nothing, by design
    "node": lambda r, cfg: str(r.choice([n.node_id for n in cfg.drives.nodes])),
    "code": lambda r, cfg: f"0x{r.randint(0x1000, 0xFFFF):04X}",
    "factor": lambda r, cfg: f"{r.uniform(0.0, 0.05):.4f}",
}


def draw_fault(kind: str, rng: random.Random, cfg: Any) -> tuple[str, float]:
    """A random ``--fault`` spec of ``kind`` (without ``@T``) and its injection time (s)."""
    from sim_backend.faults import KINDS

    args = ",".join(f"{a.name}={DRAWS[a.name](rng, cfg)}" for a in KINDS[kind].args)
    lo, hi = WINDOWS.get(kind, (0.1, LAST_INJECTION_S))
    return kind + (f":{args}" if args else ""), round(rng.uniform(lo, hi), 3)


def deck(rng: random.Random) -> Iterator[str | None]:
    """Fault kinds in shuffled rounds (each kind once, and :data:`NO_FAULT_PER_DECK` Nones)."""
    from sim_backend.faults import TRIAL_KINDS

    while True:
        cards: list[str | None] = [*TRIAL_KINDS, *([None] * NO_FAULT_PER_DECK)]
        rng.shuffle(cards)
        yield from cards


@dataclass
class SoakTrial:
    """One trial of the soak; ``failure`` says why it failed ("" if it did not)."""

    index: int
    fault: str  # the spec injected, "" for none
    kind: str
    at_s: float | None
    status: str  # the trial's: completed | aborted | error (it did not run to a result)
    reason: str
    condition: str = ""
    detected: bool | None = None
    detect_cycles: int | None = None
    safe_cycles: int | None = None
    reaction: str = ""
    samples_lost: int = 0
    exit_code: int | None = None
    cycles: int = 0
    wall_s: float = 0.0
    rss_mb: float = 0.0  # the process's after the trial: a trend over the trials is a leak
    failure: str = ""


def expected_exit(kind: str) -> int:
    """``hman run``'s exit code for a trial with ``kind`` (""): 1 for a stop, 0 when it completes."""
    from sim_backend.faults import KINDS

    if not kind:
        return 0
    return 1 if REACTIONS.get(KINDS[kind].condition) == "quick_stop" else 0


def judge(t: SoakTrial) -> str:
    """Why ``t`` failed ("" when it did what it must): the matrix's goal for a fault (detected,
    safe within its cycles, nothing lost), a trial without one completed, and the exit code."""
    if t.failure:
        return t.failure
    if t.kind:
        row = fault_matrix.Row(
            fault=t.fault,
            detected=bool(t.detected),
            detect_cycles=t.detect_cycles,
            safe_cycles=t.safe_cycles,
            reaction=t.reaction,
            condition=t.condition,
            final_state="",
            samples_lost=t.samples_lost,
            exit_code=t.exit_code if t.exit_code is not None else -1,
        )
        if not row.detected:
            return "not detected"
        if not fault_matrix.meets_goal(row) and not row.samples_lost:
            return f"safe {t.safe_cycles} cycles after detection, goal {fault_matrix.SAFE_WITHIN_CYCLES}"
    elif t.status != "completed":
        return f"a trial without a fault did not complete: {t.reason}"
    if t.samples_lost:
        return f"{t.samples_lost} recorded samples lost"
    if t.exit_code != expected_exit(t.kind):
        return f"exit code {t.exit_code}, expected {expected_exit(t.kind)}"
    return ""


# ------------------------------------------------------------------ resources
def resources() -> dict[str, float]:
    """This process's RSS (MB), open fds, OS threads, child processes and CPU time so far (s,
    this process and its waited-for children, the recorder processes). Linux /proc."""
    status = dict(
        line.split(":", 1) for line in Path("/proc/self/status").read_text().splitlines() if ":" in line
    )
    me = str(os.getpid())
    children = 0
    for pid in os.listdir("/proc"):
        if pid.isdigit():
            try:
                stat = Path(f"/proc/{pid}/stat").read_text()
            except OSError:  # gone meanwhile
                continue
            children += stat.rpartition(")")[2].split()[1] == me  # field 4: the parent's pid
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return {
        "rss_mb": int(status["VmRSS"].split()[0]) / 1024,
        "fds": len(os.listdir("/proc/self/fd")),
        "threads": int(status["Threads"]),
        "children": children,
        "cpu_s": own.ru_utime + own.ru_stime,
        "children_cpu_s": kids.ru_utime + kids.ru_stime,
    }


# ------------------------------------------------------------------ the bound
class Watchdog:
    """Stops a trial that overruns its bound the way Ctrl-C does (SIGINT to the main thread: the
    trial's orderly stop, the drives shut down, the recording closed); one that has not returned
    :data:`GRACE_S` later ends the process (``on_hang`` says so first)."""

    def __init__(self, on_hang: Callable[[], None]) -> None:
        self.on_hang = on_hang
        self.fired = False
        self._lock = threading.Lock()

    @contextmanager
    def bound(self, seconds: float) -> Iterator[None]:
        self.fired = False
        done = threading.Event()
        watcher = threading.Thread(
            target=self._watch, args=(seconds, done), name="soak-watchdog", daemon=True
        )
        watcher.start()
        try:
            yield
        finally:
            try:
                with self._lock:  # from here on the watcher no longer fires
                    done.set()
            finally:
                done.set()  # even if its SIGINT interrupted the lock: the watcher must not end the process
                watcher.join()

    def _watch(self, seconds: float, done: threading.Event) -> None:
        if done.wait(seconds):
            return
        with self._lock:
            if done.is_set():
                return
            self.fired = True
            signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)  # wakes a blocking call too
        if not done.wait(GRACE_S):
            self.on_hang()
            os._exit(1)


# ------------------------------------------------------------------ the soak
@dataclass
class Soak:
    duration_s: float
    seed: int
    pace: str
    out: str
    rate_hz: float
    trials: list[SoakTrial] = field(default_factory=list)
    lateness: list[np.ndarray] = field(default_factory=list)  # per trial, s
    compute: list[np.ndarray] = field(default_factory=list)
    skipped: int = 0
    resources: dict[str, dict[str, float]] = field(default_factory=dict)  # start, first, end
    wall_s: float = 0.0
    interrupted: bool = False  # the user's Ctrl-C ended it early
    gave_up: str = ""  # why it ended early otherwise (MAX_FAILED_STARTS trials did not run)

    @property
    def failures(self) -> list[SoakTrial]:
        return [t for t in self.trials if t.failure]


def run_soak(
    duration_s: float = DURATION_S,
    *,
    seed: int = 0,
    out: Path,
    config: str | None = None,
    pace: str = "realtime",
    say: Callable[[str], None] | None = None,
) -> Soak:
    """Trials back to back on one built-in emulator for ``duration_s`` of wall time; each
    recorded to ``out``; ``say``: one line per trial. A Ctrl-C ends the soak after the running trial's
    orderly stop (``interrupted``; that trial is not counted)."""
    from ..cli.common import target

    rng = random.Random(seed)
    base = fault_matrix.trial_args(None, out / "soak.mcap", config=config, seed=seed, pace=pace)
    cfg = fault_matrix.trial_config(base)
    soak = Soak(duration_s, seed, pace, str(out), cfg.loop.rate_hz)
    running: list[SoakTrial] = []

    def on_hang() -> None:
        t = running[-1]
        print(
            f"hman bench soak: trial {t.index} ({t.fault or 'no fault'}) did not stop {GRACE_S:g} s after "
            f"its {TRIAL_BOUND_S:g} s bound: ending the process (recordings in {out})",
            flush=True,
        )

    watchdog = Watchdog(on_hang)
    t_start = time.monotonic()
    end = t_start + duration_s
    soak.resources["start"] = resources()
    walls: list[float] = []
    cards = deck(rng)
    try:
        with target(base, cfg) as tgt:
            while time.monotonic() + (max(walls) if walls else FIRST_ESTIMATE_S) <= end:
                kind = next(cards)
                spec, at = draw_fault(kind, rng, cfg) if kind else (None, None)
                t = SoakTrial(len(soak.trials) + 1, spec or "", kind or "", at, "error", "")
                running.append(t)
                _trial(soak, t, tgt, cfg, config, watchdog)
                walls.append(t.wall_s)
                t.rss_mb = resources()["rss_mb"]
                if say is not None:
                    say(trial_line(t))
                if soak.interrupted:
                    break
                soak.trials.append(t)
                if len(soak.trials) == 1:
                    soak.resources["first"] = resources()
                last = soak.trials[-MAX_FAILED_STARTS:]
                if len(last) == MAX_FAILED_STARTS and all(x.status == "error" and x.failure for x in last):
                    soak.gave_up = f"{MAX_FAILED_STARTS} trials in a row did not run (the last: {t.reason})"
                    break
    except KeyboardInterrupt:  # the user's, outside a trial's own handling (between two, at the start)
        soak.interrupted = True
    soak.resources["end"] = resources()
    soak.wall_s = time.monotonic() - t_start
    return soak


def _trial(soak: Soak, t: SoakTrial, tgt: Any, cfg: Any, config: str | None, watchdog: Watchdog) -> None:
    """Run trial ``t`` on ``tgt``'s emulator within its bound, fill in what came of it, then clear
    the fault and put the finger back home."""
    from ..cli.run_cmd import run_trial

    path = Path(soak.out) / f"soak-{t.index:04d}-{t.kind or 'no-fault'}.mcap"
    args = fault_matrix.trial_args(
        t.fault or None, path, config=config, seed=soak.seed, at_s=t.at_s or 0.0, pace=soak.pace
    )
    t0 = time.monotonic()
    done = None
    try:
        with watchdog.bound(TRIAL_BOUND_S):
            done = run_trial(args, cfg, fault_matrix.ACTIONS, say=None, tgt=tgt)
    except KeyboardInterrupt:  # out of the set-up or the shutdown: the trial's handler was not there
        t.reason = "interrupted"
        soak.interrupted = not watchdog.fired
    except Exception as exc:  # a bring-up that fails after a fault is a failure row, not a crash
        t.reason = f"{type(exc).__name__}: {exc}"
        t.failure = f"did not run: {t.reason}"
    t.wall_s = time.monotonic() - t0
    if done is not None:
        _take(soak, t, done, cfg, path)
        if not watchdog.fired and done.result.reason.startswith("interrupted"):
            soak.interrupted = True  # the user's Ctrl-C: the trial stopped in order
    if watchdog.fired:
        t.failure = f"neither completed nor stopped within its {TRIAL_BOUND_S:g} s bound"
    emu = tgt.emulator
    if emu.faults is not None:  # the fault is over: the emulator healthy for the next trial
        emu.faults.clear()
    emu.plant.reset(t=emu.plant.t)  # the finger back home (on the robot: homing)
    t.failure = t.failure or judge(t)


def _take(soak: Soak, t: SoakTrial, done: Any, cfg: Any, path: Path) -> None:
    """What a trial that returned gave: its row (the matrix's measure / read-back), its timing."""
    result = done.result
    t.status, t.reason, t.exit_code, t.cycles = (
        result.status,
        result.reason,
        done.exit_code,
        len(result.series),
    )
    if t.kind:
        row, _, _ = fault_matrix.measure(t.fault, done, cfg, path)
        t.condition, t.detected, t.reaction = row.condition, row.detected, row.reaction
        t.detect_cycles, t.safe_cycles, t.samples_lost = row.detect_cycles, row.safe_cycles, row.samples_lost
    else:
        t.samples_lost, _ = fault_matrix.read_back(result, path)
        t.condition = done.fault
    s = result.series
    if len(s):
        # copies: a column is a view that would keep the trial's whole record alive (2 MB a trial)
        soak.lateness.append(np.array(s["lateness"], dtype=float))
        soak.compute.append(np.array(s["compute"], dtype=float))
    soak.skipped += result.timing.skipped


def trial_line(t: SoakTrial) -> str:
    what = f"{t.fault}@{t.at_s:g}" if t.kind else "no fault"
    if t.kind and t.detected:
        got = f"{t.condition} after {t.detect_cycles} cycles, safe in {'-' if t.safe_cycles is None else t.safe_cycles}"
    else:
        got = t.status + (f" ({t.condition})" if t.condition else "")
    return (
        f"trial {t.index:4d} {what:44s} {got}; exit {t.exit_code}, lost {t.samples_lost}, "
        f"{t.cycles} cycles, {t.wall_s:.1f} s, RSS {t.rss_mb:.0f} MB"
        + (f"  FAILED: {t.failure}" if t.failure else "")
    )


# ------------------------------------------------------------------ the summary
def summary(soak: Soak) -> dict:
    """One JSON-able object: per kind, the no-fault trials, the timing, the resources, the trials."""
    from sim_backend.faults import TRIAL_KINDS

    kinds = {}
    for kind in TRIAL_KINDS:
        ts = [t for t in soak.trials if t.kind == kind]
        det = [t.detect_cycles for t in ts if t.detected and t.detect_cycles is not None]
        safe = [t.safe_cycles for t in ts if t.safe_cycles is not None]
        kinds[kind] = {
            "injections": len(ts),
            "detected": sum(bool(t.detected) for t in ts),
            "detect_cycles_max": max(det) if det else None,
            "detect_cycles_median": statistics.median(det) if det else None,
            "safe_cycles_max": max(safe) if safe else None,
            "samples_lost": sum(t.samples_lost for t in ts),
            "wrong_exit_codes": sum(t.exit_code != expected_exit(kind) for t in ts),
            "failures": sum(bool(t.failure) for t in ts),
            "conditions": sorted({t.condition for t in ts if t.condition}),
        }
    clean = [t for t in soak.trials if not t.kind]
    period = 1.0 / soak.rate_hz
    lat = np.concatenate(soak.lateness) if soak.lateness else np.zeros(0)
    comp = np.concatenate(soak.compute) if soak.compute else np.zeros(0)
    timing = CycleTimer.of(period, lat, comp).summary(soak.skipped).as_dict()
    # start-to-start interval minus its deadlines' spacing, within each trial
    jitter = np.concatenate([np.diff(x) for x in soak.lateness]) if soak.lateness else np.zeros(0)
    timing["period_jitter_us"] = Quantiles.of_us(np.abs(jitter)).__dict__
    res = soak.resources
    return {
        "duration_s": soak.duration_s,
        "wall_s": soak.wall_s,
        "seed": soak.seed,
        "pace": soak.pace,
        "out": soak.out,
        "interrupted": soak.interrupted,
        "gave_up": soak.gave_up,
        "trials": len(soak.trials),
        "failures": len(soak.failures),
        "kinds": kinds,
        "no_fault": {
            "trials": len(clean),
            "completed": sum(t.status == "completed" for t in clean),
            "samples_lost": sum(t.samples_lost for t in clean),
            "wrong_exit_codes": sum(t.exit_code != 0 for t in clean),
            "failures": sum(bool(t.failure) for t in clean),
        },
        "timing": timing,
        "timing_kept_mb": (lat.nbytes + comp.nbytes) / 1e6,
        "resources": res,
        "rows": [dataclasses.asdict(t) for t in soak.trials],
    }


def _num(x: float | None, fmt: str = "d") -> str:
    return "-" if x is None else format(x, fmt)


def table(s: dict) -> str:
    """The summary for a terminal (``hman bench soak`` without ``--json``)."""
    head = (
        f"{'fault kind':20s} {'inject':>6s} {'detect':>6s} {'cycles max':>10s} {'median':>7s} "
        f"{'safe max':>8s} {'lost':>5s} {'wrong exit':>10s} {'failed':>6s}  conditions"
    )
    lines = [
        f"soak: {s['trials']} trials in {s['wall_s']:.1f} s of wall time ({s['duration_s']:g} s asked, "
        f"pace {s['pace']}, seed {s['seed']}): {s['failures']} failed"
        + (" — interrupted (Ctrl-C)" if s["interrupted"] else "")
        + (f" — stopped early: {s['gave_up']}" if s["gave_up"] else ""),
        head,
    ]
    for kind, k in s["kinds"].items():
        med = k["detect_cycles_median"]
        lines.append(
            f"{kind:20s} {k['injections']:6d} {k['detected']:6d} {_num(k['detect_cycles_max']):>10s} "
            f"{_num(med, 'g'):>7s} {_num(k['safe_cycles_max']):>8s} {k['samples_lost']:5d} "
            f"{k['wrong_exit_codes']:10d} {k['failures']:6d}  {', '.join(k['conditions'])}"
        )
    n = s["no_fault"]
    lines.append(
        f"no fault: {n['trials']} trials, {n['completed']} completed, {n['samples_lost']} samples lost, "
        f"{n['wrong_exit_codes']} wrong exit codes"
    )
    tm = s["timing"]
    lt, ct, jt = tm["lateness_us"], tm["compute_us"], tm["period_jitter_us"]
    lines += [
        f"loop over the soak: {tm['cycles']} cycles at {tm['rate_hz']:g} Hz; overruns {tm['overruns']}, "
        f">500 µs late {tm['late_500us']}, deadlines skipped {tm['skipped']}",
        f"{'':22s} {'median':>8s} {'p99':>8s} {'p99.9':>8s} {'max':>9s}",
        *(
            f"{name:22s} {q['median']:8.1f} {q['p99']:8.1f} {q['p999']:8.1f} {q['max']:9.0f}"
            for name, q in (("lateness (µs)", lt), ("period jitter (µs)", jt), ("compute (µs)", ct))
        ),
    ]
    r = s["resources"]
    a, f, e = r.get("start", {}), r.get("first", r.get("end", {})), r.get("end", {})
    if a and e:
        lines.append(
            f"resources start / after trial 1 / end: RSS {a['rss_mb']:.1f} / {f['rss_mb']:.1f} / {e['rss_mb']:.1f} MB "
            f"(timing kept: {s['timing_kept_mb']:.1f} MB), fds {a['fds']} / {f['fds']} / {e['fds']}, "
            f"threads {a['threads']} / {f['threads']} / {e['threads']}, child processes {a['children']} / "
            f"{f['children']} / {e['children']}"
        )
        lines.append(
            f"CPU: {e['cpu_s'] - a['cpu_s']:.1f} s this process, {e['children_cpu_s'] - a['children_cpu_s']:.1f} s "
            f"the recorder processes, for {s['wall_s']:.1f} s of wall time"
        )
    bad = [row for row in s["rows"] if row["failure"]]
    if bad:
        lines.append("failed trials:")
        lines += [f"  trial {row['index']} {row['fault'] or 'no fault'}: {row['failure']}" for row in bad]
    return "\n".join(lines)


@contextmanager
def out_dir(out: str | None, keep: bool) -> Iterator[Path]:
    """``--out`` (kept), or a temporary folder deleted afterwards unless ``keep``."""
    if out is not None:
        path = Path(out)
        path.mkdir(parents=True, exist_ok=True)
        yield path
        return
    path = Path(tempfile.mkdtemp(prefix="hman-soak-"))
    try:
        yield path
    finally:
        if not keep:
            shutil.rmtree(path, ignore_errors=True)
