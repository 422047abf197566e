"""Recognition report for a campaign folder: the feature table, NB + GMM per feature set, the MP
subsets, beside the paper's numbers; text, JSON and plots (``hman recognise``).

The feature table is cached in ``DIR/.recognition-cache.json`` (per file: size, mtime, the
features), since decoding a recording's JSON messages costs seconds; the cache is keyed on the
source of the feature code, so changing a feature recomputes it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import unicodedata
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import classify, dataset, features
from .features import FEATURE_SETS, MP_NAMES, MP_SYMBOLS

CACHE_NAME = ".recognition-cache.json"
SET_ORDER = ("MP", "SF", "CSSF", "EMP1", "EMP2")
# The paper's §V (Fig. 6): NB accuracy mean ± std [%], GMM NMI mean ± std (None: not given).
PAPER: dict[str, tuple[float, float, float | None, float | None]] = {
    "MP": (98.18, 0.424, 0.851, 0.03),
    "SF": (89.7, 3.20, 0.863, 0.016),
    "CSSF": (92.2, 0.60, 0.856, 0.018),
    "EMP1": (77.5, 5.07, None, None),
    "EMP2": (82.9, 0.91, None, None),
}
# The text's subset results (§V-A): μ̂ alone and ψ̂ alone "lower than 50 %", κ̂+d̂ 74.45 %.
PAPER_SUBSETS: dict[tuple[str, ...], str] = {
    ("mu",): "< 50",
    ("psi",): "< 50",
    ("kappa", "d"): "74.45",
    ("psi", "kappa", "d", "mu"): "98.18",
}
MP_TEX = {"psi": r"\hat\psi", "kappa": r"\hat\kappa", "d": r"\hat d", "mu": r"\hat\mu"}
PAPER_CSSF = ("tap_peak", "mean_ft_sliding", "std_fmag_pressing", "mean_fn_pressing")


# --------------------------------------------------------------------------- the feature table
@dataclass
class FeatureTable:
    """One row per completed trial: labels and every feature of :data:`features.ALL_NAMES`."""

    objects: list[str]
    groups: list[str]
    trials: list[int]
    paths: list[str]
    X: np.ndarray
    names: tuple[str, ...] = features.ALL_NAMES
    skipped: list[tuple[str, str]] = field(default_factory=list)
    emulated: list[bool | None] = field(default_factory=list)  # per row: recorded on the emulator?

    @property
    def y(self) -> np.ndarray:
        return np.array(self.objects)

    @property
    def classes(self) -> list[str]:
        """Object names, hard first (the paper's classes 1–10), then soft, then by name."""
        group = dict(zip(self.objects, self.groups, strict=True))
        order = {"hard": 0, "soft": 1}
        return sorted(group, key=lambda o: (order.get(group[o], 2), o))

    def columns(self, names: Sequence[str]) -> np.ndarray:
        idx = [self.names.index(n) for n in names]
        return self.X[:, idx]


def _code_version() -> str:
    h = hashlib.sha1()
    for mod in (features, dataset):
        h.update(Path(mod.__file__).read_bytes())
    return h.hexdigest()[:16]


def trial_row(path: Path) -> dict[str, Any]:
    """Labels and features of one recording (module level: worker processes call it)."""
    tr = dataset.load_trial(path)
    return {
        "object": tr.object,
        "group": tr.group,
        "trial": tr.trial,
        "emulated": tr.emulated,
        "features": features.extract(tr),
    }


def _json_safe(row: dict[str, Any]) -> dict[str, Any]:
    out = dict(row)
    out["features"] = {k: (v if math.isfinite(v) else None) for k, v in row["features"].items()}
    return out


def _valid_entry(e: Any) -> bool:
    """One file's cache entry as :func:`build_table` writes it (size, mtime, then a row or an error)."""
    if not isinstance(e, dict) or not all(isinstance(e.get(k), int) for k in ("size", "mtime_ns")):
        return False
    if "error" in e:
        return isinstance(e["error"], str)
    r = e.get("row")
    return (
        isinstance(r, dict)
        and isinstance(r.get("object"), str)
        and isinstance(r.get("group"), str)
        and isinstance(r.get("trial"), int)
        and isinstance(r.get("features"), dict)
        and all(
            v is None or (isinstance(v, int | float) and not isinstance(v, bool))
            for v in r["features"].values()
        )
    )


def read_cache(path: Path, version: str, warn: Callable[[str], None]) -> dict[str, Any]:
    """The cached entries of ``path`` for this code ``version``; a file that is not JSON, or JSON
    of another shape, is ignored with a warning (its recordings are decoded again)."""
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        warn(f"ignoring the feature cache {path}: {exc}")
        return {}
    if not isinstance(data, dict) or not isinstance(data.get("files", {}), dict):
        warn(f"ignoring the feature cache {path}: expected {{'version': …, 'files': {{…}}}}")
        return {}
    if data.get("version") != version:
        return {}
    files = data.get("files", {})
    good = {k: e for k, e in files.items() if _valid_entry(e)}
    if len(good) < len(files):
        warn(f"ignoring {len(files) - len(good)} malformed entries of the feature cache {path}")
    return good


def build_table(
    folder: str | Path,
    *,
    jobs: int = 1,
    cache: bool = True,
    warn: Callable[[str], None] | None = None,
    progress: Callable[[int, int, int], None] | None = None,
) -> FeatureTable:
    """The feature table of every recording under ``folder``; bad or unfinished files are left
    out with ``warn("skipping <file>: <why>")``. ``progress(decoded, to_decode, from_cache)`` is
    called before the first file is decoded and after each one (decoding is ~2 s a file)."""
    root = Path(folder)
    warn = warn or (lambda line: None)
    paths = dataset.recordings(root)
    version = _code_version()
    cache_path = root / CACHE_NAME
    cached = read_cache(cache_path, version, warn) if cache else {}
    entries: dict[str, Any] = {}
    todo: list[Path] = []
    for p in paths:
        rel = p.relative_to(root).as_posix()
        st = p.stat()
        c = cached.get(rel)
        if c is not None and c.get("size") == st.st_size and c.get("mtime_ns") == st.st_mtime_ns:
            entries[rel] = c
        else:
            todo.append(p)
    from_cache = len(entries)
    if progress is not None:
        progress(0, len(todo), from_cache)
    for done, (p, row, err) in enumerate(dataset.map_recordings(todo, trial_row, jobs), 1):
        if progress is not None:
            progress(done, len(todo), from_cache)
        st = p.stat()
        e: dict[str, Any] = {"size": st.st_size, "mtime_ns": st.st_mtime_ns}
        if row is None:
            e["error"] = err
        else:
            e["row"] = _json_safe(row)
        entries[p.relative_to(root).as_posix()] = e
    if cache and todo:
        tmp = cache_path.with_suffix(".tmp")
        try:
            tmp.write_text(json.dumps({"version": version, "files": entries}))
            os.replace(tmp, cache_path)
        except OSError as exc:  # a read-only folder still gets its report
            warn(f"cannot write the feature cache {cache_path}: {exc}")
    objects, groups, trials, rows, kept, skipped, emulated = [], [], [], [], [], [], []
    for p in paths:
        rel = p.relative_to(root).as_posix()
        e = entries[rel]
        if "error" in e:
            skipped.append((str(p), e["error"]))
            warn(f"skipping {e['error']}")
            continue
        r = e["row"]
        objects.append(r["object"])
        groups.append(r["group"])
        trials.append(int(r["trial"]))
        rows.append({k: (math.nan if v is None else float(v)) for k, v in r["features"].items()})
        kept.append(str(p))
        emulated.append(r.get("emulated"))
    X = features.matrix(rows, features.ALL_NAMES)
    return FeatureTable(objects, groups, trials, kept, X, features.ALL_NAMES, skipped, emulated)


# --------------------------------------------------------------------------- evaluation
@dataclass
class SetResult:
    name: str
    features: list[str]  # the columns used (CSSF: the 4 picked on the whole set, for the GMM)
    n_features: int
    n_trials: int
    cv: classify.CVResult
    gmm: classify.ClusterResult | None
    p_accuracy: float = math.nan  # Welch vs MP
    p_nmi: float = math.nan


@dataclass
class Report:
    folder: str
    n_trials: int
    n_objects: int
    counts: dict[str, int]
    skipped: list[tuple[str, str]]
    repeats: int
    gmm_repeats: int
    sets: dict[str, SetResult]
    subsets: list[tuple[tuple[str, ...], classify.CVResult]]
    chi2: list[tuple[str, float]]
    classes: list[str]
    groups: dict[str, str]
    unavailable: dict[str, str] = field(default_factory=dict)  # set → why it could not be evaluated


def unusable(y: np.ndarray, classes: Sequence[str]) -> str:
    """Why these labels cannot be cross-validated ("" if they can): every object needs ≥ 2
    trials whose features are all finite."""
    counts = {c: int(np.sum(y == c)) for c in classes}
    short = [c for c, n in counts.items() if n < 2]
    if short:
        return f"fewer than 2 trials with finite features for {', '.join(short[:3])}" + (
            f" and {len(short) - 3} more" if len(short) > 3 else ""
        )
    return ""


@dataclass
class _Task:
    """One independent piece of the evaluation: a classify function and its arguments."""

    key: tuple[str, Any]  # ("cv", set) | ("gmm", set) | ("subset", combo)
    fn: str  # "cross_validate" or "cluster"
    kwargs: dict[str, Any]
    units: int  # repetitions it counts for in the progress


def _run_task(fn: str, kwargs: dict[str, Any]) -> Any:
    """A task in a worker process (module level: it is pickled by name)."""
    return getattr(classify, fn)(**kwargs)


def _one_thread() -> None:
    """Worker initializer: one BLAS/OpenMP thread each (the workers are the parallelism; KMeans'
    OpenMP threads on top of them only oversubscribe the cores)."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)


def _run_tasks(
    tasks: Sequence[_Task], jobs: int, tick: Callable[[int], None]
) -> dict[tuple[str, Any], Any]:
    """Every task's result by key; ``jobs`` > 1 spreads them over processes (each task is
    deterministic: the results are those of one process). ``tick(units)`` as work finishes."""
    if jobs <= 1 or len(tasks) <= 1:
        out = {}
        for t in tasks:
            out[t.key] = getattr(classify, t.fn)(**t.kwargs, on_repeat=lambda: tick(1))
        return out
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from multiprocessing import get_context

    results: dict[tuple[str, Any], Any] = {}
    with ProcessPoolExecutor(min(jobs, len(tasks)), mp_context=get_context("spawn"), initializer=_one_thread) as pool:
        # the longest first (SF/CSSF CV, then the rest), so no worker is left with a long tail
        futures = {pool.submit(_run_task, t.fn, t.kwargs): t for t in sorted(tasks, key=lambda t: -t.units)}
        for f in as_completed(futures):
            t = futures[f]
            results[t.key] = f.result()
            tick(t.units)
    return results


def evaluate(
    table: FeatureTable,
    *,
    repeats: int = classify.REPEATS,
    gmm_repeats: int = classify.GMM_REPEATS,
    seed: int = 0,
    sets: Sequence[str] = SET_ORDER,
    mp_subsets: bool = True,
    folder: str = "",
    progress: Callable[[int, int], None] | None = None,
    jobs: int = 1,
) -> Report:
    """NB CV (and GMM NMI) for each feature set, the MP subsets and the χ² ranking of SF.
    ``progress(done, total)`` counts repetitions (CV and GMM) as they finish; ``jobs`` > 1 runs
    the sets, their GMMs and the subsets in that many processes (same results)."""
    combos = classify.subsets(MP_NAMES) if mp_subsets else []
    work = {"done": 0, "total": repeats * (len(sets) + len(combos)) + gmm_repeats * len(sets)}

    def tick(units: int = 1) -> None:
        work["done"] += units
        if progress is not None:
            progress(work["done"], work["total"])

    def skip(units: int) -> None:  # work that will not be done (a set that cannot be evaluated)
        work["total"] -= units
        if progress is not None:
            progress(work["done"], work["total"])

    if progress is not None:
        progress(0, work["total"])
    y = table.y
    classes = table.classes
    sf = table.columns(features.SF_NAMES)
    ok_sf = classify.finite_rows(sf)
    ranking = classify.chi2_ranking(sf[ok_sf], y[ok_sf], features.SF_NAMES) if ok_sf.sum() > 1 else []
    unavailable: dict[str, str] = {}
    tasks: list[_Task] = []
    planned: dict[str, tuple[list[str], int, int]] = {}  # set → (GMM columns, #features, #trials)
    for name in sets:
        cols = list(FEATURE_SETS[name])
        X = table.columns(cols)
        ok = classify.finite_rows(X)
        why = unusable(y[ok], classes)
        if why:
            unavailable[name] = why
            skip(repeats + gmm_repeats)
            continue
        pipe = classify.nb_pipeline(classify.CHI2_K if name == "CSSF" else None)
        cv_args = {"repeats": repeats, "seed": seed, "classes": classes, "feature_names": cols}
        tasks.append(_Task(("cv", name), "cross_validate", {"X": X[ok], "y": y[ok], "pipeline": pipe, **cv_args}, repeats))
        used = [n for n, _ in ranking[: classify.CHI2_K]] if name == "CSSF" else cols
        if gmm_repeats > 0:
            Xg = table.columns(used)
            okg = classify.finite_rows(Xg)
            if okg.sum() > len(classes):  # a mixture needs more points than components
                gmm_args = {"n_components": len(classes), "repeats": gmm_repeats, "seed": seed}
                tasks.append(_Task(("gmm", name), "cluster", {"X": Xg[okg], "y": y[okg], **gmm_args}, gmm_repeats))
            else:
                skip(gmm_repeats)
        planned[name] = (used, classify.CHI2_K if name == "CSSF" else len(cols), int(ok.sum()))
    usable_combos = []
    for combo in combos:
        X = table.columns(combo)
        ok = classify.finite_rows(X)
        if unusable(y[ok], classes):
            skip(repeats)
            continue
        usable_combos.append(combo)
        sub_args = {"repeats": repeats, "seed": seed, "classes": classes}
        tasks.append(_Task(("subset", combo), "cross_validate", {"X": X[ok], "y": y[ok], **sub_args}, repeats))
    done = _run_tasks(tasks, jobs, tick)
    results: dict[str, SetResult] = {}
    for name, (used, n_feat, n_trials) in planned.items():
        results[name] = SetResult(name, used, n_feat, n_trials, done[("cv", name)], done.get(("gmm", name)))
    if "MP" in results:
        mp = results["MP"]
        for r in results.values():
            if r.name == "MP":
                continue
            r.p_accuracy = classify.welch_p(mp.cv.accuracies, r.cv.accuracies)
            if mp.gmm is not None and r.gmm is not None:
                r.p_nmi = classify.welch_p(mp.gmm.nmi, r.gmm.nmi)
    subs = [(combo, done[("subset", combo)]) for combo in usable_combos]
    counts: dict[str, int] = {}
    for o in table.objects:
        counts[o] = counts.get(o, 0) + 1
    return Report(
        folder=folder,
        n_trials=len(table.objects),
        n_objects=len(classes),
        counts=counts,
        skipped=list(table.skipped),
        repeats=repeats,
        gmm_repeats=gmm_repeats,
        sets=results,
        subsets=subs,
        chi2=ranking,
        classes=classes,
        groups=dict(zip(table.objects, table.groups, strict=True)),
        unavailable=unavailable,
    )


# --------------------------------------------------------------------------- output
def _pm(mean: float | None, std: float | None, fmt: str = ".2f") -> str:
    if mean is None or std is None or not math.isfinite(mean):
        return "—"
    return f"{mean:{fmt}} ± {std:{fmt}}"


def _p(p: float) -> str:
    return "" if not math.isfinite(p) else (f"{p:.1e}" if p < 1e-3 else f"{p:.3f}")


def subset_label(combo: Sequence[str], tex: bool = False) -> str:
    """``ψ̂ + κ̂``; ``tex``: matplotlib mathtext (fonts draw combining hats badly)."""
    if tex:
        return " + ".join(f"${MP_TEX[c]}$" for c in combo)
    return " + ".join(MP_SYMBOLS[c] for c in combo)


def _ljust(text: str, width: int) -> str:
    """Pad to a display width: the hats of ψ̂, κ̂ … are combining characters of no width."""
    shown = sum(not unicodedata.combining(ch) for ch in text)
    return text + " " * max(0, width - shown)


def recall_rows(
    cv: classify.CVResult, confusions: int = 2
) -> list[tuple[int, str, float, list[tuple[str, float]]]]:
    """Per tested object: (class number from 1, name, recall [%], its main confusions [(object, %)])."""
    out = []
    conf = cv.confusion
    for i, obj in enumerate(cv.classes):
        tot = conf[i].sum()
        if tot == 0:
            continue
        worst = [
            (cv.classes[k], 100 * conf[i, k] / tot) for k in np.argsort(-conf[i]) if k != i and conf[i, k] > 0
        ]
        out.append((i + 1, obj, 100 * conf[i, i] / tot, worst[:confusions]))
    return out


def format_text(rep: Report) -> str:
    lines: list[str] = []
    per = sorted(set(rep.counts.values()))
    lines.append(
        f"recognition: {rep.n_trials} trials of {rep.n_objects} objects"
        + (f" ({per[0]}–{per[-1]} per object)" if len(per) > 1 else f" ({per[0]} per object)" if per else "")
        + (f" in {rep.folder}" if rep.folder else "")
        + (f"; {len(rep.skipped)} file(s) skipped" if rep.skipped else "")
    )
    any_cv = next(iter(rep.sets.values())).cv if rep.sets else None
    folds = any_cv.folds if any_cv is not None else classify.FOLDS
    lines.append(
        f"Naive Bayes: stratified {folds}-fold CV × {rep.repeats} repetitions; "
        f"GMM: {rep.n_objects} components, diagonal covariances, × {rep.gmm_repeats} seeds, NMI (eq. 5)"
    )
    if folds < classify.FOLDS:
        lines.append(f"  (only {folds} folds: an object has fewer than {classify.FOLDS} trials)")
    lines.append("")
    hdr = (
        f"{'set':<5} {'#feat':>5} {'trials':>6}  {'accuracy [%]':>16} {'paper [%]':>15} {'p vs MP':>8}"
        f"  {'NMI':>15} {'paper':>13} {'p vs MP':>8}"
    )
    lines += [hdr, "-" * len(hdr)]
    for name, r in rep.sets.items():
        pa, ps, pn, pns = PAPER.get(name, (None, None, None, None))
        nmi = _pm(r.gmm.mean, r.gmm.std, ".3f") if r.gmm is not None else "—"
        lines.append(
            f"{name:<5} {r.n_features:>5d} {r.n_trials:>6d}  {_pm(100 * r.cv.mean, 100 * r.cv.std):>16} "
            f"{_pm(pa, ps, '.2f'):>15} {_p(r.p_accuracy):>8}  {nmi:>15} {_pm(pn, pns, '.3f'):>13} {_p(r.p_nmi):>8}"
        )
    for name, why in rep.unavailable.items():
        lines.append(f"{name:<5} n/a: {why}")
    if rep.chi2:
        top = [n for n, _ in rep.chi2[: classify.CHI2_K]]
        rank = {n: i + 1 for i, (n, _) in enumerate(rep.chi2)}
        lines.append("")
        lines.append(f"CSSF, χ² top {classify.CHI2_K} on the whole set: {', '.join(top)}")
        lines.append(
            "  the paper's 4 (rank here): " + ", ".join(f"{n} ({rank.get(n, '?')})" for n in PAPER_CSSF)
        )
        cssf = rep.sets.get("CSSF")
        if cssf is not None and cssf.cv.selected:
            n_fits = cssf.cv.folds * rep.repeats
            often = sorted(cssf.cv.selected.items(), key=lambda kv: -kv[1])[:6]
            lines.append(
                "  picked inside the CV folds (of "
                + f"{n_fits} fits): "
                + ", ".join(f"{n} {100 * c / n_fits:.0f} %" for n, c in often)
            )
    if rep.subsets:
        lines.append("")
        lines.append("MP subsets (Naive Bayes, as the paper's appendix):")
        lines.append(f"  {'features':<22} {'accuracy [%]':>16} {'paper [%]':>10}")
        for combo, cv in rep.subsets:
            lines.append(
                f"  {_ljust(subset_label(combo), 22)} {_pm(100 * cv.mean, 100 * cv.std):>16} "
                f"{PAPER_SUBSETS.get(tuple(combo), ''):>10}"
            )
    mp = rep.sets.get("MP")
    if mp is not None and rep.n_objects > 1:
        lines.append("")
        lines.append("MP per object (recall over the CV repetitions):")
        for _, obj, recall, worst in recall_rows(mp.cv):
            named = [f"{o} {pct:.0f} %" for o, pct in worst]
            lines.append(
                f"  {obj:<34s} {rep.groups.get(obj, ''):<5s} {recall:6.1f} %"
                + (f"   confused with {', '.join(named)}" if named else "")
            )
    for path, why in rep.skipped:
        lines.append(f"skipped: {why}" if why.startswith(path) else f"skipped {path}: {why}")
    return "\n".join(lines)


def to_dict(rep: Report) -> dict[str, Any]:
    def cvd(cv: classify.CVResult) -> dict[str, Any]:
        return {
            "accuracy_mean": cv.mean,
            "accuracy_std": cv.std,
            "folds": cv.folds,
            "confusion": cv.confusion.tolist(),
            **({"selected_in_folds": cv.selected} if cv.selected else {}),
        }

    return {
        "folder": rep.folder,
        "trials": rep.n_trials,
        "objects": rep.n_objects,
        "counts": rep.counts,
        "classes": rep.classes,
        "groups": rep.groups,
        "repeats": rep.repeats,
        "gmm_repeats": rep.gmm_repeats,
        "skipped": [{"path": p, "reason": r} for p, r in rep.skipped],
        "sets": {
            n: {
                "features": r.features,
                "n_features": r.n_features,
                "trials": r.n_trials,
                **cvd(r.cv),
                "nmi_mean": r.gmm.mean if r.gmm else None,
                "nmi_std": r.gmm.std if r.gmm else None,
                "p_accuracy_vs_mp": None if not math.isfinite(r.p_accuracy) else r.p_accuracy,
                "p_nmi_vs_mp": None if not math.isfinite(r.p_nmi) else r.p_nmi,
                "paper": dict(
                    zip(
                        ("accuracy_mean", "accuracy_std", "nmi_mean", "nmi_std"),
                        PAPER.get(n, ()),
                        strict=False,
                    )
                ),
            }
            for n, r in rep.sets.items()
        },
        "mp_subsets": [
            {"features": list(c), "accuracy_mean": cv.mean, "accuracy_std": cv.std} for c, cv in rep.subsets
        ],
        "unavailable": rep.unavailable,
        "chi2_ranking": [{"feature": n, "score": s if math.isfinite(s) else None} for n, s in rep.chi2],
        "paper_cssf": list(PAPER_CSSF),
    }


def plot(rep: Report, out_dir: str | Path) -> list[Path]:
    """Confusion matrices (per set; the MP subsets of Fig. 4) and the Fig. 6 / appendix bar charts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def confusion(ax: Any, cv: classify.CVResult, title: str) -> None:
        c = cv.confusion.astype(float)
        rows = c.sum(axis=1, keepdims=True)
        c = np.divide(c, rows, out=np.zeros_like(c), where=rows > 0) * 100.0
        # blue on the diagonal (correct), red off it (confusions), as the paper's Fig. 4
        diag = np.where(np.eye(len(c), dtype=bool), c, np.nan)
        off = np.where(~np.eye(len(c), dtype=bool) & (c > 0), c, np.nan)
        ax.imshow(diag, cmap="Blues", vmin=0, vmax=100)
        ax.imshow(off, cmap="Reds", vmin=0, vmax=50)
        n = len(cv.classes)
        ax.set_xticks(range(n), [str(i + 1) for i in range(n)], fontsize=6)
        ax.set_yticks(range(n), [f"{cv.classes[i]} ({i + 1})" for i in range(n)], fontsize=6)
        ax.set_xlabel("predicted class")
        ax.set_title(f"{title}: {100 * cv.mean:.1f} ± {100 * cv.std:.1f} %", fontsize=9)

    for name, r in rep.sets.items():
        fig, ax = plt.subplots(figsize=(7, 6))
        confusion(ax, r.cv, name)
        fig.tight_layout()
        p = out / f"confusion_{name}.png"
        fig.savefig(p, dpi=120, bbox_inches="tight")
        plt.close(fig)
        written.append(p)
    fig4 = [
        (("mu",), "(a) " + subset_label(("mu",), tex=True)),
        (("kappa", "d"), "(b) " + subset_label(("kappa", "d"), tex=True)),
        (("psi",), "(c) " + subset_label(("psi",), tex=True)),
        (MP_NAMES, "(d) all MP"),
    ]
    by_combo = dict(rep.subsets)
    if all(c in by_combo for c, _ in fig4):
        fig, axes = plt.subplots(2, 2, figsize=(12, 11))
        for ax, (combo, title) in zip(axes.flat, fig4, strict=True):
            confusion(ax, by_combo[combo], title)
        fig.tight_layout()
        p = out / "confusion_mp_subsets.png"
        fig.savefig(p, dpi=110, bbox_inches="tight")
        plt.close(fig)
        written.append(p)
    names = list(rep.sets)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    x = np.arange(len(names))
    acc = [100 * rep.sets[n].cv.mean for n in names]
    acc_sd = [100 * rep.sets[n].cv.std for n in names]
    a1.bar(x - 0.2, acc, 0.4, yerr=acc_sd, capsize=3, label="this stack")
    pa = [PAPER[n][0] if n in PAPER else np.nan for n in names]
    psd = [PAPER[n][1] if n in PAPER else np.nan for n in names]
    a1.bar(x + 0.2, pa, 0.4, yerr=psd, capsize=3, color="0.7", label="paper")
    a1.set_xticks(x, names)
    a1.set_ylabel("recognition rate [%]")
    a1.set_title("(a) Naive Bayes")
    a1.set_ylim(0, 105)
    a1.legend(loc="lower right", fontsize=8)
    nm = [rep.sets[n].gmm.mean if rep.sets[n].gmm else np.nan for n in names]
    nsd = [rep.sets[n].gmm.std if rep.sets[n].gmm else np.nan for n in names]
    pn = [PAPER[n][2] if n in PAPER and PAPER[n][2] is not None else np.nan for n in names]
    pnsd = [PAPER[n][3] if n in PAPER and PAPER[n][3] is not None else np.nan for n in names]
    a2.bar(x - 0.2, nm, 0.4, yerr=nsd, capsize=3, label="this stack")
    a2.bar(x + 0.2, pn, 0.4, yerr=pnsd, capsize=3, color="0.7", label="paper")
    a2.set_xticks(x, names)
    a2.set_ylabel("NMI")
    a2.set_title("(b) GMM clustering")
    a2.set_ylim(0, 1.05)
    fig.tight_layout()
    p = out / "feature_sets.png"
    fig.savefig(p, dpi=120, bbox_inches="tight")
    plt.close(fig)
    written.append(p)
    if rep.subsets:
        fig, ax = plt.subplots(figsize=(10, 4))
        labels = [subset_label(c, tex=True) for c, _ in rep.subsets]
        ax.bar(
            range(len(labels)),
            [100 * cv.mean for _, cv in rep.subsets],
            yerr=[100 * cv.std for _, cv in rep.subsets],
            capsize=3,
        )
        ax.set_xticks(range(len(labels)), labels, rotation=45, ha="right", fontsize=8)
        ax.set_ylabel("recognition rate [%]")
        ax.set_ylim(0, 105)
        ax.set_title("Naive Bayes with combinations of the mechanical properties")
        fig.tight_layout()
        p = out / "mp_subsets.png"
        fig.savefig(p, dpi=120, bbox_inches="tight")
        plt.close(fig)
        written.append(p)
    return written


