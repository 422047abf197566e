"""The hot-path shortcuts of issue 11 give the same numbers as the code they replace.

Each fast path is compared with the public, separately tested API it stands for, on inputs
that exercise every branch (dropped samples, contact on and off, a divergence)."""

from __future__ import annotations

import math

import numpy as np

from estimation.dekf import DualEKF
from estimation.params import DekfParams


def _inputs(rng: np.random.Generator, n: int) -> list[tuple[float, float, float, float, float, bool]]:
    """(u⊥, u∥, x⊥, x∥, f⊥, contact) per period: an indentation-like sinusoid with noise."""
    kap, dd, f0, w = 900.0, 12.0, 0.4, 11.0
    rows = []
    for i in range(n):
        t = i * 1e-3
        x = 0.01 * math.sin(w * t) + 1e-6 * rng.standard_normal()
        v = 0.01 * w * math.cos(w * t)
        f = f0 + kap * x + dd * v + 0.02 * rng.standard_normal()
        rows.append((float(rng.normal(0, 5)), float(rng.normal(0, 2)), x, 1e-3 * t, f, bool(rng.random() < 0.8)))
    return rows


def test_dekf_period_is_predict_then_the_fresh_updates_bit_for_bit() -> None:
    """``DualEKF.period`` (the loop's one call per cycle) equals predict, update_position when
    the positions are fresh and update_force when the force is: every float the same."""
    rng = np.random.default_rng(7)
    rows = _inputs(rng, 1500)
    pos_fresh = (rng.random(len(rows)) > 0.2).tolist()
    force_fresh = (rng.random(len(rows)) > 0.3).tolist()
    a, b = DualEKF(DekfParams(bilateral=False)), DualEKF(DekfParams(bilateral=False))
    for (un, ut, x, xt, f, contact), pf, ff in zip(rows, pos_fresh, force_fresh, strict=True):
        assert a.period(un, ut, f, contact, x if pf else None, xt, f if ff else None)
        b.predict(un, ut, f, contact)
        if pf:
            b.update_position(x, xt)
        if ff:
            b.update_force(f)
    assert a.healthy and b.healthy
    assert a.xi + a.theta == b.xi + b.theta
    assert a.p_xi() == b.p_xi() and a.p_theta() == b.p_theta()
    assert a.steps == b.steps == len(rows)
    assert a.in_contact == b.in_contact


def test_dekf_period_catches_a_divergence_in_an_update() -> None:
    """A NaN position: the period is refused, the filter stops and keeps the estimate from
    before that period (as ``step`` does), and further periods are ignored."""
    f = DualEKF(DekfParams(bilateral=False))
    for un, ut, x, xt, fn, contact in _inputs(np.random.default_rng(1), 50):
        assert f.period(un, ut, fn, contact, x, xt, fn)
    before = f.xi + f.theta
    assert not f.period(0.0, 0.0, 1.0, True, math.nan, 0.0, 1.0)
    assert not f.healthy and "non-finite" in f.fault_reason
    assert f.xi + f.theta == before and f.steps == 50
    assert not f.period(0.0, 0.0, 1.0, True, 0.0, 0.0, 1.0)
    assert f.steps == 50


def test_kinematics_with_the_normal_along_the_carriage_y_axis() -> None:
    """⊥ = −y, ∥ = +x (the branch the default config does not take), by hand from p = J q,
    J = (r/2)[[1, 1], [1, −1]]: q = (1, −1) rad moves the carriage r along +y, q = (1, 1)
    r along +x; a force along ⊥ = −y needs τ = Jᵀ (0, −1) = (r/2)(−1, 1)."""
    from hman_driver.config.schema import DriveNodeConfig, DrivesConfig, KinematicsConfig
    from hman_driver.kinematics import HManKinematics

    r = 0.02
    drives = DrivesConfig(nodes=(DriveNodeConfig("a", 1, 1), DriveNodeConfig("b", 2, 1)))
    kin = HManKinematics(KinematicsConfig(r, "-y", "+x"), drives)
    assert kin.forward(1.0, -1.0) == (-r, 0.0)
    assert kin.forward(1.0, 1.0) == (0.0, r)
    assert kin.inverse(-r, 0.0) == (1.0, -1.0)
    assert kin.forces_to_torques(1.0, 0.0) == (-r / 2, r / 2)
    assert kin.torques_to_forces(-r / 2, r / 2) == (1.0, 0.0)
