"""Naive Bayes CV, χ² selection inside the folds, GMM clustering and NMI on synthetic data."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.feature_selection import SelectKBest, chi2
from sklearn.metrics import normalized_mutual_info_score
from sklearn.naive_bayes import GaussianNB
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import MinMaxScaler

from recognition import classify


def blobs(n_per: int = 20, classes: int = 3, features: int = 2, sep: float = 10.0, seed: int = 0):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    X = np.vstack([rng.normal(sep * c, 1.0, (n_per, features)) for c in range(classes)])
    y = np.repeat([f"obj{c}" for c in range(classes)], n_per)
    return X, y


def test_nb_on_separable_data_is_accurate_and_on_shuffled_labels_at_chance() -> None:
    X, y = blobs()
    cv = classify.cross_validate(X, y, repeats=5, seed=1)
    assert cv.folds == 4 and cv.accuracies.shape == (5,)
    assert cv.mean > 0.98
    assert cv.confusion.sum() == 5 * len(y)  # every trial tested once per repetition
    assert np.trace(cv.confusion) / cv.confusion.sum() == pytest.approx(cv.mean)
    shuffled = np.random.default_rng(2).permutation(y)
    chance = classify.cross_validate(X, shuffled, repeats=10, seed=1)
    assert abs(chance.mean - 1 / 3) < 0.2  # CV on shuffled labels scatters around (often below) chance


def test_standardising_keeps_small_features_usable() -> None:
    # one huge-scale noise feature beside a small informative one: without scaling, GaussianNB's
    # var_smoothing (relative to the largest variance) would blur the informative one
    rng = np.random.default_rng(4)
    y = np.repeat(["a", "b"], 30)
    X = np.column_stack([rng.normal(0, 1e5, 60), np.where(y == "a", 0.30, 0.32) + rng.normal(0, 0.003, 60)])
    scaled = classify.cross_validate(X, y, repeats=3).mean
    raw = classify.cross_validate(X, y, Pipeline([("nb", GaussianNB())]), repeats=3).mean
    assert scaled > 0.95 > raw


def test_chi2_picks_the_informative_feature_over_noise() -> None:
    rng = np.random.default_rng(0)
    y = np.repeat(["a", "b", "c"], 20)
    informative = np.select([y == "a", y == "b"], [1.0, 2.0], 3.0) + rng.normal(0, 0.1, 60)
    X = np.column_stack([rng.normal(size=(60, 3)), informative, rng.normal(size=(60, 2))])
    names = [f"noise{i}" for i in range(3)] + ["signal"] + [f"noise{i}" for i in range(3, 5)]
    assert classify.chi2_ranking(X, y, names)[0][0] == "signal"
    model = classify.nb_pipeline(select_k=1).fit(X, y)
    assert list(model.named_steps["chi2"].get_support(indices=True)) == [3]


class FitSpy(BaseEstimator, TransformerMixin):
    """Records the rows every clone was fitted on (by an id column it drops)."""

    fitted: list[set[int]] = []  # noqa: RUF012 - shared across clones on purpose

    def fit(self, X, y=None):  # type: ignore[no-untyped-def]
        FitSpy.fitted.append(set(X[:, 0].astype(int).tolist()))
        return self

    def transform(self, X):  # type: ignore[no-untyped-def]
        return X[:, 1:]


def test_selection_is_fitted_on_the_training_folds_only() -> None:
    X, y = blobs(n_per=8, classes=2)
    ids = np.arange(len(y), dtype=float)
    Xi = np.column_stack([ids, X])
    pipe = Pipeline([("spy", FitSpy()), *classify.nb_pipeline(select_k=1).steps])
    FitSpy.fitted = []
    classify.cross_validate(Xi, y, pipe, repeats=2, seed=0)
    assert len(FitSpy.fitted) == 2 * 4
    for rows in FitSpy.fitted:
        assert len(rows) == 12  # 3 of 4 folds: a fit never sees its test fold


def test_cv_selection_has_no_leakage_on_pure_noise() -> None:
    # Random labels, many noise features: choosing the χ² top 4 on the WHOLE set and then
    # cross-validating looks far better than chance (leakage); choosing inside the folds does not.
    rng = np.random.default_rng(7)
    X = rng.normal(size=(40, 300))
    y = np.repeat(["a", "b"], 20)
    inside = classify.cross_validate(X, y, classify.nb_pipeline(select_k=4), repeats=10, seed=3).mean
    picked = SelectKBest(chi2, k=4).fit(MinMaxScaler().fit_transform(X), y).get_support()
    leaky = classify.cross_validate(X[:, picked], y, repeats=10, seed=3).mean
    assert inside < 0.65
    assert leaky > inside + 0.15


def test_nmi_of_a_perfect_clustering_is_one_and_matches_the_paper_formula() -> None:
    y = np.repeat(["a", "b", "c"], 5)
    assert classify.nmi(y, y) == 1.0
    assert classify.nmi(y, np.repeat([7, 3, 5], 5)) == pytest.approx(1.0)  # names do not matter
    rng = np.random.default_rng(1)
    for _ in range(5):
        c = rng.integers(0, 4, y.size)
        assert classify.nmi(y, c) == pytest.approx(
            normalized_mutual_info_score(y, c, average_method="arithmetic"), abs=1e-12
        )


def test_gmm_clustering_of_separated_blobs() -> None:
    X, y = blobs(n_per=15, classes=3, sep=20.0)
    res = classify.cluster(X, y, repeats=3, seed=0)
    assert res.n_components == 3 and res.nmi.shape == (3,)
    assert res.mean > 0.95
    noise = classify.cluster(np.random.default_rng(0).normal(size=X.shape), y, repeats=3)
    assert noise.mean < 0.5


def test_welch_p_and_subsets() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.normal(0.9, 0.01, 100), rng.normal(0.8, 0.01, 100)
    assert classify.welch_p(a, b) < 1e-6
    assert classify.welch_p(a, rng.normal(0.9, 0.01, 100)) > 0.001
    subs = classify.subsets(["psi", "kappa", "d", "mu"])
    assert len(subs) == 15 and subs[0] == ("psi",) and subs[-1] == ("psi", "kappa", "d", "mu")


def test_folds_shrink_for_tiny_classes() -> None:
    y = np.repeat(["a", "b"], 3)
    assert classify.folds_for(y) == 3
    X = np.column_stack([np.where(y == "a", 0.0, 5.0) + np.arange(6) * 0.01])
    assert classify.cross_validate(X, y, repeats=2).folds == 3


def test_cross_validate_equals_a_plain_sklearn_loop() -> None:
    """The fast loop (integer labels, one bincount, sklearn's checks off) gives what clone + fit +
    sklearn's confusion_matrix give on the same folds, in a class order that is not sorted."""
    from sklearn.base import clone
    from sklearn.metrics import confusion_matrix
    from sklearn.model_selection import RepeatedStratifiedKFold

    X, y = blobs(n_per=16, classes=4, features=3, sep=1.2, seed=4)  # overlapping: errors to count
    order = ["obj3", "obj1", "obj0", "obj2"]
    pipe = classify.nb_pipeline(2)
    got = classify.cross_validate(np.abs(X), y, pipe, repeats=3, seed=5, classes=order)
    correct = np.zeros(3)
    conf = np.zeros((4, 4), dtype=np.int64)
    splits = RepeatedStratifiedKFold(n_splits=4, n_repeats=3, random_state=5).split(np.abs(X), y)
    for i, (train, test) in enumerate(splits):
        pred = clone(pipe).fit(np.abs(X)[train], y[train]).predict(np.abs(X)[test])
        correct[i // 4] += np.sum(pred == y[test])
        conf += confusion_matrix(y[test], pred, labels=order)
    assert 0 < np.trace(conf) < conf.sum()  # some errors, so the comparison means something
    assert got.accuracies.tolist() == (correct / len(y)).tolist()
    assert got.confusion.tolist() == conf.tolist()


def test_evaluate_in_two_processes_gives_the_same_report() -> None:
    from recognition import features, report

    rng = np.random.default_rng(3)
    names = [f"o{i}" for i in range(4)]
    n = 32
    centers = rng.normal(0, 3, (4, len(features.ALL_NAMES)))
    X = np.abs(centers[np.arange(n) % 4] + rng.normal(0, 1, (n, len(features.ALL_NAMES))))
    table = report.FeatureTable([names[i % 4] for i in range(n)], ["hard"] * n, list(range(n)), [""] * n, X)
    seen: list[tuple[int, int]] = []
    kw = {"repeats": 2, "gmm_repeats": 1, "sets": ("MP", "CSSF"), "mp_subsets": False}
    one = report.evaluate(table, jobs=1, **kw)  # type: ignore[arg-type]
    two = report.evaluate(table, jobs=2, progress=lambda d, t: seen.append((d, t)), **kw)  # type: ignore[arg-type]
    assert report.to_dict(one) == report.to_dict(two)
    assert seen[0][0] == 0 and seen[-1][0] == seen[-1][1] == 2 * 2 + 1 * 2
