"""The JSON model of `hman recognise fit`: same posteriors as scikit-learn, refused when it does
not fit this stack. Feature tables are built directly (the classifier is under test, not the
recordings)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from recognition import classify, model
from recognition.features import MP_NAMES, SF_NAMES


def table(names, n_per: int = 12, seed: int = 0):  # type: ignore[no-untyped-def]
    """Three objects with well-separated means on wildly different scales (κ̂ ~ 1e5 beside μ̂ ~ 0.5)."""
    rng = np.random.default_rng(seed)
    scales = np.array([10.0 ** (i % 6 - 1) for i in range(len(names))])
    centres = rng.uniform(1.0, 3.0, (3, len(names))) * scales
    X = np.vstack([rng.normal(c, 0.2 * scales, (n_per, len(names))) for c in centres])
    y = np.repeat(["steel", "sponge", "cork"], n_per)
    return X, y


def test_json_posteriors_equal_sklearn_predict_proba(tmp_path: Path) -> None:
    X, y = table(MP_NAMES)
    m, pipe = model.fit(X, y, MP_NAMES, "MP")
    loaded = model.load(m.save(tmp_path / "mp.json"))
    probe = X + np.random.default_rng(9).normal(0, 0.3, X.shape) * X.std(axis=0)  # near the borders too
    expected = pipe.predict_proba(probe)  # columns in pipe.classes_ order
    assert list(loaded.classes) == list(pipe.classes_)
    np.testing.assert_allclose(loaded.posteriors(probe), expected, rtol=1e-9, atol=1e-12)
    # the same parameters in sklearn's own GaussianNB (public attributes) agree as well
    nb = loaded.to_estimator()
    np.testing.assert_allclose(nb.predict_proba(loaded.standardise(probe)), expected, rtol=1e-9, atol=1e-12)
    assert list(nb.predict(loaded.standardise(probe))) == list(pipe.predict(probe))


def test_cssf_model_keeps_the_chi2_picks_and_the_composed_scaling(tmp_path: Path) -> None:
    X, y = table(SF_NAMES, seed=3)
    m, pipe = model.fit(X, y, SF_NAMES, "CSSF", classify.CHI2_K)
    picked = [SF_NAMES[i] for i in pipe.named_steps["chi2"].get_support(indices=True)]
    assert list(m.features) == picked and len(picked) == 4
    loaded = model.load(m.save(tmp_path / "cssf.json"))
    probe = X * 1.05
    cols = [SF_NAMES.index(n) for n in loaded.features]
    np.testing.assert_allclose(
        loaded.posteriors(probe[:, cols]), pipe.predict_proba(probe), rtol=1e-8, atol=1e-12
    )


def test_predict_names_the_object_posterior_and_runner_up() -> None:
    # two objects on one feature, hand-set parameters: x = 0 is steel's mean, 3σ from sponge's
    m = model.Model(
        feature_set="mu",
        features=("mu",),
        classes=("sponge", "steel"),
        priors=np.array([0.5, 0.5]),
        means=np.array([[3.0], [0.0]]),
        variances=np.array([[1.0], [1.0]]),
        scaler_mean=np.array([0.0]),
        scaler_scale=np.array([1.0]),
        trained_on={},
    )
    p = m.predict({"mu": 0.0, "psi": 1.0})
    # by hand: P(sponge)/P(steel) = exp(−9/2) → P(steel) = 1 / (1 + e^−4.5)
    assert p.object == "steel" and p.runner_up == "sponge"
    assert p.posterior == pytest.approx(1 / (1 + np.exp(-4.5)), rel=1e-12)
    assert p.runner_up_posterior == pytest.approx(1 - p.posterior, rel=1e-12)
    assert p.line() == "steel (posterior 0.989); runner-up sponge (0.011)"
    with pytest.raises(model.ModelError, match=r"t\.mcap: feature mu is not finite"):
        m.predict({"mu": float("nan")}, source="t.mcap")
    with pytest.raises(model.ModelError, match="no feature mu"):
        m.predict({"psi": 1.0})


def _saved(tmp_path: Path) -> tuple[Path, dict]:
    X, y = table(MP_NAMES)
    path = model.fit(X, y, MP_NAMES, "MP")[0].save(tmp_path / "m.json")
    return path, json.loads(path.read_text())


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.update(version=2), r"m\.json: model format version 2; this stack reads version 1"),
        (lambda d: d.update(format="pickle"), r"m\.json: not a hman-recognition-model file"),
        (
            lambda d: d["features"].__setitem__(0, "hardness"),
            r"m\.json: feature\(s\) hardness are not computed",
        ),
        (lambda d: d["means"].pop(), r"m\.json: 'means' must be finite numbers of shape \(3, 4\)"),
        (lambda d: d["scaler"].update(scale=[1.0, 0.0, 1.0, 1.0]), r"must be > 0"),
    ],
)
def test_a_model_that_does_not_match_is_refused_in_one_line(tmp_path: Path, edit, message: str) -> None:  # type: ignore[no-untyped-def]
    path, d = _saved(tmp_path)
    edit(d)
    path.write_text(json.dumps(d))
    with pytest.raises(model.ModelError, match=message) as info:
        model.load(path)
    assert "\n" not in str(info.value)


def test_not_json_and_missing_files_are_refused(tmp_path: Path) -> None:
    bad = tmp_path / "m.json"
    bad.write_bytes(b"\x80\x04\x95 a pickle")
    with pytest.raises(model.ModelError, match=r"m\.json: not a JSON model file"):
        model.load(bad)
    with pytest.raises(model.ModelError, match=r"nope\.json: cannot read"):
        model.load(tmp_path / "nope.json")


def test_feature_names_take_a_set_or_a_list() -> None:
    assert model.feature_names("mp") == ("MP", None, MP_NAMES)
    assert model.feature_names("CSSF")[1] == classify.CHI2_K
    assert model.feature_names("kappa, mu") == ("kappa,mu", None, ("kappa", "mu"))
    with pytest.raises(ValueError, match="unknown feature set or feature hardness"):
        model.feature_names("kappa,hardness")


def test_mp_from_the_closing_estimates() -> None:
    est = {"restitution": 0.6, "stiffness": 1e5, "viscosity": 3.0, "friction": 0.4, "rest_force": 1.0}
    assert model.mp_from_estimates(est) == {"psi": 0.6, "kappa": 1e5, "d": 3.0, "mu": 0.4}
