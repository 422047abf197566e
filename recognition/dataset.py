"""A campaign folder → a table of trials (one row per completed trial), from the recordings alone.

Each :class:`Trial` row holds the object label, its group (hard/soft, from the ``objects.yaml``
the emulator attached to the recording; empty on the real robot), the trial index and the raw
series the feature sets need, cut into the actions and phases the recording's events name.
Files that are not completed trials (truncated, garbage, aborted) are skipped with a warning that
names the file: a data set never silently contains a failed trial.
"""

from __future__ import annotations

import functools
import json
import warnings
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from recognition.recording import Recording, RecordingError, load

# The loop columns recognition uses (docs/recording.md): forces, normal position, the DEKF's
# estimates and the running action.
SERIES: tuple[str, ...] = ("t", "cycle", "f_n", "f_t", "x_n", "v_t", "kappa", "d", "mu", "action")
OBJECTS_ATTACHMENT = "config/objects.yaml"


class DatasetWarning(UserWarning):
    """A recording left out of the data set (the message names the file and why)."""


@dataclass
class Trial:
    """One completed trial: labels, raw series and where its actions and phases are."""

    path: Path
    object: str
    group: str
    trial: int
    sequence: tuple[str, ...]
    series: dict[str, np.ndarray]
    period_s: float
    actions: dict[str, tuple[int, int]]  # action name → row range [start, stop)
    phases: dict[str, list[tuple[str, int]]]  # action name → [(phase, first row), …] in order
    psi: float  # the tap's ψ̂ (NaN if the tap gave none)
    estimates: dict[str, float] = field(default_factory=dict)  # the closing status's summary
    emulated: bool | None = None  # metadata hman.trial "emulated" (None: not said)

    def __len__(self) -> int:
        return int(self.series["t"].size)

    def rows(self, action: str, phase: str | None = None, settle_s: float = 0.0) -> slice:
        """Rows of ``action`` (or of one of its phases, up to the next phase or the action's
        end), optionally without the first ``settle_s`` seconds. Empty if absent."""
        if action not in self.actions:
            return slice(0, 0)
        a0, a1 = self.actions[action]
        if phase is not None:
            ph = self.phases.get(action, [])
            starts = [i for i, (name, _) in enumerate(ph) if name == phase]
            if not starts:
                return slice(0, 0)
            k = starts[0]
            a0 = ph[k][1]
            a1 = ph[k + 1][1] if k + 1 < len(ph) else a1
        a0 = min(a1, a0 + round(settle_s / self.period_s))
        return slice(a0, a1)

    def column(self, name: str, action: str, phase: str | None = None, settle_s: float = 0.0) -> np.ndarray:
        return self.series[name][self.rows(action, phase, settle_s)]


@dataclass
class Dataset:
    """The table: ``trials`` (one per completed recording) and what was ``skipped`` and why."""

    trials: list[Trial]
    skipped: list[tuple[Path, str]] = field(default_factory=list)

    @property
    def labels(self) -> np.ndarray:
        return np.array([t.object for t in self.trials])

    @property
    def objects(self) -> list[str]:
        """Object names, hard ones first (the paper's class order), then by name."""
        groups = {t.object: t.group for t in self.trials}
        order = {"hard": 0, "soft": 1}
        return sorted(groups, key=lambda o: (order.get(groups[o], 2), o))

    def group_of(self, obj: str) -> str:
        return next((t.group for t in self.trials if t.object == obj), "")

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for t in self.trials:
            out[t.object] = out.get(t.object, 0) + 1
        return out

    def table(self) -> list[dict[str, Any]]:
        """One plain row per trial: object, group, trial, file, cycles."""
        return [
            {"object": t.object, "group": t.group, "trial": t.trial, "path": str(t.path), "cycles": len(t)}
            for t in self.trials
        ]


def _groups(rec: Recording) -> dict[str, str]:
    data = rec.attachments.get(OBJECTS_ATTACHMENT)
    return dict(_groups_of(data)) if data else {}


@functools.lru_cache(maxsize=8)
def _groups_of(data: bytes) -> tuple[tuple[str, str], ...]:
    """Object → group of an objects.yaml (a campaign's trials share one: parsed once)."""
    return tuple(_parse_groups(data).items())


def _parse_groups(data: bytes) -> dict[str, str]:
    try:
        lib = yaml.safe_load(data) or {}
        objs = lib.get("objects", lib)
        return {name: str(o.get("group", "")) for name, o in objs.items() if isinstance(o, dict)}
    except (yaml.YAMLError, AttributeError):
        return {}


