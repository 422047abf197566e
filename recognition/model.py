"""A trained recogniser as data: the Gaussian Naive Bayes of the paper's §V in a JSON file.

``hman recognise fit DIR -o MODEL`` fits :func:`recognition.classify.nb_pipeline` on every
completed trial of a campaign and writes its parameters — classes, priors, per-class means and
variances, the standardisation (mean, scale) and the feature names — with a format name and
version. No pickle: the file is read with :func:`json.load` and checked, never executed.

For CSSF the fitted pipeline is min-max → χ² (4 of 35) → standardise → NB. The χ² step only
picks columns, and min-max followed by standardisation is one affine map per column, so the
model stores the 4 picked names and the composed (mean, scale) in the features' own units: the
same posterior with one standardisation (a test checks it against ``predict_proba``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.naive_bayes import GaussianNB
from sklearn.pipeline import Pipeline

from . import classify
from .features import ALL_NAMES, FEATURE_SETS, MP_NAMES

FORMAT = "hman-recognition-model"
FORMAT_VERSION = 1
# MP feature → the name of the same number in a trial's closing estimates (realtime.trial.summarize)
MP_ESTIMATES: dict[str, str] = {
    "psi": "restitution",
    "kappa": "stiffness",
    "d": "viscosity",
    "mu": "friction",
}


class ModelError(ValueError):
    """A model file that cannot be used; ``str()`` is one line naming the file and what is wrong."""


@dataclass(frozen=True)
class Prediction:
    """The most probable object, its posterior, and the runner-up (None with one class)."""

    object: str
    posterior: float
    runner_up: str | None
    runner_up_posterior: float
    posteriors: dict[str, float]

    def line(self) -> str:
        head = f"{self.object} (posterior {self.posterior:.3f})"
        if self.runner_up is None:
            return head
        return head + f"; runner-up {self.runner_up} ({self.runner_up_posterior:.3f})"

    def as_dict(self) -> dict[str, Any]:
        return {
            "object": self.object,
            "posterior": self.posterior,
            "runner_up": self.runner_up,
            "runner_up_posterior": self.runner_up_posterior,
            "posteriors": self.posteriors,
        }


@dataclass(frozen=True)
class Model:
    """Standardisation + Gaussian NB over named features (the arrays are per feature / class)."""

    feature_set: str
    features: tuple[str, ...]
    classes: tuple[str, ...]
    priors: np.ndarray  # (classes,)
    means: np.ndarray  # (classes, features), standardised units
    variances: np.ndarray  # (classes, features), standardised units, var_smoothing included
    scaler_mean: np.ndarray  # (features,), the features' units
    scaler_scale: np.ndarray  # (features,)
    trained_on: Mapping[str, Any]

    def standardise(self, X: np.ndarray) -> np.ndarray:
        return (np.asarray(X, dtype=float) - self.scaler_mean) / self.scaler_scale

    def posteriors(self, X: np.ndarray) -> np.ndarray:
        """P(class | x) for each row of ``X`` (columns in :attr:`features` order): Gaussian NB's
        log prior + Σ log N(z; θ, σ²), normalised (log-sum-exp) — sklearn's own formula."""
        Z = np.atleast_2d(self.standardise(X))
        log_norm = -0.5 * np.sum(np.log(2.0 * np.pi * self.variances), axis=1)  # (classes,)
        sq = ((Z[:, None, :] - self.means[None, :, :]) ** 2 / self.variances[None, :, :]).sum(axis=2)
        jll = np.log(self.priors)[None, :] + log_norm[None, :] - 0.5 * sq
        jll -= jll.max(axis=1, keepdims=True)
        p = np.exp(jll)
        return p / p.sum(axis=1, keepdims=True)

    def predict(self, values: Mapping[str, float], source: str = "") -> Prediction:
        """The prediction for one trial's features by name; ModelError naming the missing or
        non-finite feature (e.g. a tap that gave no ψ̂)."""
        where = f"{source}: " if source else ""
        missing = [n for n in self.features if n not in values]
        if missing:
            raise ModelError(
                f"{where}no feature {', '.join(missing)} (the model needs {', '.join(self.features)})"
            )
        x = np.array([float(values[n]) for n in self.features])
        bad = [n for n, v in zip(self.features, x, strict=True) if not math.isfinite(v)]
        if bad:
            raise ModelError(f"{where}feature {', '.join(bad)} is not finite: cannot predict")
        p = self.posteriors(x[None, :])[0]
        order = np.argsort(-p, kind="stable")
        second = order[1] if len(order) > 1 else None
        return Prediction(
            object=self.classes[order[0]],
            posterior=float(p[order[0]]),
            runner_up=self.classes[second] if second is not None else None,
            runner_up_posterior=float(p[second]) if second is not None else 0.0,
            posteriors={c: float(v) for c, v in zip(self.classes, p, strict=True)},
        )

    def to_estimator(self) -> GaussianNB:
        """The NB part as a scikit-learn GaussianNB (public fitted attributes), on standardised input."""
        nb = GaussianNB()
        nb.classes_ = np.array(self.classes)
        nb.class_prior_ = self.priors.copy()
        nb.theta_ = self.means.copy()
        nb.var_ = self.variances.copy()
        nb.n_features_in_ = len(self.features)
        nb.class_count_ = self.priors * float(self.trained_on.get("trials", 1))
        nb.epsilon_ = 0.0
        return nb

    # -------------------------------------------------------------- the file
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "classifier": "GaussianNB on standardised features (recognition.classify.nb_pipeline)",
            "feature_set": self.feature_set,
            "features": list(self.features),
            "classes": list(self.classes),
            "priors": self.priors.tolist(),
            "means": self.means.tolist(),
            "variances": self.variances.tolist(),
            "scaler": {"mean": self.scaler_mean.tolist(), "scale": self.scaler_scale.tolist()},
            "trained_on": dict(self.trained_on),
        }

    def save(self, path: str | Path) -> Path:
        p = Path(path)
        p.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        return p


