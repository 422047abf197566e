"""Fast DEKF: agreement with the filterpy reference, model algebra, divergence handling."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from estimation import DekfParams, DivergenceLimits, DualEKF, models
from estimation.reference import ReferenceDEKF

ROOT = Path(__file__).resolve().parent.parent


def _random_inputs(rng: np.random.Generator, n: int, dt: float, contact_prob: float):
    """Plausible but arbitrary inputs: sinusoid + ramp + noise, random u, random contact."""
    w = rng.uniform(5.0, 25.0)
    amp = rng.uniform(0.002, 0.02)
    kap, dd, f0 = rng.uniform(100, 3000), rng.uniform(1, 40), rng.uniform(-1, 2)
    vt = rng.uniform(-0.05, 0.05)
    rows = []
    for i in range(n):
        t = i * dt
        x = amp * math.sin(w * t) + 1e-6 * rng.standard_normal()
        v = amp * w * math.cos(w * t)
        xt = vt * t + 1e-6 * rng.standard_normal()
        f = f0 + kap * x + dd * v + 0.02 * rng.standard_normal()
        rows.append(
            (
                float(rng.normal(0.0, 5.0)),
                float(rng.normal(0.0, 2.0)),
                x,
                xt,
                f,
                bool(rng.random() < contact_prob),
            )
        )
    return rows


def _compare(params: DekfParams, rows) -> tuple[float, float]:
    """Run both filters; return worst relative error on estimates and on covariances.

    Estimates are compared relative to each component's largest magnitude over the run: a
    plain |a − b| / |b| is meaningless when a component (μ̂, F̂0 in a transient) crosses zero.
    """
    fast = DualEKF(params)
    ref = ReferenceDEKF(params)
    err = np.zeros(8)
    mag = np.full(8, 1e-300)
    worst_cov = 0.0
    for row in rows:
        assert fast.step(*row), fast.fault_reason
        ref.step(*row)
        a = np.array(fast.xi + fast.theta)
        b = np.concatenate([ref.xi, ref.theta])
        err = np.maximum(err, np.abs(a - b))
        mag = np.maximum(mag, np.abs(b))
        for pa, pb in ((np.array(fast.p_xi()), ref.p_xi), (np.array(fast.p_theta()), ref.p_theta)):
            # Scale-free: error of each entry relative to sqrt(P_ii P_jj).
            scale = np.sqrt(np.outer(np.diag(pb), np.diag(pb)))
            worst_cov = max(worst_cov, float(np.max(np.abs(pa - pb) / scale)))
        assert fast.force_normal == pytest.approx(ref.force_normal, rel=1e-9, abs=1e-9)
    return float(np.max(err / mag)), worst_cov


@pytest.mark.parametrize("bilateral", [True, False])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fast_matches_filterpy_reference(bilateral: bool, seed: int) -> None:
    rng = np.random.default_rng(seed)
    params = DekfParams(
        mass_normal=rng.uniform(0.5, 3.0),
        mass_tangential=rng.uniform(0.5, 3.0),
        bilateral=bilateral,
        xi0=(0.0, 0.1, 0.0, 0.01, 0.3),
        theta0=(0.5, 800.0, 5.0),
    )
    rows = _random_inputs(rng, 1500, params.dt, contact_prob=0.8)
    worst_est, worst_cov = _compare(params, rows)
    assert worst_est < 1e-9
    assert worst_cov < 1e-8


def test_theta_state_noise_matches_reference_and_matters() -> None:
    """R_θ + κ̂² P_x⊥ (the default) against the reference's explicit
    ``models.measurement_noise_theta``, on a stiff θ̂ where the term dominates R_θ; False is the
    plain dual EKF (R_θ alone) and gives a different θ̂."""
    rng = np.random.default_rng(7)
    kw = dict(theta0=(0.5, 1.0e5, 50.0), p_theta0=(1.0, 1.0e8, 100.0), r_xi=(1e-10, 1e-12))
    rows = _random_inputs(rng, 1000, 1e-3, contact_prob=0.9)
    theta = {}
    for flag in (True, False):
        params = DekfParams(theta_state_noise=flag, **kw)
        worst_est, worst_cov = _compare(params, rows)
        assert worst_est < 1e-9
        assert worst_cov < 1e-8
        f = DualEKF(params)
        for row in rows:
            f.step(*row)
        theta[flag] = f.theta
    assert DekfParams(**kw).theta_state_noise
    assert abs(theta[True][1] - theta[False][1]) > 1.0
    # the term itself: κ̂² P_x⊥x⊥ added to R_θ
    p = DekfParams(**kw)
    r = models.measurement_noise_theta(p, np.array([0.0, 2.0e5, 30.0]), np.diag([1e-12, 1e-6, 1, 1, 1]))
    assert r[0, 0] == pytest.approx(p.r_theta + 4e10 * 1e-12)
    p0 = DekfParams(theta_state_noise=False, **kw)
    assert models.measurement_noise_theta(p0, np.zeros(3), np.eye(5))[0, 0] == p0.r_theta


def _compare_stepwise(params: DekfParams, rows) -> tuple[float, float]:
    """Follow the reference; before every step load its state into the fast filter.

    Compares the one-step maps, so round-off cannot accumulate: along a trajectory whose ẋ∥
    hovers inside the friction band the problem is ill-conditioned (the filterpy reference
    then drifts from *itself* by several % after a 1-ulp change of one input), and only a
    per-step comparison is meaningful there.
    """
    fast = DualEKF(params)
    ref = ReferenceDEKF(params)
    worst_est = 0.0
    worst_cov = 0.0
    for row in rows:
        fast.load_state(ref.xi, ref.p_xi, ref.theta, ref.p_theta)
        assert fast.step(*row), fast.fault_reason
        ref.step(*row)
        a = np.array(fast.xi + fast.theta)
        b = np.concatenate([ref.xi, ref.theta])
        # Relative to each component, floored at a scale that is round-off for its unit.
        floor = np.array([1e-6, 1e-4, 1e-6, 1e-4, 1e-4, 1e-4, 1e-2, 1e-4])
        worst_est = max(worst_est, float(np.max(np.abs(a - b) / np.maximum(np.abs(b), floor))))
        for pa, pb in ((np.array(fast.p_xi()), ref.p_xi), (np.array(fast.p_theta()), ref.p_theta)):
            scale = np.sqrt(np.outer(np.diag(pb), np.diag(pb)))
            worst_cov = max(worst_cov, float(np.max(np.abs(pa - pb) / scale)))
    return worst_est, worst_cov


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    veps=st.floats(1e-4, 1e-1),
    q_scale=st.floats(1e-2, 1e2),
    bilateral=st.booleans(),
)
def test_fast_matches_reference_with_full_matrices(
    seed: int, veps: float, q_scale: float, bilateral: bool
) -> None:
    """Full (block-diagonal) P_ξ0 / Q_ξ, full P_θ0 / Q_θ, random R and friction band: the fast
    step is the reference's step."""
    rng = np.random.default_rng(seed)

    def spd(n: int, scale: float) -> np.ndarray:
        m = rng.normal(size=(n, n))
        return scale * (m @ m.T + n * np.eye(n))

    p_xi0 = np.zeros((5, 5))
    p_xi0[:2, :2] = spd(2, 1.0)
    p_xi0[2:, 2:] = spd(3, 1.0)
    q_xi = np.zeros((5, 5))
    q_xi[:2, :2] = spd(2, 1e-8 * q_scale)
    q_xi[2:, 2:] = spd(3, 1e-8 * q_scale)
    params = DekfParams(
        p_xi0=p_xi0,
        q_xi=q_xi,
        p_theta0=spd(3, 2.0),
        q_theta=spd(3, 1e-4 * q_scale),
        r_xi=(rng.uniform(1e-12, 1e-8), rng.uniform(1e-12, 1e-8)),
        r_theta=rng.uniform(1e-4, 1e-2),
        friction_velocity_eps=veps,
        bilateral=bilateral,
    )
    rows = _random_inputs(rng, 300, params.dt, contact_prob=0.7)
    worst_est, worst_cov = _compare_stepwise(params, rows)
    assert worst_est < 1e-9
    assert worst_cov < 1e-8