def _event_row(cycles: np.ndarray, cycle: int) -> int:
    return int(np.searchsorted(cycles, cycle))


def trial_from_recording(rec: Recording) -> Trial:
    """A :class:`Trial` row from a loaded recording; RecordingError if it is not a completed trial."""
    status = (rec.status or {}).get("status")
    if status != "completed":
        reason = (rec.status or {}).get("reason", "")
        raise RecordingError(
            rec.path, f"trial {status or 'without a closing status'}" + (f" ({reason})" if reason else "")
        )
    meta = rec.trial
    obj = meta.get("object", "")
    if not obj:
        raise RecordingError(rec.path, "no object name in the hman.trial metadata")
    seq = rec.sequence
    missing = [c for c in SERIES if c not in rec]
    if missing or len(rec) == 0:
        raise RecordingError(rec.path, f"no cycles or missing columns {missing}")
    series = {c: np.asarray(rec[c]) for c in SERIES}
    action = series["action"]
    actions: dict[str, tuple[int, int]] = {}
    for i, name in enumerate(seq):
        idx = np.flatnonzero(action == i)
        if idx.size:
            actions[name] = (int(idx[0]), int(idx[-1]) + 1)
    cycles = series["cycle"]
    phases: dict[str, list[tuple[str, int]]] = {}
    for e in rec.events:
        if e.get("source") == "action" and e.get("action") in actions and " " not in e.get("what", " "):
            # phase events are one word ("indent", "slide"); notes have spaces
            phases.setdefault(e["action"], []).append((e["what"], _event_row(cycles, int(e["cycle"]))))
    r = rec.restitution or {}
    psi = r.get("psi")
    est = (rec.status or {}).get("estimates") or {}
    if isinstance(est, str):  # the metadata mirror carries it as a JSON string
        est = json.loads(est)
    return Trial(
        path=rec.path,
        object=obj,
        group=_groups(rec).get(obj, ""),
        trial=int(meta.get("trial", "0") or 0),
        sequence=seq,
        series=series,
        period_s=rec.period_s,
        actions=actions,
        phases=phases,
        psi=float(psi) if psi is not None and r.get("ok", True) else float("nan"),
        estimates={k: float(v) for k, v in est.items() if isinstance(v, int | float)},
        emulated={"true": True, "false": False}.get(str(meta.get("emulated", "")).lower()),
    )


def load_trial(path: str | Path) -> Trial:
    """Load one recording as a :class:`Trial`; RecordingError (one line naming the file) if it
    is damaged, truncated or not a completed trial."""
    return trial_from_recording(load(path, columns=SERIES))


def recordings(folder: str | Path) -> list[Path]:
    """The ``.mcap`` files of a campaign folder (recursively, sorted; hidden folders skipped)."""
    root = Path(folder)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: not a folder")
    return sorted(
        p for p in root.rglob("*.mcap") if not any(part.startswith(".") for part in p.relative_to(root).parts)
    )


def _try(path: Path, fn: Callable[[Path], Any]) -> tuple[Path, Any, str]:
    try:
        return path, fn(path), ""
    except RecordingError as exc:
        return path, None, str(exc)


def map_recordings(
    paths: Sequence[Path], fn: Callable[[Path], Any], jobs: int = 1
) -> Iterable[tuple[Path, Any, str]]:
    """``(path, fn(path), "")`` or ``(path, None, error line)`` for each file, in order;
    ``jobs`` > 1 spreads the (slow: JSON decoding) loading over processes. ``fn`` must be a
    module-level function when ``jobs`` > 1."""
    if jobs <= 1 or len(paths) <= 1:
        for p in paths:
            yield _try(p, fn)
        return
    with ProcessPoolExecutor(min(jobs, len(paths)), mp_context=get_context("spawn")) as pool:
        yield from pool.map(_try, paths, [fn] * len(paths))


def load_campaign(folder: str | Path, *, jobs: int = 1, warn: Callable[[str], None] | None = None) -> Dataset:
    """Every completed trial under ``folder``; other files are skipped with a warning naming the
    file (``warn(line)``, default :func:`warnings.warn` with :class:`DatasetWarning`)."""
    warn = warn or (lambda line: warnings.warn(line, DatasetWarning, stacklevel=3))
    trials: list[Trial] = []
    skipped: list[tuple[Path, str]] = []
    for path, trial, err in map_recordings(recordings(folder), load_trial, jobs):
        if trial is None:
            skipped.append((path, err))
            warn(f"skipping {err}")
        else:
            trials.append(trial)
    return Dataset(trials, skipped)
