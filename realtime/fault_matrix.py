"""The fault matrix (``hman bench faults``): every fault kind of :mod:`sim_backend.faults` injected
into a real trial (``hman run``'s own path: built-in emulator, recorder, supervisor, shutdown),
flat out, and what came of it.

Per row: detected (the supervisor named a condition), cycles from injection to detection, cycles
from detection to the safe state (every emulated drive out of OPERATION ENABLED, so no torque),
the reaction, the drives' final state, the recorded cycles missing from the MCAP file (the trial's
rows up to the stop must all be there) and ``hman run``'s exit code.

The emulated surface is 8 mm from home (not 30 mm) so the surface search takes ~0.8 s of robot
time; every fault is injected 1.0 s into the trial, in the indentation.
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hman_driver.config import HManConfig

from hman_driver.config.reactions import STOPPING

#: one spec per kind (sim_backend.faults.KINDS), each made to act at once where it has a rate
MATRIX_FAULTS: tuple[str, ...] = (
    "drop-tpdo:p=1,burst=1000",
    "drop-force:p=1,burst=1000",
    "delay-tpdo:cycles=20",
    "freeze-sensor",
    "saturate-sensor",
    "sensor-status:bit=1",
    "drive-heartbeat",
    "leave-operational",
    "drive-fault:code=0x2310",
    "drive-reboot",
    "garbage:p=1",
    "error-frame:p=1",
    "bus-off",
    "ignore-torque",
    "surface-gives-way:factor=0.01",
    "master-hang",
)
#: rows run with a reaction other than the default: spec → the safety.reactions it is run with
RETRACT_ROWS: dict[str, dict[str, str]] = {"surface-gives-way:factor=0.01": {"action": "retract"}}
INJECT_AT_S = 1.0
NEAR = {"plant": {"surface_distance_m": 0.008}}


@dataclass
class Row:
    fault: str
    detected: bool
    detect_cycles: int | None
    safe_cycles: int | None
    reaction: str  # the reaction used: quick_stop, retract, retract→quick_stop, warn, hold
    condition: str
    final_state: str
    samples_lost: int
    exit_code: int
    retract_cycles: int | None = None  # a retract: its cycles (safe_cycles then counts from its end)
    #: the heartbeat rows, in cycles of the emulator's time: the configured timeout, and from the
    #: last heartbeat heard to the reaction (the master's stop; the drives' consumer timeout)
    timeout_cycles: int | None = None
    waited_cycles: int | None = None
    note: str = ""


def run_row(
    spec: str, *, config: str | None = None, workdir: Path, seed: int = 0, reactions: dict[str, str] | None = None
) -> Row:
    """One fault through ``hman run``'s trial path; the recording goes to ``workdir``."""
    return run_fault(spec, config=config, workdir=workdir, seed=seed, reactions=reactions)[0]


ACTIONS = ["indentation"]  # each row's trial: the surface search, then a 2 s indentation


def trial_args(
    spec: str | None,
    path: Path,
    *,
    config: str | None = None,
    seed: int = 0,
    at_s: float = INJECT_AT_S,
    pace: str = "flat-out",
) -> argparse.Namespace:
    """``hman run``'s parsed options for one row's trial recorded to ``path``: ``spec`` injected
    ``at_s`` into the trial (None: no fault). ``hman bench soak`` runs the same trial paced."""
    from .cli import build_parser

    argv = ["run", "--object", "sponge", "--actions", ",".join(ACTIONS), "--indentation-s", "2"]
    argv += ["--pace", pace, "--record", str(path), "--force", "--seed", str(seed)]
    if spec is not None:
        argv += ["--fault", f"{spec}@{at_s}"]
    if config:
        argv += ["--config", config]
    return build_parser("run").parse_args(argv)


def trial_config(args: argparse.Namespace, reactions: dict[str, str] | None = None) -> HManConfig:
    """The config of a row's trial: ``--config`` with the surface :data:`NEAR` and
    ``reactions`` as ``safety.reactions``."""
    from .cli.common import load
    from .cli.run_cmd import overrides_from

    ov = overrides_from(args)
    ov.update(NEAR)
    if reactions:
        ov["safety"] = {"reactions": dict(reactions)}
    return load(args, ov)