def feature_names(spec: str) -> tuple[str, str | None, tuple[str, ...]]:
    """``MP``, ``SF``, ``CSSF``, ``EMP1``, ``EMP2`` or a comma-separated list of feature names →
    (label, χ² k or None, input columns); ValueError naming the unknown ones."""
    key = spec.strip()
    if key.upper() in FEATURE_SETS:
        name = key.upper()
        return name, (classify.CHI2_K if name == "CSSF" else None), FEATURE_SETS[name]
    names = tuple(n.strip() for n in key.split(",") if n.strip())
    bad = [n for n in names if n not in ALL_NAMES]
    if bad or not names:
        raise ValueError(
            f"unknown feature set or feature {', '.join(bad) or repr(spec)}: give one of "
            f"{', '.join(FEATURE_SETS)} or feature names (recognition.features.ALL_NAMES, e.g. {', '.join(MP_NAMES)})"
        )
    return ",".join(names), None, names


def from_pipeline(
    pipe: Pipeline, input_names: Sequence[str], feature_set: str, trained_on: Mapping[str, Any]
) -> Model:
    """The parameters of a fitted :func:`classify.nb_pipeline` as a :class:`Model`."""
    names = list(input_names)
    scale = pipe.named_steps["scale"]
    mean, sd = np.asarray(scale.mean_, dtype=float), np.asarray(scale.scale_, dtype=float)
    if "chi2" in pipe.named_steps:
        keep = pipe.named_steps["chi2"].get_support(indices=True)
        mm = pipe.named_steps["minmax"]
        a, b = mm.scale_[keep], mm.min_[keep]  # x' = a·x + b, then z = (x' − mean)/sd
        names = [names[i] for i in keep]
        mean, sd = (mean - b) / a, sd / a
    nb = pipe.named_steps["nb"]
    return Model(
        feature_set=feature_set,
        features=tuple(names),
        classes=tuple(str(c) for c in nb.classes_),
        priors=np.asarray(nb.class_prior_, dtype=float),
        means=np.asarray(nb.theta_, dtype=float),
        variances=np.asarray(nb.var_, dtype=float),
        scaler_mean=mean,
        scaler_scale=sd,
        trained_on=dict(trained_on),
    )


