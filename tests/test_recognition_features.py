"""Feature extraction on synthetic signals and trials with known answers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from sklearn.naive_bayes import GaussianNB
from sklearn.pipeline import make_pipeline

from estimation.summary import window_mean
from recognition import features as F
from recognition.dataset import Trial

FS = 1000.0


def sine(freq: float, amp: float = 1.0, seconds: float = 2.0, offset: float = 0.0) -> np.ndarray:
    t = np.arange(round(seconds * FS)) / FS
    return offset + amp * np.sin(2 * np.pi * freq * t)


# ------------------------------------------------------------------ spectra
def test_amplitude_spectrum_of_a_sine_on_a_bin_is_its_amplitude() -> None:
    f, a = F.amplitude_spectrum(sine(50.0, amp=2.5, offset=3.0), FS)
    k = int(np.argmax(a))
    assert f[k] == pytest.approx(50.0)
    assert a[k] == pytest.approx(2.5, rel=1e-9)
    assert a[0] == pytest.approx(0.0, abs=1e-9)  # the mean is removed: it is a feature of its own


@pytest.mark.parametrize(
    ("freq", "band"), [(5.0, 0), (20.0, 0), (50.0, 1), (80.0, 2), (100.0, 2), (250.0, 3)]
)
def test_fft_band_mean_of_a_pure_sine_lands_in_its_band(freq: float, band: int) -> None:
    amp = 2.0
    x = sine(freq, amp=amp)
    means = F.band_means(x, FS)
    assert int(np.argmax(means)) == band
    f, _ = F.amplitude_spectrum(x, FS)
    lo, hi = F.BANDS_HZ[band]
    nbins = int(np.sum((f >= lo) & ((f < hi) if band < 3 else (f <= hi))))
    assert means[band] == pytest.approx(amp / nbins, rel=1e-6)  # one bin holds it all
    others = np.delete(means, band)
    assert np.all(others < 1e-9)


def test_band_edges_follow_the_paper_without_gaps() -> None:
    # a bin at 35.5 Hz (2 s window: 0.5 Hz resolution) belongs to [0, 35] ∪ (35, 36)
    means = F.band_means(sine(35.5), FS)
    assert int(np.argmax(means)) == 0
    means = F.band_means(sine(36.0), FS)
    assert int(np.argmax(means)) == 1
    assert F.BANDS_HZ[-1][1] == FS / 2  # up to Nyquist at 1 kHz


def test_band_power_and_spectral_centroid() -> None:
    p, c = F.band_power(sine(120.0, amp=0.3), FS)
    assert p == pytest.approx(0.3**2 / 2, rel=1e-6)  # Parseval: mean square of the sine
    assert c == pytest.approx(120.0)
    p_low, _ = F.band_power(sine(4.0, amp=0.3), FS)  # below the 10 Hz vibration band
    assert p_low < 1e-12
    two = sine(50.0, amp=1.0) + sine(150.0, amp=1.0)
    assert F.band_power(two, FS)[1] == pytest.approx(100.0)  # equal powers: the middle


# ------------------------------------------------------------------ Hjorth
def test_hjorth_parameters_of_a_sine() -> None:
    w = 2 * np.pi * 7.0
    activity, mobility, complexity = F.hjorth(sine(7.0, amp=1.5, seconds=4.0), FS)
    assert activity == pytest.approx(1.5**2 / 2, rel=1e-6)
    # finite differences: mobility = 2 sin(ω/2fs)·fs, within 0.01 % of ω at 7 Hz
    assert mobility == pytest.approx(w, rel=1e-3)
    assert complexity == pytest.approx(1.0, abs=1e-3)  # a pure tone is the least complex signal


def test_hjorth_parameters_of_white_noise() -> None:
    x = np.random.default_rng(3).normal(0.0, 0.2, 200_000)
    activity, mobility, complexity = F.hjorth(x, FS)
    # var(Δx) = 2σ², var(Δ²x) = 6σ²: mobility √2·fs, complexity √(6/2)/√2 = √1.5
    assert activity == pytest.approx(0.04, rel=0.01)
    assert mobility == pytest.approx(math.sqrt(2) * FS, rel=0.01)
    assert complexity == pytest.approx(math.sqrt(1.5), rel=0.01)


def test_hjorth_of_a_constant_is_not_a_number() -> None:
    a, m, c = F.hjorth(np.ones(100), FS)
    assert a == 0.0 and math.isnan(m) and math.isnan(c)


# ------------------------------------------------------------------ stiffness measures
def test_slope_and_loading_ratio_recover_a_stiffness() -> None:
    x = 0.002 * (1 + sine(8 / (2 * np.pi), seconds=3.0))  # the indentation's 8 rad/s
    f = 1.0 + 2500.0 * x + np.random.default_rng(1).normal(0, 0.01, x.size)
    assert F.slope(x, f) == pytest.approx(2500.0, rel=0.01)
    assert F.loading_ratio(x, f, FS) == pytest.approx(2500.0, rel=0.02)
    assert math.isnan(F.loading_ratio(x[:100], f[:100], FS))  # shorter than two strokes


def test_window_mean_is_the_mean_over_the_end_of_the_window() -> None:
    """estimation.summary.window_mean, which the trial summary and the MP features share: on a
    ramp v = t the mean over [a, b] is (a + b) / 2."""
    t = np.arange(5001) * 1e-3  # 0 … 5 s, 1 ms apart
    assert window_mean(t, t, 0.5, 4.5, 2.0) == pytest.approx(3.5)  # [2.5, 4.5]
    assert window_mean(t, t, 1.0, 2.0, 2.0) == pytest.approx(1.75)  # at most half: [1.5, 2.0]
    assert window_mean(t, t, 0.0, 5.0, 1.0) == pytest.approx(4.5)  # [4.0, 5.0], ends included
    assert math.isnan(window_mean(t, t, 6.0, 7.0, 1.0))  # no sample in the window


# ------------------------------------------------------------------ the sets on a synthetic trial
def synthetic_trial() -> Trial:
    """A trial with piecewise-constant forces: tap (peak 3 N), pressing 2 N ⊥ / 0.5 N ∥,
    sliding 4 N ⊥ / 1.2 N ∥ + a 150 Hz ripple; κ̂, d̂, μ̂ ramps with known window means."""
    n_tap, n_ind, n_sl = 500, 5000, 2000
    seq = ("surface_search", "tap", "indentation", "sliding")
    n = 100 + n_tap + n_ind + n_sl
    t = np.arange(n) * 1e-3
    action = np.concatenate([np.zeros(100), np.ones(n_tap), np.full(n_ind, 2.0), np.full(n_sl, 3.0)])
    fn = np.zeros(n)
    ft = np.zeros(n)
    tap0 = 100
    fn[tap0 + 200] = 3.0
    ind0, sl0 = tap0 + n_tap, tap0 + n_tap + n_ind
    press0 = ind0 + 500  # 'indent' phase starts 0.5 s into the indentation
    fn[press0:sl0] = 2.0
    ft[press0:sl0] = 0.5
    slide0, lift0 = sl0 + 300, sl0 + 1800
    fn[slide0:lift0] = 4.0
    ft[slide0:lift0] = 1.2 + 0.05 * np.sin(2 * np.pi * 150.0 * np.arange(lift0 - slide0) * 1e-3)
    x_n = np.where(fn > 0, 0.03 + fn / 5000.0, 0.03)
    kappa = np.linspace(0.0, 1000.0, n)
    series = {
        "t": t,
        "cycle": np.arange(n, dtype=float),
        "f_n": fn,
        "f_t": ft,
        "x_n": x_n,
        "v_t": np.zeros(n),
        "kappa": kappa,
        "d": np.full(n, 12.0),
        "mu": np.full(n, 0.3),
        "action": action,
    }
    return Trial(
        path=Path("synthetic.mcap"),
        object="thing",
        group="hard",
        trial=0,
        sequence=seq,
        series=series,
        period_s=1e-3,
        actions={
            "surface_search": (0, 100),
            "tap": (100, ind0),
            "indentation": (ind0, sl0),
            "sliding": (sl0, n),
        },
        phases={
            "indentation": [("approach", ind0), ("indent", press0)],
            "sliding": [("press", sl0), ("slide", slide0), ("lift", lift0)],
        },
        psi=0.42,
    )


def test_mp_features_use_the_summary_windows() -> None:
    tr = synthetic_trial()
    mp = F.mp_features(tr)
    t, kappa = tr.series["t"], tr.series["kappa"]
    _, a1 = tr.actions["indentation"]
    sel = (t >= t[a1 - 1] - 2.0) & (t <= t[a1 - 1])  # the last 2 s of the indentation
    assert mp["psi"] == 0.42
    assert mp["kappa"] == pytest.approx(kappa[sel].mean(), rel=1e-12)
    assert mp["d"] == pytest.approx(12.0) and mp["mu"] == pytest.approx(0.3)


def test_sf_features_enumerate_35_known_values() -> None:
    assert len(F.SF_NAMES) == 35 == len(set(F.SF_NAMES))
    sf = F.sf_features(synthetic_trial())
    assert list(sf) == list(F.SF_NAMES)
    assert sf["tap_peak"] == 3.0
    assert sf["mean_fn_pressing"] == pytest.approx(2.0) and sf["std_fn_pressing"] == pytest.approx(0.0)
    assert sf["mean_ft_pressing"] == pytest.approx(0.5)
    assert sf["max_fmag_pressing"] == pytest.approx(math.hypot(2.0, 0.5))
    assert sf["mean_fn_sliding"] == pytest.approx(4.0)
    assert sf["mean_ft_sliding"] == pytest.approx(1.2, abs=1e-3)
    assert sf["std_ft_sliding"] == pytest.approx(0.05 / math.sqrt(2), rel=1e-3)
    # the 150 Hz ripple is the only vibration of the sliding F∥: all of it in 101–500 Hz
    bands = [sf[f"fft_ft_sliding_{b}Hz"] for b in F.BAND_LABELS]
    assert int(np.argmax(bands)) == 3 and max(bands[:3]) < 1e-9


def test_emp_features_on_the_synthetic_trial() -> None:
    tr = synthetic_trial()
    e1, e2 = F.emp1_features(tr), F.emp2_features(tr)
    assert math.isnan(e1["press_stiffness"])  # constant force and depth: no slope to fit
    # F∥ while sliding (after the settle) is the ripple: activity = 0.05²/2, mobility ≈ 2π·150
    assert e1["hjorth_activity"] == pytest.approx(0.05**2 / 2, rel=0.01)
    assert e1["hjorth_mobility"] == pytest.approx(2 * np.pi * 150, rel=0.05)
    assert e2["fishel_fineness"] == pytest.approx(150.0, rel=0.01)
    assert e2["fishel_roughness"] == pytest.approx(math.log10(0.05**2 / 2), abs=0.01)
    assert e2["xu_texture"] == pytest.approx(0.0)


def test_trial_features_transformer_in_a_pipeline() -> None:
    trials = [synthetic_trial(), synthetic_trial()]
    trials[1].psi = 0.8
    tf = F.TrialFeatures("MP")
    X = tf.fit_transform(trials)
    assert X.shape == (2, 4) and list(tf.get_feature_names_out()) == list(F.MP_NAMES)
    model = make_pipeline(F.TrialFeatures(names=["psi"]), GaussianNB()).fit(trials, ["a", "b"])
    assert list(model.predict(trials)) == ["a", "b"]