def test_load_state_validates_and_restarts() -> None:
    f = DualEKF(DekfParams(bilateral=True))
    _run_some(f, 20)
    pxi = np.diag([1e-10, 1e-6, 1e-10, 1e-6, 1e-3])
    f.load_state((0.001, 0.0, 0.0, 0.01, 0.5), pxi, (1.0, 900.0, 9.0), np.eye(3))
    assert f.xi == (0.001, 0.0, 0.0, 0.01, 0.5) and f.theta == (1.0, 900.0, 9.0)
    assert f.steps == 0 and f.healthy
    assert f.p_xi_diag == pytest.approx(np.diag(pxi).tolist())
    coupled = pxi.copy()
    coupled[1, 3] = coupled[3, 1] = 1e-8
    with pytest.raises(ValueError, match="couples"):
        f.load_state(f.xi, coupled, f.theta, np.eye(3))
    with pytest.raises(ValueError, match="positive definite"):
        f.load_state(f.xi, pxi, f.theta, -np.eye(3))
    with pytest.raises(ValueError):
        f.load_state((0.0, math.nan, 0.0, 0.0, 0.0), pxi, f.theta, np.eye(3))


@pytest.mark.parametrize(
    ("v_t", "mu"),
    [
        (0.003, 0.7),  # inside the friction band: implicit friction step
        (0.05, 0.7),  # sliding: plain Euler
        (-0.002, 1.3),
        (0.003, -0.2),  # transient negative μ̂: explicit branch
    ],
)
def test_jacobian_matches_finite_differences(v_t: float, mu: float) -> None:
    params = DekfParams(friction_velocity_eps=0.01)
    rng = np.random.default_rng(3)
    for contact in (True, False):
        xi = np.array([0.004, -0.05, 0.02, v_t, mu])
        theta = np.array([0.8, 900.0, 12.0])
        load = 3.0 if contact else 0.0
        u = np.array([1.5, -0.4])
        a = models.jacobian_a(xi, theta, load, contact, params, u)
        num = np.zeros((5, 5))
        for j in range(5):
            h = 1e-7 * max(1.0, abs(xi[j]))
            e = np.zeros(5)
            e[j] = h
            fp = models.transition(xi + e, u, theta, load, contact, params)
            fm = models.transition(xi - e, u, theta, load, contact, params)
            num[:, j] = (fp - fm) / (2 * h)
        np.testing.assert_allclose(a, num, rtol=1e-6, atol=1e-9)
        bmat = models.jacobian_b(params, xi, load, theta, contact)
        du = rng.normal(size=2) * 1e-6
        lin = models.transition(xi, u + du, theta, load, contact, params) - models.transition(
            xi, u, theta, load, contact, params
        )
        np.testing.assert_allclose(lin, bmat @ du, rtol=1e-5, atol=1e-18)
    # B: u⊥ acts on ẋ⊥, u∥ on ẋ∥ (the printed B has its columns swapped).
    bmat = models.jacobian_b(params)
    assert bmat[1, 0] > 0 and bmat[3, 1] > 0 and bmat[1, 1] == 0 and bmat[3, 0] == 0