def fit(
    X: np.ndarray,
    y: Sequence[str],
    input_names: Sequence[str],
    feature_set: str,
    select_k: int | None = None,
    trained_on: Mapping[str, Any] | None = None,
) -> tuple[Model, Pipeline]:
    """Fit the NB pipeline on all rows (finite ones: the caller filters) → (model, pipeline)."""
    pipe = classify.nb_pipeline(select_k).fit(X, np.asarray(y))
    info = {"trials": len(y), **(trained_on or {})}
    return from_pipeline(pipe, input_names, feature_set, info), pipe


def _array(d: Mapping[str, Any], key: str, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        a = np.asarray(d[key], dtype=float)
    except (KeyError, TypeError, ValueError):
        raise ModelError(f"{where}: '{key}' missing or not numbers") from None
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise ModelError(f"{where}: '{key}' must be finite numbers of shape {shape}, got {a.shape}")
    return a


def load(path: str | Path) -> Model:
    """Read and check a model file; ModelError (one line naming the file) if it is not one of
    this format and version, or names features this stack does not compute."""
    p = Path(path)
    where = str(p)
    try:
        d = json.loads(p.read_text())
    except OSError as exc:
        raise ModelError(f"{where}: cannot read: {exc.strerror or exc}") from None
    except (ValueError, UnicodeDecodeError):
        raise ModelError(f"{where}: not a JSON model file (made by `hman recognise fit`)") from None
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise ModelError(f"{where}: not a {FORMAT} file (made by `hman recognise fit`)")
    if d.get("version") != FORMAT_VERSION:
        raise ModelError(
            f"{where}: model format version {d.get('version')!r}; this stack reads version {FORMAT_VERSION} "
            "(refit it with `hman recognise fit`)"
        )
    feats, classes = d.get("features"), d.get("classes")
    if not isinstance(feats, list) or not feats or not all(isinstance(f, str) for f in feats):
        raise ModelError(f"{where}: 'features' must be a list of feature names")
    unknown = [f for f in feats if f not in ALL_NAMES]
    if unknown:
        raise ModelError(
            f"{where}: feature(s) {', '.join(unknown)} are not computed by this stack "
            "(recognition.features.ALL_NAMES); refit the model"
        )
    if not isinstance(classes, list) or len(classes) < 1 or not all(isinstance(c, str) for c in classes):
        raise ModelError(f"{where}: 'classes' must be a list of object names")
    nc, nf = len(classes), len(feats)
    scaler = d.get("scaler") if isinstance(d.get("scaler"), dict) else {}
    priors = _array(d, "priors", (nc,), where)
    variances = _array(d, "variances", (nc, nf), where)
    scale = _array(scaler, "scale", (nf,), where + " scaler")
    if np.any(variances <= 0) or np.any(scale <= 0) or np.any(priors <= 0):
        raise ModelError(f"{where}: priors, variances and scales must be > 0")
    return Model(
        feature_set=str(d.get("feature_set", "")),
        features=tuple(feats),
        classes=tuple(classes),
        priors=priors,
        means=_array(d, "means", (nc, nf), where),
        variances=variances,
        scaler_mean=_array(scaler, "mean", (nf,), where + " scaler"),
        scaler_scale=scale,
        trained_on=d.get("trained_on") if isinstance(d.get("trained_on"), dict) else {},
    )


def mp_from_estimates(estimates: Mapping[str, float]) -> dict[str, float]:
    """MP features from a trial's closing estimates (``hman run --model``: no recording needed)."""
    return {n: float(estimates.get(e, math.nan)) for n, e in MP_ESTIMATES.items()}