# --------------------------------------------------------------------------- the report folder
# The paper's Table II (ψ̂ of four objects, mean ± std over 25 trials) by this library's names.
PAPER_PSI: dict[str, tuple[str, float, float]] = {
    "sponge_polyethylene_foam_surface": ("Sponge, polyethylene surface", 0.118, 0.0026),
    "wool_hat": ("Wool hat", 0.441, 0.0558),
    "acrylic": ("Acrylic", 0.299, 0.0258),
    "steel": ("Steel", 0.632, 0.0401),
}
# The paper's Table III: what each set is.
PAPER_SETS: dict[str, str] = {
    "MP": "Mechanical properties: estimated stiffness, viscosity, friction coefficient, coefficient of restitution",
    "SF": "Statistical features: 35 statistical features",
    "CSSF": "Chi-square test statistical features: the first 4 statistical features ranked by χ²",
    "EMP1": "Empirical mechanical properties 1: 1 feature for stiffness, 3 for texture (Kaboli 2019)",
    "EMP2": "Empirical mechanical properties 2: compliance and texture (Xu 2013), roughness and fineness (Fishel 2012)",
}
REPORT_FILES = ("report.md", "features.csv", "results.json")


class ReportDirError(OSError):
    """The report folder cannot be written; ``str()`` is one line naming it."""


