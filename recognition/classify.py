"""Naive Bayes recognition with repeated 4-fold CV, GMM clustering scored by NMI (the paper's §V).

Everything that learns from data sits inside a scikit-learn Pipeline that is refitted on each
training fold: the standardisation, and for CSSF the min-max scaling and the χ² selection — so a
test fold never influences which features are picked (no leakage).
"""

from __future__ import annotations

import copy
import itertools
import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import sklearn
from scipy import stats
from sklearn.base import clone
from sklearn.exceptions import ConvergenceWarning
from sklearn.feature_selection import SelectKBest, chi2
from sklearn.metrics import normalized_mutual_info_score
from sklearn.mixture import GaussianMixture
from sklearn.model_selection import RepeatedStratifiedKFold
from sklearn.naive_bayes import GaussianNB
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import MinMaxScaler, StandardScaler

FOLDS = 4  # the paper: four-fold cross-validation, 3:1 train:test
REPEATS = 100  # … repeated 100 times
GMM_REPEATS = 40  # GMM clustering: 40 repetitions
CHI2_K = 4  # CSSF: the first 4 statistical features by χ²


def nb_pipeline(select_k: int | None = None) -> Pipeline:
    """Gaussian Naive Bayes on standardised features; with ``select_k`` the χ² selection first.

    Standardising matters even for NB: sklearn adds ``var_smoothing`` × the largest feature
    variance to every variance, which on raw features (κ̂ ~ 10⁵ N/m beside μ̂ ~ 0.5) would
    swamp the small ones. χ² needs non-negative inputs, hence the min-max scaling before it."""
    steps: list[tuple[str, object]] = []
    if select_k is not None:
        steps += [("minmax", MinMaxScaler()), ("chi2", SelectKBest(chi2, k=select_k))]
    steps += [("scale", StandardScaler()), ("nb", GaussianNB())]
    return Pipeline(steps)


@dataclass
class CVResult:
    """Repeated stratified k-fold CV: per-repetition accuracy (each trial tested once per
    repetition), the confusion matrix summed over repetitions, and how often each feature was
    selected (CSSF)."""

    accuracies: np.ndarray
    confusion: np.ndarray  # rows: true class, columns: predicted, in ``classes`` order
    classes: list[str]
    folds: int
    selected: dict[str, int] | None = None

    @property
    def mean(self) -> float:
        return float(self.accuracies.mean())

    @property
    def std(self) -> float:
        return float(self.accuracies.std(ddof=1)) if self.accuracies.size > 1 else 0.0


def folds_for(y: np.ndarray, folds: int = FOLDS) -> int:
    """``folds``, or fewer if a class has fewer trials than that (a tiny data set)."""
    _, counts = np.unique(y, return_counts=True)
    return max(2, min(folds, int(counts.min())))


