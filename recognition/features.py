"""The paper's five feature sets from a recorded trial (docs/recognition.md says what each is).

* **MP** (4): ψ̂ from the tap, κ̂ and d̂ averaged over the last 2 s of the indentation, μ̂ over
  the last 1 s of the sliding — ``estimation.summary``'s windows, as ``realtime.trial.summarize``
  takes them, recomputed from the recorded DEKF trace (so they equal the closing status's estimates).
* **SF** (35): statistics of the raw contact force, see :data:`SF_NAMES`.
* **CSSF** (4): the top 4 of SF by χ² — a selection, made by :func:`recognition.classify`
  inside each training fold; there is no separate extractor.
* **EMP1** (4, Kaboli 2019): pressing stiffness (slope of F⊥ on x⊥) + Hjorth activity,
  mobility, complexity of the sliding tangential force.
* **EMP2** (4, Xu 2013 + Fishel 2012): compliance (ΔF⊥/Δx⊥ of one loading stroke),
  texture (variance of F⊥ while sliding), roughness (log power of the F∥ vibration), fineness
  (its spectral centroid).

Plain functions do the signal processing (tested on synthetic signals with known answers);
:func:`extract` turns a trial into one named vector; :class:`TrialFeatures` is the same as a
scikit-learn transformer over :class:`~recognition.dataset.Trial` objects.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin

from estimation.summary import INDENTATION_LAST_S, SLIDING_LAST_S, window_mean

from .dataset import Trial

# --------------------------------------------------------------------------- windows
# The actions' parts the features look at (phase names are the actions' own, from the events).
PRESSING = ("indentation", "indent")  # the indentation once the finger is in the object
SLIDING = ("sliding", "slide")  # constant-speed sliding, between press and lift
TAP = ("tap", None)
TEXTURE_SETTLE_S = 0.1  # skip the stick-to-slip onset: a step would dominate variance measures
# FFT bands of the paper, in Hz. Its integer edges ([0,35], [36,65], …) leave gaps at a finer
# resolution; a bin f belongs to the band with lo ≤ f < next lo (the last one up to Nyquist).
BANDS_HZ: tuple[tuple[float, float], ...] = ((0.0, 36.0), (36.0, 66.0), (66.0, 101.0), (101.0, 500.0))
BAND_LABELS = ("0-35", "36-65", "66-100", "101-500")
VIBRATION_HZ = (10.0, 500.0)  # Fishel's vibration band: above the sliding's slow force drift
STROKE_S = 0.8  # one loading stroke lies within a period of the paper's 8 rad/s indentation (0.785 s)
INDENT_SETTLE_S = 0.8  # Xu's stroke: after the first period, once the entry transient is over
PRESS_CONTACT_N = 0.3  # pressing samples in contact (the surface search's force threshold)

MP_NAMES: tuple[str, ...] = ("psi", "kappa", "d", "mu")
MP_SYMBOLS = {"psi": "ψ̂", "kappa": "κ̂", "d": "d̂", "mu": "μ̂"}


def _sf_names() -> tuple[str, ...]:
    names: list[str] = []
    for action in ("pressing", "sliding"):
        for sig in ("fn", "ft", "fmag"):
            for stat in ("mean", "max", "std"):
                names.append(f"{stat}_{sig}_{action}")
    names.append("tap_peak")
    for action in ("pressing", "sliding"):
        for sig in ("fn", "ft"):
            for band in BAND_LABELS:
                names.append(f"fft_{sig}_{action}_{band}Hz")
    return tuple(names)


SF_NAMES: tuple[str, ...] = _sf_names()
EMP1_NAMES: tuple[str, ...] = ("press_stiffness", "hjorth_activity", "hjorth_mobility", "hjorth_complexity")
EMP2_NAMES: tuple[str, ...] = ("xu_compliance", "xu_texture", "fishel_roughness", "fishel_fineness")
FEATURE_SETS: dict[str, tuple[str, ...]] = {
    "MP": MP_NAMES,
    "SF": SF_NAMES,
    "CSSF": SF_NAMES,  # the classifier picks 4 of them by χ², inside each training fold
    "EMP1": EMP1_NAMES,
    "EMP2": EMP2_NAMES,
}
ALL_NAMES: tuple[str, ...] = MP_NAMES + SF_NAMES + EMP1_NAMES + EMP2_NAMES
assert len(SF_NAMES) == 35


# --------------------------------------------------------------------------- signal processing
def amplitude_spectrum(x: np.ndarray, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sided amplitude spectrum of ``x`` with its mean removed (the mean is a feature of its
    own): a sine of amplitude A on a bin shows as A. Returns (frequencies, amplitudes)."""
    x = np.asarray(x, dtype=float)
    n = x.size
    if n < 2:
        return np.zeros(0), np.zeros(0)
    amp = np.abs(np.fft.rfft(x - x.mean())) * (2.0 / n)
    amp[0] /= 2.0
    if n % 2 == 0:
        amp[-1] /= 2.0  # the Nyquist bin has no mirror
    return np.fft.rfftfreq(n, 1.0 / fs), amp