def _exact_normal_step(xi, u: float, theta, params: DekfParams, dt: float) -> np.ndarray:
    """Exact solution of m ẍ = u − F0 − κx − dẋ over dt with u held (matrix exponential)."""
    from scipy.linalg import expm

    m = params.mass_normal
    f0, kap, d = theta
    a = np.array([[0.0, 1.0, 0.0], [-kap / m, -d / m, (u - f0) / m], [0.0, 0.0, 0.0]])
    return (expm(a * dt) @ np.array([xi[0], xi[1], 1.0]))[:2]


def test_discretisation_is_second_order() -> None:
    """The normal step is the trapezoidal rule with x' = x + Δ(v + v')/2: local error O(Δ³)
    against the exact ZOH solution (explicit Euler's is O(Δ²), whose Δ/2 velocity lead biased
    κ̂ by d Δ ω²/2), and a free mass under a constant force is integrated exactly."""
    theta = np.array([0.8, 900.0, 12.0])
    xi = np.array([0.004, -0.05, 0.02, 0.03, 0.5])
    u = np.array([1.5, -0.4])
    errs = []
    for dt in (1e-3, 5e-4):
        params = DekfParams(dt=dt)
        nxt = models.transition(xi, u, theta, 0.0, True, params)[:2]
        exact = _exact_normal_step(xi, u[0], theta, params, dt)
        errs.append(np.abs(nxt - exact))
    ratio = errs[0] / errs[1]
    assert np.all(ratio > 6.0) and np.all(ratio < 10.0)  # 8 = 2³
    # At 1 kHz: 6 nm and 9e-8 m/s; Euler's position step is off by Δ²|ẍ|/2 ≈ 1.2 µm here.
    assert errs[0][0] < 1e-8 and errs[0][1] < 2e-7
    # Out of contact / no load: constant acceleration, x' = x + Δv + Δ²u/(2m) to round-off.
    params = DekfParams(mass_normal=2.0, mass_tangential=0.5)
    dt = params.dt
    nxt = models.transition(xi, u, theta, 0.0, False, params)
    assert nxt[0] == pytest.approx(xi[0] + dt * xi[1] + dt**2 * u[0] / 4.0, rel=1e-14)
    assert nxt[1] == pytest.approx(xi[1] + dt * u[0] / 2.0, rel=1e-14)
    assert nxt[2] == pytest.approx(xi[2] + dt * xi[3] + dt**2 * u[1], rel=1e-14)
    assert nxt[3] == pytest.approx(xi[3] + 2.0 * dt * u[1], rel=1e-14)