def run_fault(
    spec: str,
    *,
    config: str | None = None,
    workdir: Path,
    seed: int = 0,
    reactions: dict[str, str] | None = None,
    at_s: float = INJECT_AT_S,
) -> tuple[Row, Any, Any]:
    """:func:`run_row` and what it looked at: the emulator (its drives after the shutdown; its
    injector's ``at_stop``, the robot when the trial returned) and the recording read back (None
    if it could not be read). ``reactions``: ``safety.reactions`` for this run; ``at_s``: when
    the fault comes (s into the trial)."""
    from .cli.run_cmd import run_trial

    name = spec.partition(":")[0].partition("@")[0]
    path = workdir / f"{name}{'-' + '-'.join(sorted(reactions.values())) if reactions else ''}.mcap"
    args = trial_args(spec, path, config=config, seed=seed, at_s=at_s)
    cfg = trial_config(args, reactions)
    done = run_trial(args, cfg, ACTIONS, say=None)
    return measure(spec, done, cfg, path, reactions)


def measure(
    spec: str, done: Any, cfg: HManConfig, path: Path, reactions: dict[str, str] | None = None
) -> tuple[Row, Any, Any]:
    """The row of a fault run (``done``: :class:`realtime.cli.run_cmd.TrialRun`, recorded to
    ``path``), the emulator and the recording read back (None if it could not be read)."""
    from .supervisor import REACTIONS

    name = spec.partition(":")[0].partition("@")[0]
    result, inj = done.result, done.injector
    fault = inj.faults[0]
    inject = fault.cycle
    period = cfg.period_s
    series_t = result.series["t"]
    t0 = float(series_t[0]) if len(series_t) else 0.0
    condition, detect, retract_cycles = done.fault, None, None
    if condition and done.reaction.startswith("retract"):  # the stop's cycle recorded the retract's first row
        t_stop = next(t for t, src, _ in result.events if src == "supervisor")
        detect = round((t_stop - t0) / period) + 1
        retract_cycles = len(result.series) - detect + 1
    elif condition:  # a quick stop: the cycle it happened in recorded no row
        detect = len(result.series) + 1
    else:  # a warning: the supervisor's event
        warn = [t for t, src, what in result.events if src == "supervisor" and what.startswith("warning")]
        if warn:
            condition = (
                next(w for _, s, w in result.events if s == "supervisor").split("(", 1)[1].split(")")[0]
            )
            detect = round((warn[0] - t0) / period) + 1
    detected = detect is not None and inject is not None and detect >= inject
    inj.note_safe()  # the shutdown's last frames
    inj.emulator.poll()  # time passes after the shutdown: the drives finish their quick stop
    safe = None
    reaction = done.reaction or REACTIONS.get(condition, "")
    if done.fault and inj.safe_cycle is not None and detect is not None:
        safe = max(0, inj.safe_cycle - detect - (retract_cycles or 0))
    lost, rec = read_back(result, path)
    drives = inj.emulator.drives
    final = ", ".join(f"{d.node_id}:{d.state.name}/{d.nmt_state}" for d in drives)
    timeout_cycles, waited, note = heartbeat_timing(name, cfg, inj, detect)
    if reactions:
        note = "; ".join(filter(None, [f"run with safety.reactions {dict(reactions)}", note]))
    row = Row(
        fault=spec,
        detected=detected,
        detect_cycles=None if not detected else detect - inject,
        safe_cycles=safe,
        reaction=reaction if detected else "",
        condition=condition,
        final_state=final,
        samples_lost=lost,
        exit_code=done.exit_code,
        retract_cycles=retract_cycles,
        timeout_cycles=timeout_cycles,
        waited_cycles=waited,
        note=note,
    )
    return row, inj.emulator, rec