def band_means(x: np.ndarray, fs: float, bands: Sequence[tuple[float, float]] = BANDS_HZ) -> np.ndarray:
    """Mean FFT amplitude of ``x`` in each band (lo ≤ f < hi; the last band includes its top)."""
    f, a = amplitude_spectrum(x, fs)
    out = np.full(len(bands), math.nan)
    for i, (lo, hi) in enumerate(bands):
        sel = (f >= lo) & ((f < hi) if i < len(bands) - 1 else (f <= hi))
        if sel.any():
            out[i] = float(a[sel].mean())
    return out


def hjorth(x: np.ndarray, fs: float) -> tuple[float, float, float]:
    """Hjorth (1970) activity var(x), mobility √(var(x′)/var(x)) [1/s], complexity
    mobility(x′)/mobility(x); derivatives by finite differences × fs. For A·sin(ωt): A²/2, ≈ ω, ≈ 1."""
    x = np.asarray(x, dtype=float)
    if x.size < 3:
        return (math.nan,) * 3
    d1 = np.diff(x) * fs
    d2 = np.diff(d1) * fs
    v0, v1, v2 = float(np.var(x)), float(np.var(d1)), float(np.var(d2))
    if v0 <= 0.0 or v1 <= 0.0:
        return v0, math.nan, math.nan
    mobility = math.sqrt(v1 / v0)
    complexity = math.sqrt(v2 / v1) / mobility
    return v0, mobility, complexity