def check_writable(out_dir: str | Path) -> Path:
    """Create ``out_dir`` if needed and prove a file can be written there (before any analysis)."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".hman-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ReportDirError(f"{out}: cannot write the report there: {exc.strerror or exc}") from None
    return out


def features_csv(table: FeatureTable, root: str | Path | None = None) -> str:
    """One row per trial: object, group, trial, file (relative to ``root``), then every feature."""
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["object", "group", "trial", "file", *table.names])
    base = Path(root) if root is not None else None
    for i, obj in enumerate(table.objects):
        path = Path(table.paths[i])
        if base is not None:
            with contextlib.suppress(ValueError):
                path = path.relative_to(base)
        vals = ["" if not math.isfinite(v) else repr(float(v)) for v in table.X[i]]
        w.writerow([obj, table.groups[i], table.trials[i], path.as_posix(), *vals])
    return buf.getvalue()


def provenance(table: FeatureTable) -> str:
    """One plain sentence: were these objects emulated, real, or is it not recorded?"""
    n = len(table.emulated)
    emu = sum(e is True for e in table.emulated)
    real = sum(e is False for e in table.emulated)
    if n and emu == n:
        return (
            "**The objects are emulated.** Every trial here was recorded on the built-in plant emulator "
            "(`sim_backend`: Kelvin–Voigt contact, Coulomb friction and a restitution per object, drawn "
            "from `config/objects.yaml`), not on real objects. The paper's numbers beside ours come from "
            "20 real objects explored by the HMan robot; they are a reference, not a like-for-like comparison."
        )
    if n and real == n:
        return "All trials were recorded on the robot (metadata `emulated: false`)."
    return (
        f"Of {n} trials, {emu} were recorded on the emulator, {real} on the robot and "
        f"{n - emu - real} do not say; emulated objects are models, not the paper's real objects."
    )


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return [*out, ""]


def format_markdown(rep: Report, table: FeatureTable, images: Sequence[str] = ()) -> str:
    """report.md: the paper's tables (III, II), its Fig. 6 and appendix numbers beside ours."""
    L: list[str] = ["# Object recognition report", ""]
    L += [provenance(table), ""]
    per = sorted(set(rep.counts.values()))
    span = f"{per[0]}–{per[-1]}" if len(per) > 1 else (str(per[0]) if per else "0")
    folds = next(iter(rep.sets.values())).cv.folds if rep.sets else classify.FOLDS
    L += [
        f"Data: {rep.n_trials} completed trials of {rep.n_objects} objects ({span} per object)"
        + (f" in `{rep.folder}`" if rep.folder else "")
        + (f"; {len(rep.skipped)} file(s) skipped (listed at the end)" if rep.skipped else "")
        + ". Per-trial features: `features.csv`; every number below: `results.json`.",
        "",
        f"Method (the paper's Table IV): Gaussian Naive Bayes, stratified {folds}-fold CV × {rep.repeats} "
        f"repetitions; GMM with {rep.n_objects} components, diagonal covariances, × {rep.gmm_repeats} seeds, "
        "scored by NMI (eq. 5). The paper: 4-fold × 100, GMM × 40, 20 objects × 25 trials.",
        "",
        "## Table III — the feature sets",
        "",
    ]
    rows = []
    for name in SET_ORDER:
        used = rep.sets[name].features if name in rep.sets else list(FEATURE_SETS[name])
        here = ", ".join(used) if len(used) <= 6 else f"{len(used)} features (`features.csv` columns)"
        rows.append([name, PAPER_SETS[name], here])
    L += _md_table(["set", "paper", "here"], rows)
    L += ["## Fig. 6 — classification and clustering per feature set", ""]
    rows = []
    for name, r in rep.sets.items():
        pa, ps, pn, pns = PAPER.get(name, (None, None, None, None))
        nmi = _pm(r.gmm.mean, r.gmm.std, ".3f") if r.gmm is not None else "—"
        rows.append(
            [
                name,
                str(r.n_features),
                str(r.n_trials),
                _pm(100 * r.cv.mean, 100 * r.cv.std),
                _pm(pa, ps, ".2f"),
                _p(r.p_accuracy) or "—",
                nmi,
                _pm(pn, pns, ".3f"),
                _p(r.p_nmi) or "—",
            ]
        )
    for name, why in rep.unavailable.items():
        rows.append([name, "", "", f"n/a: {why}", "", "", "", "", ""])
    L += _md_table(
        ["set", "#features", "trials", "NB accuracy [%]", "paper [%]", "p vs MP", "NMI", "paper", "p vs MP"],
        rows,
    )
    L += [
        "p: Welch's t-test on the per-repetition values. The repetitions re-split the same trials, so "
        "they overstate significance (the paper's do too): read them as a ranking.",
        "",
    ]
    if rep.chi2:
        rank = {n: i + 1 for i, (n, _) in enumerate(rep.chi2)}
        top = [n for n, _ in rep.chi2[: classify.CHI2_K]]
        L += [
            f"CSSF, χ² top {classify.CHI2_K} on the whole set: {', '.join(top)}. The paper's four "
            "(their rank here): " + ", ".join(f"{n} ({rank.get(n, '?')})" for n in PAPER_CSSF) + ".",
            "",
        ]
    if rep.subsets:
        L += ["## Fig. 4 and the appendix — Naive Bayes on combinations of the mechanical properties", ""]
        rows = [
            [subset_label(c), _pm(100 * cv.mean, 100 * cv.std), PAPER_SUBSETS.get(tuple(c), "")]
            for c, cv in rep.subsets
        ]
        L += _md_table(["features", "NB accuracy [%]", "paper [%]"], rows)
    psi = table.columns(["psi"])[:, 0]
    rows = []
    for obj, (label, pm, psd) in PAPER_PSI.items():
        v = psi[(table.y == obj) & np.isfinite(psi)] if len(table.objects) else np.array([])
        ours = _pm(float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0, ".3f") if v.size else "—"
        rows.append([label, f"`{obj}`", ours, str(int(v.size)), f"{pm:.3f} ± {psd:.4f}"])
    L += ["## Table II — estimated coefficient of restitution ψ̂", ""]
    L += _md_table(["object (paper)", "here", "ψ̂", "trials", "paper ψ̂"], rows)
    mp = rep.sets.get("MP")
    if mp is not None:
        L += ["## MP per object (recall over the CV repetitions; the paper's Fig. 4d)", ""]
        rows = [
            [
                str(k),
                obj,
                rep.groups.get(obj, ""),
                f"{recall:.1f}",
                ", ".join(f"{o} {p:.1f} %" for o, p in worst),
            ]
            for k, obj, recall, worst in recall_rows(mp.cv)
        ]
        L += _md_table(["class", "object", "group", "recall [%]", "confused with"], rows)
    L += ["## Figures", ""]
    L += [f"![{Path(i).stem}]({Path(i).name})" for i in images] or [
        "None: matplotlib (the `plot` extra) is not installed."
    ]
    L += [""]
    if rep.skipped:
        L += ["## Skipped files", ""] + [f"* {why}" for _, why in rep.skipped] + [""]
    return "\n".join(L)


def write_report(rep: Report, table: FeatureTable, out_dir: str | Path, *, plots: bool = True) -> list[Path]:
    """report.md, features.csv, results.json and (with matplotlib) the PNG figures in ``out_dir``;
    without matplotlib (the ``plot`` extra) the figures are left out and report.md says so."""
    out = check_writable(out_dir)
    written: list[Path] = []
    images: list[Path] = []
    if plots:
        try:
            images = plot(rep, out)
        except ImportError:  # the tables and the CSV do not need matplotlib
            images = []
    written += images
    root = Path(rep.folder) if rep.folder else None
    for name, text in (
        ("features.csv", features_csv(table, root)),
        ("results.json", json.dumps(to_dict(rep), indent=1) + "\n"),
        ("report.md", format_markdown(rep, table, [p.name for p in images]) + "\n"),
    ):
        p = out / name
        tmp = p.with_name(p.name + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, p)  # a reader never sees half a file
        written.append(p)
    return written
