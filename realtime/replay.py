"""``hman replay``: run the estimator again on a recording's measurements.

The DEKF gets exactly what the loop fed it, through the loop's own
:class:`realtime.feed.EstimatorFeed`: every cycle a predict with the command that acted over the
period just ended, the position update when the recorded ``drives_fresh`` says the TPDOs arrived,
the force update when ``force_fresh`` says the sample arrived; between actions the re-base on the
surface (from the recorded context: surface x⊥, probe κ) and the μ̂ re-open. With the recorded
(effective) config this reproduces the recorded θ̂ and μ̂ bit for bit; with another config it
shows what that estimator would have made of the same trial (open loop: the commands stay the
recorded ones).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from hman_driver.config import HManConfig
from hman_driver.config.loader import load_dataclass
from recognition.recording import RESOLVED_CONFIG, Recording, RecordingError

from .actions import ActionError, Context
from .feed import EstimatorFeed
from .record import COLUMNS, INDEX, Series
from .trial import summarize

ESTIMATES = ("f0", "kappa", "d", "mu")
INPUTS = ("u_n", "u_t", "x_n", "x_t", "f_n", "drives_fresh", "force_fresh")


@dataclass
class ReplayResult:
    cycles: int
    steps: int  # DEKF position updates (cycles whose drive TPDOs arrived); every cycle predicts
    config_source: str
    recorded: dict[str, np.ndarray]
    replayed: dict[str, np.ndarray]
    max_abs_diff: dict[str, float]
    estimates_recorded: dict[str, float] = field(default_factory=dict)
    estimates_replayed: dict[str, float] = field(default_factory=dict)
    force_updates: int = 0  # cycles whose force sample arrived (θ updated if in contact)
    incomplete: str = ""  # why the replay cannot be exact (missing cycles …), "" if it can

    @property
    def exact(self) -> bool:
        return all(v == 0.0 for v in self.max_abs_diff.values())


def recorded_config(rec: Recording) -> HManConfig:
    """The effective config the trial ran with (attachment ``hman.resolved.json``)."""
    plain = rec.resolved_config
    if plain is None:
        raise RecordingError(rec.path, f"no {RESOLVED_CONFIG} attachment: give the config with --config")
    return load_dataclass(HManConfig, f"{rec.path}:{RESOLVED_CONFIG}", plain)


def _series(rec: Recording, n: int, overrides: dict[str, np.ndarray] | None = None) -> Series:
    data = np.full((n, len(COLUMNS)), np.nan)
    for name, i in INDEX.items():
        col = (overrides or {}).get(name)
        if col is None and name in rec:
            col = rec[name]
        if col is not None:
            data[:, i] = col[:n]
    return Series(data)


def _windows(rec: Recording) -> dict[str, tuple[float, float]]:
    """Action name → (t start, t end) from the action index column, as Trial records them."""
    seq, t, a = rec.sequence, rec["t"], rec["action"]
    out: dict[str, tuple[float, float]] = {}
    for i, name in enumerate(seq):
        sel = np.nonzero(a == i)[0]
        if sel.size:
            out[name] = (float(t[sel[0]]), float(t[sel[-1]]))
    return out


def _context_at(rec: Recording) -> list[tuple[int, float | None, float | None]]:
    """(cycle, surface_x, kappa_probe) changes, in order."""
    return [(int(m["cycle"]), m.get("surface_x"), m.get("kappa_probe")) for m in rec.context]


def _complete_rows(rec: Recording) -> tuple[int, str]:
    """How many leading rows have every replay input, the action and the recorded estimates to
    compare with (a recovered file's last batches may hold some topics' cycles and not others:
    NaN there), and a note if rows were cut. The estimates' topic is judged by its ``healthy``
    flag, never NaN where the topic has the cycle: a diverged κ̂ may be NaN and is compared."""
    names = (*INPUTS, "action", *(("healthy",) if "healthy" in rec else ()))
    needed = np.column_stack([rec[c] for c in names]) if len(rec) else np.zeros((0, 1))
    gaps = np.flatnonzero(np.isnan(needed).any(axis=1))
    if not gaps.size:
        return len(rec), ""
    n = int(gaps[0])
    return n, (
        f"{len(rec) - n} of {len(rec)} cycles from cycle {int(rec['cycle'][n])} on lack some topics "
        f"(the file was cut short there): replayed the first {n}"
    )


def replay(rec: Recording, cfg: HManConfig | None = None, config_source: str = "") -> ReplayResult:
    """Re-run the DEKF over ``rec`` with ``cfg`` (default: the recorded config)."""
    if cfg is None:
        cfg = recorded_config(rec)
        config_source = config_source or f"recorded ({RESOLVED_CONFIG})"
    missing = [c for c in (*INPUTS, *ESTIMATES, "action") if c not in rec]
    if missing:
        raise RecordingError(rec.path, f"recording lacks {', '.join(missing)}: cannot replay the estimator")
    n, incomplete = _complete_rows(rec)
    cols = {c: rec[c][:n] for c in INPUTS}
    cyc = rec["cycle"][:n]
    if n and np.any(np.diff(cyc) != 1):
        incomplete = "cycles are missing from the recording: the replay cannot follow the loop exactly"
    # What Trial.run does with the estimator, step for step: the same feed.
    feed = EstimatorFeed(cfg)
    threshold = cfg.actions.surface_search.force_threshold_n
    un, ut, xn, xt, fn = (cols[c].tolist() for c in ("u_n", "u_t", "x_n", "x_t", "f_n"))
    drives_fresh = (cols["drives_fresh"] == 1.0).tolist()
    force_fresh = (cols["force_fresh"] == 1.0).tolist()
    action = rec["action"][:n].tolist()
    cycles = cyc.tolist()
    seq = rec.sequence
    changes = _context_at(rec)
    ci = 0
    surface_x: float | None = None
    kappa_probe: float | None = None
    out = np.empty((n, 4))
    for k in range(n):
        # the context as the actions left it at the end of the previous cycle
        while ci < len(changes) and changes[ci][0] < cycles[k]:
            _, surface_x, kappa_probe = changes[ci]
            ci += 1
        if k and action[k] != action[k - 1]:  # the loop switched actions at the end of cycle k − 1
            ctx = Context(surface_x=surface_x, kappa_probe=kappa_probe, contact_force_n=threshold)
            prev, nxt = int(action[k - 1]), int(action[k])
            if 0 <= prev < len(seq):
                try:
                    feed.finished(seq[prev], ctx, 0.0)
                except ActionError:  # the loop would have stopped here: no surface known
                    incomplete = "the recording has no surface for the estimator's re-base"
            if 0 <= nxt < len(seq):
                feed.starting(seq[nxt], ctx, 0.0)
        feed.measure(xn[k], xt[k], fn[k], drives_fresh[k], force_fresh[k])
        feed.sent(un[k], ut[k])
        dekf = feed.dekf
        th = dekf.theta
        out[k] = (th[0], th[1], th[2], dekf.mu)
    steps = sum(drives_fresh)  # position updates (every cycle is a predict)
    force_updates = sum(force_fresh)
    replayed = {name: out[:, i] for i, name in enumerate(ESTIMATES)}
    recorded = {name: rec[name][:n] for name in ESTIMATES}
    diff = {}
    for name in ESTIMATES:
        d = np.abs(replayed[name] - recorded[name])
        both_nan = np.isnan(replayed[name]) & np.isnan(recorded[name])
        d[both_nan] = 0.0
        diff[name] = float(np.nanmax(np.where(np.isnan(d), math.inf, d))) if n else 0.0
    windows = _windows(rec) if n else {}
    r = rec.restitution
    rest = SimpleNamespace(psi=r.get("psi")) if r else None
    ns_rec = SimpleNamespace(series=_series(rec, n), action_windows=windows, restitution=rest)
    ns_rep = SimpleNamespace(series=_series(rec, n, replayed), action_windows=windows, restitution=rest)
    return ReplayResult(
        cycles=n,
        steps=steps,
        force_updates=force_updates,
        config_source=config_source,
        recorded=recorded,
        replayed=replayed,
        max_abs_diff=diff,
        estimates_recorded=summarize(ns_rec) if n else {},  # type: ignore[arg-type]
        estimates_replayed=summarize(ns_rep) if n else {},  # type: ignore[arg-type]
        incomplete=incomplete,
    )


def table(res: ReplayResult) -> list[str]:
    """Report lines."""
    lines = [
        f"replay: {res.cycles} cycles (DEKF predicts), {res.steps} position and {res.force_updates} force "
        f"updates, config {res.config_source}",
        f"{'':8s} {'max |Δ| over the trial':>24s} {'final recorded':>16s} {'final replayed':>16s}",
    ]
    for name in ESTIMATES:
        rec_last = res.recorded[name][-1] if res.cycles else math.nan
        rep_last = res.replayed[name][-1] if res.cycles else math.nan
        lines.append(f"{name:8s} {res.max_abs_diff[name]:24.6g} {rec_last:16.6g} {rep_last:16.6g}")
    keys = sorted(set(res.estimates_recorded) | set(res.estimates_replayed))
    if keys:
        lines.append(f"{'estimate':12s} {'recorded':>12s} {'replayed':>12s}")
        for k in keys:
            a = res.estimates_recorded.get(k, math.nan)
            b = res.estimates_replayed.get(k, math.nan)
            lines.append(f"{k:12s} {a:12.4f} {b:12.4f}")
    if res.incomplete:
        lines.append(f"note: {res.incomplete}")
    return lines