def test_friction_opposes_sliding() -> None:
    """With u∥ = 0, friction decelerates a sliding finger in either direction."""
    params = DekfParams()
    theta = np.array([1.0, 1000.0, 10.0])
    for v in (0.05, -0.05):
        xi = np.array([0.0, 0.0, 0.0, v, 0.5])
        nxt = models.transition(xi, np.zeros(2), theta, 5.0, True, params)
        assert abs(nxt[3]) < abs(v)
        assert math.copysign(1.0, nxt[3]) == math.copysign(1.0, v)
    # Row 4 of A carries −Δ n s(ẋ∥)/m∥ in the μ column: Δ and the sign the printed A lacks.
    a = models.jacobian_a(np.array([0, 0, 0, 0.05, 0.5]), theta, 5.0, True, params)
    assert a[3, 4] == pytest.approx(-params.dt * 5.0 * math.tanh(50.0) / params.mass_tangential)


def test_force_estimates_follow_the_model() -> None:
    params = DekfParams(bilateral=False)
    f = DualEKF(params)
    rows = _random_inputs(np.random.default_rng(5), 400, params.dt, contact_prob=1.0)
    for row in rows:
        f.step(*row)
    f0, k, d = f.theta
    x, v, _, vt, mu = f.xi
    assert f.force_normal == pytest.approx(f0 + k * x + d * v)
    assert f.force_tangential == pytest.approx(
        mu * abs(f.force_normal) * math.tanh(vt / params.friction_velocity_eps)
    )
    est = f.estimate()
    assert est.kappa == k and est.mu == mu and est.healthy
    # Out of contact (unilateral) the model force is zero and θ is frozen.
    theta_before = f.theta
    pth_before = f.p_theta_diag
    for row in rows[:50]:
        f.step(*row[:5], False)
    assert f.force_normal == 0.0 and f.force_tangential == 0.0
    assert f.theta == theta_before
    assert f.p_theta_diag == pth_before