def band_power(x: np.ndarray, fs: float, band: tuple[float, float] = VIBRATION_HZ) -> tuple[float, float]:
    """Power of ``x`` (mean square, Parseval) in ``band`` and the band's spectral centroid [Hz]."""
    x = np.asarray(x, dtype=float)
    n = x.size
    if n < 4:
        return math.nan, math.nan
    spec = np.abs(np.fft.rfft(x - x.mean())) ** 2 / n**2
    spec[1 : (n + 1) // 2] *= 2.0  # one-sided: fold the negative frequencies in
    f = np.fft.rfftfreq(n, 1.0 / fs)
    sel = (f >= band[0]) & (f <= band[1])
    p = float(spec[sel].sum())
    centroid = float((f[sel] * spec[sel]).sum() / p) if p > 0 else math.nan
    return p, centroid


def slope(x: np.ndarray, y: np.ndarray) -> float:
    """Least-squares slope dy/dx."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size < 3 or np.ptp(x) == 0:
        return math.nan
    xc = x - x.mean()
    return float((xc * (y - y.mean())).sum() / (xc * xc).sum())


def loading_ratio(x: np.ndarray, f: np.ndarray, fs: float, stroke_s: float = STROKE_S) -> float:
    """ΔF/Δx of one loading stroke: from the shallowest point of ``x`` in the first ``stroke_s``
    to the deepest in the ``stroke_s`` after it (Xu 2013 reads the force change against the
    finger's displacement while pressing in)."""
    x, f = np.asarray(x, dtype=float), np.asarray(f, dtype=float)
    n = round(stroke_s * fs)
    if x.size < 2 * n or n < 2:
        return math.nan
    i0 = int(np.argmin(x[:n]))
    i1 = i0 + int(np.argmax(x[i0 : i0 + n]))
    dx = float(x[i1] - x[i0])
    return float(f[i1] - f[i0]) / dx if dx > 0 else math.nan


def _stats(x: np.ndarray) -> tuple[float, float, float]:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return (math.nan,) * 3
    return float(x.mean()), float(x.max()), float(x.std())


# --------------------------------------------------------------------------- per trial
def mp_features(tr: Trial) -> dict[str, float]:
    """[ψ̂, κ̂, d̂, μ̂]: the tap's ψ̂, DEKF means over the windows of realtime.trial.summarize."""
    t = tr.series["t"]
    out = {"psi": tr.psi, "kappa": math.nan, "d": math.nan, "mu": math.nan}
    if "indentation" in tr.actions:
        a0, a1 = tr.actions["indentation"]
        t0, t1 = float(t[a0]), float(t[a1 - 1])
        out["kappa"] = window_mean(t, tr.series["kappa"], t0, t1, INDENTATION_LAST_S)
        out["d"] = window_mean(t, tr.series["d"], t0, t1, INDENTATION_LAST_S)
    if "sliding" in tr.actions:
        a0, a1 = tr.actions["sliding"]
        out["mu"] = window_mean(t, tr.series["mu"], float(t[a0]), float(t[a1 - 1]), SLIDING_LAST_S)
    return out


def sf_features(tr: Trial) -> dict[str, float]:
    """The 35 statistical features of :data:`SF_NAMES` from the raw contact force."""
    fs = 1.0 / tr.period_s
    out: dict[str, float] = {}
    win = {"pressing": PRESSING, "sliding": SLIDING}
    sig: dict[tuple[str, str], np.ndarray] = {}
    for action, (name, phase) in win.items():
        fn, ft = tr.column("f_n", name, phase), tr.column("f_t", name, phase)
        sig[action, "fn"], sig[action, "ft"] = fn, ft
        sig[action, "fmag"] = np.hypot(fn, ft)
    for action in win:
        for s in ("fn", "ft", "fmag"):
            mean, mx, std = _stats(sig[action, s])
            out[f"mean_{s}_{action}"], out[f"max_{s}_{action}"], out[f"std_{s}_{action}"] = mean, mx, std
    tap = tr.column("f_n", *TAP)
    tap = tap[np.isfinite(tap)]
    out["tap_peak"] = float(tap.max()) if tap.size else math.nan
    for action in win:
        for s in ("fn", "ft"):
            for label, value in zip(BAND_LABELS, band_means(sig[action, s], fs), strict=True):
                out[f"fft_{s}_{action}_{label}Hz"] = float(value)
    return {k: out[k] for k in SF_NAMES}


def emp1_features(tr: Trial) -> dict[str, float]:
    """Kaboli 2019: one stiffness feature (slope of F⊥ on x⊥ while pressing, in contact) and three
    texture features (Hjorth activity, mobility, complexity of F∥ while sliding)."""
    fs = 1.0 / tr.period_s
    fn, xn = tr.column("f_n", *PRESSING), tr.column("x_n", *PRESSING)
    touching = fn > PRESS_CONTACT_N
    a, m, c = hjorth(tr.column("f_t", *SLIDING, settle_s=TEXTURE_SETTLE_S), fs)
    return {
        "press_stiffness": slope(xn[touching], fn[touching]),
        "hjorth_activity": a,
        "hjorth_mobility": m,
        "hjorth_complexity": c,
    }


def emp2_features(tr: Trial) -> dict[str, float]:
    """Xu 2013 compliance and texture + Fishel 2012 roughness and fineness."""
    fs = 1.0 / tr.period_s
    fn_press = tr.column("f_n", *PRESSING, settle_s=INDENT_SETTLE_S)
    x_press = tr.column("x_n", *PRESSING, settle_s=INDENT_SETTLE_S)
    ft = tr.column("f_t", *SLIDING, settle_s=TEXTURE_SETTLE_S)
    fn_slide = tr.column("f_n", *SLIDING, settle_s=TEXTURE_SETTLE_S)
    power, centroid = band_power(ft, fs)
    return {
        "xu_compliance": loading_ratio(x_press, fn_press, fs),
        "xu_texture": float(np.var(fn_slide)) if fn_slide.size else math.nan,
        "fishel_roughness": math.log10(power) if power > 0 else math.nan,
        "fishel_fineness": centroid,
    }


def extract(tr: Trial) -> dict[str, float]:
    """Every feature of every set, by name (:data:`ALL_NAMES`)."""
    out: dict[str, float] = {}
    out.update(mp_features(tr))
    out.update(sf_features(tr))
    out.update(emp1_features(tr))
    out.update(emp2_features(tr))
    return {k: out[k] for k in ALL_NAMES}


def matrix(rows: Sequence[dict[str, float]], names: Sequence[str]) -> np.ndarray:
    """Feature dicts → an (n trials × n names) array."""
    return np.array([[r.get(n, math.nan) for n in names] for r in rows], dtype=float).reshape(
        len(rows), len(names)
    )


class TrialFeatures(BaseEstimator, TransformerMixin):
    """Trials → the named feature set's columns (stateless; ``set`` in :data:`FEATURE_SETS`,
    or ``names`` for any list of :data:`ALL_NAMES`). Usable as a Pipeline's first step."""

    def __init__(self, set: str = "MP", names: Sequence[str] | None = None) -> None:
        self.set = set
        self.names = names

    def fit(self, trials: Sequence[Trial], y: object = None) -> TrialFeatures:
        return self

    def get_feature_names_out(self, input_features: object = None) -> np.ndarray:
        return np.array(self.names if self.names is not None else FEATURE_SETS[self.set], dtype=object)

    def transform(self, trials: Sequence[Trial]) -> np.ndarray:
        return matrix([extract(t) for t in trials], list(self.get_feature_names_out()))