def cross_validate(
    X: np.ndarray,
    y: np.ndarray,
    pipeline: Pipeline | None = None,
    *,
    repeats: int = REPEATS,
    folds: int = FOLDS,
    seed: int = 0,
    classes: Sequence[str] | None = None,
    feature_names: Sequence[str] | None = None,
    on_repeat: Callable[[], None] | None = None,
) -> CVResult:
    """Stratified ``folds``-fold CV repeated ``repeats`` times; the pipeline is cloned and fitted
    on every training fold only. ``on_repeat()`` is called after each repetition (progress)."""
    pipeline = pipeline if pipeline is not None else nb_pipeline()
    y = np.asarray(y)
    classes = list(classes) if classes is not None else sorted(set(y.tolist()))
    k = folds_for(y, folds)
    cv = RepeatedStratifiedKFold(n_splits=k, n_repeats=repeats, random_state=seed)
    # Integer labels in the order np.unique gives the strings (so the fitted classes_, and any tie
    # in the posterior, are what they would be on the strings), counted into the confusion matrix
    # in ``classes`` order with one bincount: sklearn's confusion_matrix and its label handling
    # cost more than the fit on ~400 rows.
    names, codes = np.unique(y, return_inverse=True)
    to_row = np.array([classes.index(n) if n in classes else -1 for n in names.tolist()])
    m = len(classes)
    correct = np.zeros(repeats)
    conf = np.zeros((m, m), dtype=np.int64)
    selected: dict[str, int] | None = None
    # The rows are finite (the callers keep finite_rows) and the pipeline's parameters fixed:
    # sklearn's per-call input and parameter checks are skipped (its fitting code is unchanged).
    # clone() once (an unfitted copy); per fold a deepcopy of it is the same unfitted pipeline
    # for a quarter of clone's cost (which re-reads every estimator's signature)
    template = clone(pipeline)
    with sklearn.config_context(assume_finite=True, skip_parameter_validation=True):
        for i, (train, test) in enumerate(cv.split(X, codes)):
            model = copy.deepcopy(template).fit(X[train], codes[train])
            pred = model.predict(X[test])
            truth = codes[test]
            correct[i // k] += np.sum(pred == truth)
            rows, cols = to_row[truth], to_row[pred]
            keep = (rows >= 0) & (cols >= 0)
            conf += np.bincount(rows[keep] * m + cols[keep], minlength=m * m).reshape(m, m)
            if "chi2" in model.named_steps:
                support = model.named_steps["chi2"].get_support(indices=True)
                feats = list(feature_names) if feature_names is not None else []
                selected = selected or {}
                for j in support:  # by name when the selection sees the input columns, else by index
                    name = feats[j] if len(feats) == X.shape[1] else str(j)
                    selected[name] = selected.get(name, 0) + 1
            if on_repeat is not None and (i + 1) % k == 0:
                on_repeat()
    return CVResult(correct / len(y), conf, classes, k, selected)


def chi2_ranking(X: np.ndarray, y: np.ndarray, names: Sequence[str]) -> list[tuple[str, float]]:
    """χ² score of each feature (min-max scaled on the whole set), best first."""
    scores, _ = chi2(MinMaxScaler().fit_transform(X), y)
    order = np.argsort(-np.nan_to_num(scores, nan=-np.inf), kind="stable")
    return [(str(names[i]), float(scores[i])) for i in order]


@dataclass
class ClusterResult:
    """GMM clustering repeated with different seeds: the NMI of each repetition."""

    nmi: np.ndarray
    n_components: int

    @property
    def mean(self) -> float:
        return float(self.nmi.mean())

    @property
    def std(self) -> float:
        return float(self.nmi.std(ddof=1)) if self.nmi.size > 1 else 0.0


def cluster(
    X: np.ndarray,
    y: np.ndarray,
    *,
    n_components: int | None = None,
    repeats: int = GMM_REPEATS,
    seed: int = 0,
    on_repeat: Callable[[], None] | None = None,
) -> ClusterResult:
    """GMM (diagonal covariances, one component per object) on standardised features, fitted
    ``repeats`` times with different seeds; each scored by NMI against the labels (eq. 5).
    ``on_repeat()`` is called after each fit (progress)."""
    y = np.asarray(y)
    k = n_components if n_components is not None else len(np.unique(y))
    Z = StandardScaler().fit_transform(X)
    out = np.empty(repeats)
    for r in range(repeats):
        gmm = GaussianMixture(n_components=k, covariance_type="diag", random_state=seed + r)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            pred = gmm.fit_predict(Z)
        out[r] = normalized_mutual_info_score(y, pred, average_method="arithmetic")
        if on_repeat is not None:
            on_repeat()
    return ClusterResult(out, k)


def nmi(labels: Sequence[object], clusters: Sequence[object]) -> float:
    """The paper's eq. 5–7 written out: 2·MI(C;L) / (H(C) + H(L)) (checks sklearn's score)."""
    lab = np.asarray(labels)
    clu = np.asarray(clusters)
    n = lab.size
    _, li = np.unique(lab, return_inverse=True)
    _, ci = np.unique(clu, return_inverse=True)
    joint = np.zeros((ci.max() + 1, li.max() + 1))
    np.add.at(joint, (ci, li), 1.0)
    p = joint / n
    pc, pl = p.sum(axis=1), p.sum(axis=0)
    nz = p > 0
    mi = float((p[nz] * np.log(p[nz] / np.outer(pc, pl)[nz])).sum())
    h = -float((pc * np.log(pc)).sum()) - float((pl * np.log(pl)).sum())
    return 1.0 if h == 0 else 2.0 * mi / h


def welch_p(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sided Welch t-test p-value (unequal variances), as the paper compares MP to others."""
    if np.size(a) < 2 or np.size(b) < 2:
        return math.nan
    if np.std(a) == 0 and np.std(b) == 0:
        return 1.0 if np.mean(a) == np.mean(b) else 0.0
    return float(stats.ttest_ind(a, b, equal_var=False).pvalue)


def subsets(names: Sequence[str]) -> list[tuple[str, ...]]:
    """Every non-empty subset of ``names``, singles first, in the given order (the appendix)."""
    return [c for r in range(1, len(names) + 1) for c in itertools.combinations(names, r)]


def finite_rows(X: np.ndarray) -> np.ndarray:
    """Mask of the trials whose features are all finite (NB and GMM take no NaN)."""
    return np.all(np.isfinite(X), axis=1)