def heartbeat_timing(kind: str, cfg: Any, inj: Any, detect: int | None) -> tuple[int | None, int | None, str]:
    """The heartbeat rows against their configured timeouts, in SYNCs of the emulator's time
    (a flat-out ``hman run`` puts both sides' heartbeats on it: ``Emulator.lockstep``):
    drive-heartbeat, the master's ``drives.heartbeat_timeout_s`` from the faulted drive's last
    heartbeat to the stop; master-hang, the drives' ``master_heartbeat_timeout_ms`` from the
    last master heartbeat they heard to their consumer timeout."""
    period, d = cfg.period_s, cfg.drives
    if kind == "drive-heartbeat" and detect is not None:
        node = inj.faults[0].args.get("node") or d.nodes[0].node_id
        last = inj.heartbeat_sent.get(node)
        if last is None:
            return None, None, "no heartbeat of the drive heard"
        timeout_s, key = d.heartbeat_timeout_s, "drives.heartbeat_timeout_s"
        waited = detect - last
    elif kind == "master-hang" and inj.last_master_hb is not None and inj.consumer_trip is not None:
        timeout_s, key = d.master_heartbeat_timeout_ms * 1e-3, "drives.master_heartbeat_timeout_ms"
        waited = inj.consumer_trip[1] - inj.last_master_hb[1]
    else:
        return None, None, ""
    n = round(timeout_s / period)
    note = (
        f"{key} {timeout_s * 1e3:g} ms = {n} cycles; {waited} cycles from the last heartbeat heard to "
        f"the {'stop' if kind == 'drive-heartbeat' else 'drives consumer timeout'}"
    )
    return n, waited, note


def read_back(result: Any, path: Path) -> tuple[int, Any]:
    """The trial's cycles (``result``: a TrialResult) missing from its recording at ``path``, and
    the recording read back (None if it cannot be read: everything is lost then)."""
    from recognition.recording import load as load_recording

    try:
        rec = load_recording(path)
    except Exception:  # a file that cannot be read lost everything
        rec = None
    recorded = 0 if rec is None else len(rec)
    return max(0, len(result.series) - recorded), rec


def run_matrix(specs: tuple[str, ...] = MATRIX_FAULTS, *, config: str | None = None) -> list[Row]:
    """Every spec with the default reactions, then :data:`RETRACT_ROWS` with theirs."""
    with tempfile.TemporaryDirectory(prefix="hman-faults-") as tmp:
        rows = [run_row(s, config=config, workdir=Path(tmp)) for s in specs]
        rows += [run_row(s, config=config, workdir=Path(tmp), reactions=r) for s, r in RETRACT_ROWS.items()]
        return rows


SAFE_WITHIN_CYCLES = 3  # the goal: a stopping reaction reaches the safe state this soon after detection


def meets_goal(r: Row) -> bool:
    """Detected, nothing lost, and (a stopping reaction) safe within :data:`SAFE_WITHIN_CYCLES`."""
    if not r.detected or r.samples_lost:
        return False
    if r.reaction.startswith("retract") and r.reaction != "retract":  # the retract itself failed
        return False
    stops = r.reaction in STOPPING
    return not stops or (r.safe_cycles is not None and r.safe_cycles <= SAFE_WITHIN_CYCLES)


def table(rows: list[Row]) -> str:
    """One line per row; ``safe`` counts from the detection (a retract: from its end, after
    ``retract`` cycles); the notes follow the table."""
    head = (
        f"{'fault':32s} {'detected':8s} {'detect':>6s} {'retract':>7s} {'safe':>4s} {'reaction':19s} "
        f"{'condition':16s} {'lost':>4s} {'exit':>4s}  final state"
    )
    lines = [head]
    notes = []
    for r in rows:
        d = "-" if r.detect_cycles is None else str(r.detect_cycles)
        s = "-" if r.safe_cycles is None else str(r.safe_cycles)
        rc = "-" if r.retract_cycles is None else str(r.retract_cycles)
        lines.append(
            f"{r.fault:32s} {r.detected!s:8s} {d:>6s} {rc:>7s} {s:>4s} {r.reaction:19s} {r.condition:16s} "
            f"{r.samples_lost:4d} {r.exit_code:4d}  {r.final_state}"
        )
        if r.note:
            notes.append(f"  {r.fault}: {r.note}")
    return "\n".join(lines + notes)


def as_json(rows: list[Row]) -> dict:
    return {"faults": [asdict(r) for r in rows]}