def test_unilateral_out_of_contact_freezes_mu_and_ignores_force() -> None:
    params = DekfParams(bilateral=False)
    f = DualEKF(params)
    mu_var0 = f.p_xi_diag[4]
    for i in range(200):
        # f_normal_meas is garbage (NaN) but unused out of contact.
        assert f.step(0.1, 0.2, 1e-4 * i, 2e-4 * i, math.nan, False)
    assert f.p_xi_diag[4] == pytest.approx(mu_var0)
    assert f.mu == params.xi0[4]
    assert f.healthy


def test_outputs_are_python_floats() -> None:
    """numpy scalars in → Python floats out (keeps the hot path in fast float arithmetic)."""
    f = DualEKF(DekfParams(bilateral=True))
    f.step(np.float64(1.0), np.float64(0.1), np.float64(1e-3), np.float64(0.0), np.float64(2.0))
    assert all(type(v) is float for v in f.xi + f.theta + f.p_xi_diag + f.p_theta_diag)


# --------------------------------------------------------------------------- divergence


def _run_some(f: DualEKF, n: int = 200) -> None:
    for row in _random_inputs(np.random.default_rng(7), n, f.params.dt, contact_prob=1.0):
        assert f.step(*row)


def _all_finite(f: DualEKF) -> bool:
    vals = (
        f.xi
        + f.theta
        + f.p_xi_diag
        + f.p_theta_diag
        + (f.force_normal, f.force_tangential, f.mu, f.kappa, f.d, f.f0)
    )
    return all(math.isfinite(v) for v in vals)


@pytest.mark.parametrize(
    "bad",
    [
        (math.nan, 0.0, 0.0, 0.0, 1.0),
        (0.0, math.inf, 0.0, 0.0, 1.0),
        (0.0, 0.0, math.nan, 0.0, 1.0),
        (0.0, 0.0, 0.0, -math.inf, 1.0),
        (0.0, 0.0, 0.0, 0.0, math.nan),
        (0.0, 0.0, 1e200, 0.0, 1.0),
        (0.0, 0.0, 0.0, 0.0, 1e300),
        (1e305, 0.0, 0.0, 0.0, 1.0),
    ],
)
def test_bad_inputs_flag_divergence_and_keep_last_good(bad) -> None:
    f = DualEKF(DekfParams(bilateral=True))
    _run_some(f)
    good = (f.xi, f.theta, f.p_xi_diag, f.p_theta_diag, f.force_normal)
    steps = f.steps
    assert f.healthy and f.fault_reason == ""
    assert f.step(*bad, True) is False
    assert not f.healthy
    assert f.fault_reason
    assert (f.xi, f.theta, f.p_xi_diag, f.p_theta_diag, f.force_normal) == good
    assert _all_finite(f)
    # Latched: later good data does not silently resume a diverged filter ...
    assert f.step(0.0, 0.0, 0.0, 0.0, 1.0, True) is False
    assert f.steps == steps and f.xi == good[0]
    # ... until reset().
    f.reset()
    assert f.healthy and f.fault_reason == "" and f.xi == f.params.xi0
    assert f.step(0.0, 0.0, 0.0, 0.0, 1.0, True)


def test_covariance_blow_up_is_detected() -> None:
    # μ has no information while the load is zero; a large random walk on it must trip the
    # variance limit rather than grow without bound.
    params = DekfParams(bilateral=True, q_xi=(1e-12, 1e-7, 1e-12, 1e-7, 5.0), limits=DivergenceLimits(100.0))
    f = DualEKF(params)
    n = 0
    while f.step(0.0, 0.0, 0.0, 0.0, 0.0, True):
        n += 1
        assert n < 1000
    assert "blow-up" in f.fault_reason
    assert f.p_xi_diag[4] <= 100.0
    assert _all_finite(f)


def test_loss_of_positive_definiteness_is_detected() -> None:
    f = DualEKF(DekfParams(bilateral=True))
    _run_some(f, 50)
    # Corrupt P_θ into an indefinite matrix (all diagonals positive, correlations impossible):
    # this is what accumulated round-off would look like, and the checker must catch it.
    s = list(f._s)
    s[17], s[20], s[22] = 1.0, 1.0, 1.0
    s[18], s[19], s[21] = -0.9, -0.9, -0.9
    f._s = tuple(s)
    good_theta = f.theta
    assert f.step(0.0, 0.0, 0.0, 0.0, 1.0, True) is False
    assert "positive definiteness" in f.fault_reason
    assert f.theta == good_theta


def test_state_limits_are_enforced() -> None:
    f = DualEKF(DekfParams(limits=DivergenceLimits(max_abs_velocity=1.0), bilateral=True))
    # A 10 m/s jump between consecutive samples cannot be a real HMan motion.
    assert f.step(0.0, 0.0, 0.0, 0.0, 0.0)
    ok = True
    for _ in range(5):
        ok = f.step(0.0, 0.0, 1.0, 0.0, 0.0)
        if not ok:
            break
    assert not ok
    assert "limits" in f.fault_reason
    assert _all_finite(f)


# --------------------------------------------------------------------------- parameters


def test_params_accept_scalars_diagonals_and_matrices() -> None:
    a = DekfParams(p_xi0=10.0, q_theta=(1e-6, 1e-2, 1e-4))
    b = DekfParams(p_xi0=[10.0] * 5, q_theta=np.diag([1e-6, 1e-2, 1e-4]))
    assert a.p_xi0 == b.p_xi0 and a.q_theta == b.q_theta
    assert a == b and hash(a) == hash(b)
    with pytest.raises(ValueError, match="couples"):
        m = np.eye(5)
        m[0, 3] = m[3, 0] = 0.1
        DekfParams(p_xi0=m)
    with pytest.raises(ValueError, match="symmetric"):
        m = np.eye(3)
        m[0, 1] = 0.5
        DekfParams(p_theta0=m)
    with pytest.raises(ValueError, match="positive definite"):
        DekfParams(p_theta0=(1.0, 0.0, 1.0))
    with pytest.raises(ValueError):
        DekfParams(mass_normal=0.0)
    with pytest.raises(ValueError, match="diagonal"):
        DekfParams(r_xi=[[1e-12, 1e-13], [1e-13, 1e-12]])
    p = DekfParams.paper(bilateral=True)
    assert p.q_xi[0][0] == 2.5e-3 and p.r_theta == 4e-4 and p.p_theta0[1][1] == 5.0


def test_estimation_does_not_import_io_packages() -> None:
    import subprocess
    import sys

    code = (
        "import sys, estimation, estimation.dekf, estimation.restitution, estimation.rls;"
        "bad = [m for m in sys.modules if m.split('.')[0] in "
        "('can', 'realtime', 'sim_backend', 'hman_driver')];"
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == ""


def test_bench_module_runs() -> None:
    spec = importlib.util.spec_from_file_location("bench_dekf", ROOT / "bench" / "bench_dekf.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    r = mod.run(n_steps=300)
    for key in ("fast_median_us", "reference_median_us", "fast_p99_us", "reference_p99_us"):
        assert math.isfinite(r[key]) and r[key] > 0.0
    assert r["fast_healthy"] == 1.0


def test_reopen_friction_resets_only_the_friction_covariance() -> None:
    """P_μμ back to p_xi0[4] (or the given variance), P(x∥, μ) = P(ẋ∥, μ) = 0, nothing else
    moved; μ̂ and ξ̂ are kept; a variance that is not finite and positive is refused."""
    params = DekfParams()
    rng = np.random.default_rng(3)
    rows = _random_inputs(rng, 500, 1e-3, contact_prob=1.0)
    f = DualEKF(params)
    for row in rows:
        f.step(*row)
    before_x, before_p, mu = f.xi, np.array(f.p_xi()), f.mu
    assert before_p[4, 4] < 0.5 * params.p_xi0[4][4]  # learnt something
    f.reopen_friction()
    after = np.array(f.p_xi())
    assert f.mu == mu and f.xi == before_x
    assert after[4, 4] == params.p_xi0[4][4]
    assert after[2, 4] == after[4, 2] == after[3, 4] == after[4, 3] == 0.0
    keep = np.ones((5, 5), bool)
    keep[4, :] = keep[:, 4] = False
    assert np.array_equal(after[keep], before_p[keep])
    f.reopen_friction(0.25)
    assert f.p_xi()[4][4] == 0.25
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="reopen_friction"):
            f.reopen_friction(bad)
    assert f.healthy


def test_reopen_theta_sets_only_the_parameter_covariance() -> None:
    """P_θ becomes exactly the given matrix (diagonal values accepted), θ̂, ξ̂ and P_ξ are kept;
    a matrix that is not symmetric positive definite is refused and changes nothing."""
    rng = np.random.default_rng(4)
    f = DualEKF(DekfParams())
    for row in _random_inputs(rng, 500, 1e-3, contact_prob=1.0):
        f.step(*row)
    xi, pxi, theta = f.xi, f.p_xi(), f.theta
    assert f.p_theta_diag[1] < 0.5 * DekfParams().p_theta0[1][1]  # learnt something
    prior = ((1.0, 0.1, 0.0), (0.1, 4.0e4, 0.0), (0.0, 0.0, 900.0))
    f.reopen_theta(prior)
    assert f.p_theta() == [list(r) for r in prior]
    assert f.theta == theta and f.xi == xi and f.p_xi() == pxi
    f.reopen_theta((2.0, 3.0, 5.0))
    assert f.p_theta() == [[2.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.0, 0.0, 5.0]]
    for bad in ((1.0, -1.0, 1.0), ((1.0, 2.0, 0.0), (2.0, 1.0, 0.0), (0.0, 0.0, 1.0))):
        with pytest.raises(ValueError, match="p_theta"):
            f.reopen_theta(bad)
    assert f.p_theta_diag == (2.0, 3.0, 5.0)
    assert f.healthy


# --------------------------------------------------------------------------- predict / update split


def _feed_split(filt, rows, pos_fresh, force_fresh) -> None:
    """Predict every period, update with what is fresh; a stale cycle's inputs are the last
    fresh ones (what the loop holds over), never the row's own."""
    x_last, f_last = rows[0][2:4], rows[0][4]
    for row, pf, ff in zip(rows, pos_fresh, force_fresh, strict=True):
        if pf:
            x_last = row[2:4]
        if ff:
            f_last = row[4]
        filt.predict(row[0], row[1], f_last, row[5])
        if pf:
            filt.update_position(*x_last)
        if ff:
            filt.update_force(f_last)


@pytest.mark.parametrize("bilateral", [True, False])
@pytest.mark.parametrize("seed", [0, 1])
def test_split_with_dropped_samples_matches_filterpy_reference(bilateral: bool, seed: int) -> None:
    """Drops of positions and forces (independent, 20 % and 30 %): the scalar predict /
    update_position / update_force agree with filterpy's predict / update on the same pattern."""
    rng = np.random.default_rng(10 + seed)
    params = DekfParams(bilateral=bilateral, xi0=(0.0, 0.1, 0.0, 0.01, 0.3), theta0=(0.5, 800.0, 5.0))
    rows = _random_inputs(rng, 1500, params.dt, contact_prob=0.8)
    pos_fresh = (rng.random(len(rows)) > 0.2).tolist()
    force_fresh = (rng.random(len(rows)) > 0.3).tolist()
    fast, ref = DualEKF(params), ReferenceDEKF(params)
    _feed_split(fast, rows, pos_fresh, force_fresh)
    _feed_split(ref, rows, pos_fresh, force_fresh)
    assert fast.healthy, fast.fault_reason
    assert fast.steps == len(rows)  # one step per period, fresh or not
    np.testing.assert_allclose(
        fast.xi + fast.theta, np.concatenate([ref.xi, ref.theta]), rtol=1e-9, atol=1e-12
    )
    np.testing.assert_allclose(np.array(fast.p_theta()), ref.p_theta, rtol=1e-8, atol=1e-15)
    np.testing.assert_allclose(np.array(fast.p_xi()), ref.p_xi, rtol=1e-8, atol=1e-15)


def test_step_is_predict_then_both_updates_bit_for_bit() -> None:
    rows = _random_inputs(np.random.default_rng(3), 500, 1e-3, contact_prob=0.7)
    a, b = DualEKF(DekfParams(bilateral=False)), DualEKF(DekfParams(bilateral=False))
    for r in rows:
        assert a.step(*r)
        assert b.predict(r[0], r[1], r[4], r[5]) and b.update_position(r[2], r[3]) and b.update_force(r[4])
    assert a.xi + a.theta == b.xi + b.theta
    assert a.p_xi() == b.p_xi() and a.p_theta() == b.p_theta()
    assert a.steps == b.steps == len(rows)


def test_predict_only_grows_the_covariance_and_keeps_theta() -> None:
    """No fresh measurement: the time update still runs (P grows by Q), θ̂ stays (random walk)."""
    f = DualEKF(DekfParams(bilateral=True))
    _run_some(f)
    theta, pth, pxi = f.theta, f.p_theta_diag, f.p_xi_diag
    q = f.params.q_theta
    assert f.predict(0.5, 0.1, 2.0)
    assert f.theta == theta
    assert f.p_theta_diag == pytest.approx(tuple(p + q[i][i] for i, p in enumerate(pth)), rel=1e-12)
    assert f.p_xi_diag[0] > pxi[0] and f.p_xi_diag[2] > pxi[2]


def test_divergence_reports_numeric_faults_and_unphysical_parameters() -> None:
    f = DualEKF(DekfParams(bilateral=True))
    _run_some(f)
    f.load_state((*f.xi[:4], 0.5), f.p_xi(), (0.0, 800.0, 1.0), f.p_theta())
    assert f.divergence() is None
    # κ̂ < 0: a surface that would pull the finger in (the filter itself keeps running)
    f.load_state(f.xi, f.p_xi(), (0.0, -5.0, 1.0), f.p_theta())
    d = f.divergence()
    assert d is not None and d.kind == "physical" and "κ̂ = -5" in d.reason
    assert f.healthy
    for mu in (-0.01, 3.01):
        xi = list(f.xi)
        xi[4] = mu
        f.load_state(xi, f.p_xi(), (0.0, 800.0, 1.0), f.p_theta())
        d = f.divergence()
        assert d is not None and d.kind == "physical" and "μ̂" in d.reason
    f.reset()
    assert f.divergence() is None
    assert not f.step(0.0, 0.0, math.nan, 0.0, 1.0)
    d = f.divergence()
    assert d is not None and d.kind == "numeric" and d.reason == f.fault_reason != ""


@pytest.mark.parametrize("in_contact", [True, False])
def test_outputs_are_the_properties_in_one_call(in_contact: bool) -> None:
    f = DualEKF(DekfParams())
    for k in range(50):  # pressing and sliding, so every output is non-zero in contact
        f.period(2.0, 0.5, 1.5, in_contact, 1e-4 * k, 2e-5 * k, 1.5 + 0.01 * k)
    props = (f.x_normal, f.v_normal, f.x_tangential, f.v_tangential, f.force_normal, f.force_tangential)
    assert f.outputs() == props
    assert (props[4] != 0.0) is in_contact and (props[5] != 0.0) is in_contact
