"""The exact Kelvin–Voigt period (sim_backend/physics/linear.py, Plant._linear_contact).

Checked against things the code under test does not compute: scipy's matrix exponential, the
textbook damped-oscillator solution, constant-deceleration sliding, and the plant's own sub-step
integration refined until it converges (the fast path switched off)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.linalg import expm as scipy_expm

from hman_driver.config import PlantConfig
from sim_backend.physics import Plant, SurfaceParams
from sim_backend.physics.linear import expm

DT = 1e-3
X0 = 0.03


def plant_on(kappa: float, d: float, mu: float, *, noise: float = 0.0, drag: float = 0.0, substeps: int = 20,
             fast: bool = True) -> Plant:  # fmt: skip
    cfg = dataclasses.replace(
        PlantConfig(), motor_noise_std_n=noise, viscous_drag_ns_per_m=drag, substeps=substeps
    )
    plant = Plant(cfg, SurfaceParams(X0, kappa, d, mu, 0.5), np.random.default_rng(3))
    if not fast:
        plant._linear_contact = lambda *_: False  # type: ignore[method-assign]
    return plant


@pytest.mark.parametrize(("kappa", "d", "mu", "drag"), [(1.8e5, 30.0, 0.5, 0.0), (300.0, 60.0, 1.2, 2.0)])
def test_expm_matches_scipy(kappa: float, d: float, mu: float, drag: float) -> None:
    a = np.zeros((6, 6))
    a[0, 1], a[1, 0], a[1, 1], a[1, 4] = 1.0, -kappa, -(d + drag), 1.0
    a[2, 0], a[2, 1], a[2, 2], a[2, 5], a[3, 2] = -mu * kappa / 1.5, -mu * d / 1.5, -drag / 1.5, 1 / 1.5, 1.0
    ref = scipy_expm(a * DT)
    np.testing.assert_allclose(expm(a * DT), ref, rtol=1e-12, atol=1e-14 * np.abs(ref).max())
    assert np.array_equal(expm(np.zeros((3, 3))), np.eye(3))


@pytest.mark.parametrize(("kappa", "d"), [(2e4, 50.0), (1.8e5, 5.0), (400.0, 12.0)])
def test_stuck_press_follows_the_damped_oscillator(kappa: float, d: float) -> None:
    """u⊥ held, released 0.5 mm above its equilibrium, stuck along ∥: the textbook solution
    δ(t) = δ* + e^{−ζω t}(A cos ω_d t + B sin ω_d t), all within the fast path."""
    plant = plant_on(kappa, d, 0.8)
    m, u = plant.config.mass_normal_kg, 4.0
    d_eq = u / kappa
    e0 = 0.5 * d_eq
    plant.reset(X0 + d_eq + e0, 0.0)
    plant._step_unilateral = None  # type: ignore[assignment]  # any sub-stepped period would fail
    w = math.sqrt(kappa / m)
    zeta = d / (2.0 * math.sqrt(kappa * m))
    wd = w * math.sqrt(1.0 - zeta * zeta)
    for k in range(1, 301):
        plant.step(u, 0.5, DT)
        t = k * DT
        decay = math.exp(-zeta * w * t)
        b = zeta * w * e0 / wd
        delta = d_eq + decay * (e0 * math.cos(wd * t) + b * math.sin(wd * t))
        v = decay * (-(e0 * zeta * w) * math.cos(wd * t) - e0 * wd * math.sin(wd * t)
                     + b * (-zeta * w * math.sin(wd * t) + wd * math.cos(wd * t)))  # fmt: skip
        assert plant.x_normal - X0 == pytest.approx(delta, rel=1e-9, abs=1e-15)
        assert plant.v_normal == pytest.approx(v, rel=1e-7, abs=1e-12 * w * e0)
        assert plant.f_normal == pytest.approx(kappa * delta + d * v, rel=1e-9)
        assert plant.v_tangential == 0.0 and plant.x_tangential == 0.0
        assert plant.f_tangential == 0.5  # the force that holds it, |u∥| < μ f⊥
        assert plant.in_contact and not plant.impact_phase


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_sliding_at_equilibrium_decelerates_uniformly(direction: float) -> None:
    """f⊥ = u⊥ constant (at rest at its equilibrium): v∥ falls by μ u⊥/m∥ per second exactly."""
    kappa, mu, u = 2e4, 0.6, 3.0
    plant = plant_on(kappa, 20.0, mu)
    mt = plant.config.mass_tangential_kg
    plant.reset(X0 + u / kappa, 0.0, 0.0, direction * 0.2)
    plant._step_unilateral = None  # type: ignore[assignment]
    for k in range(1, 101):
        plant.step(u, 0.2, DT)
        t = k * DT
        a = (0.2 - direction * mu * u) / mt
        assert plant.v_tangential == pytest.approx(direction * 0.2 + a * t, rel=1e-10)
        assert plant.x_tangential == pytest.approx(direction * 0.2 * t + 0.5 * a * t * t, rel=1e-10)
        assert plant.f_tangential == pytest.approx(direction * mu * u, rel=1e-10)
        assert plant.f_normal == pytest.approx(u, rel=1e-10)


def _press_and_slide(plant: Plant) -> np.ndarray:
    """A force-mode press (sine 1…7 N, lifting off once) with a tangential command that sticks,
    breaks away, slides both ways and stops: every transition the fast path must refuse."""
    plant.reset(X0 + 1e-4, 0.0)
    rows = []
    for k in range(600):
        t = k * DT
        u_n = 4.0 + 3.0 * math.sin(30.0 * t) if k < 450 else -2.0  # then pulled away: lift-off
        u_t = 5.0 * math.sin(12.0 * t)
        plant.step(u_n, u_t, DT)
        rows.append((plant.x_normal, plant.v_normal, plant.x_tangential, plant.v_tangential,
                     plant.f_normal, plant.f_tangential, plant.in_contact))  # fmt: skip
    return np.array(rows)


def test_fast_path_converges_with_the_sub_steps_and_refuses_transitions() -> None:
    """Same commands and noise: the plant with the exact period is closer to the converged
    sub-step answer (1000 sub-steps, no fast path; 2e-8 m, 1e-4 N from 20 000) than the 20
    sub-steps it replaces: measured 1.4 µm against 2.3 µm in x⊥, 0.9 mN against 10.6 mN in f⊥.
    What is left comes from the sub-stepped periods (stick/slip, lift-off)."""
    kappa, d, mu = 5e3, 15.0, 0.5
    ref = _press_and_slide(plant_on(kappa, d, mu, noise=0.01, substeps=1000, fast=False))
    old = _press_and_slide(plant_on(kappa, d, mu, noise=0.01, fast=False))
    fast = plant_on(kappa, d, mu, noise=0.01)
    taken: list[bool] = []
    original = fast._linear_contact
    fast._linear_contact = lambda *a: taken.append(original(*a)) or taken[-1]  # type: ignore[method-assign]
    new = _press_and_slide(fast)
    assert 0.5 * len(new) < sum(taken) < len(taken)  # mostly fast, but not everywhere
    assert np.array_equal(new[:, 6], ref[:, 6])  # contact and lift-off on the same periods
    stuck, sliding = ref[:, 3] == 0.0, np.abs(ref[:, 3]) > 1e-3
    assert stuck.sum() > 50 and sliding.sum() > 100  # the scenario really sticks and slides
    err_new = np.abs(new[:, :6] - ref[:, :6]).max(axis=0)
    err_old = np.abs(old[:, :6] - ref[:, :6]).max(axis=0)
    assert (err_new < err_old).all(), (err_new, err_old)  # x⊥, v⊥, x∥, v∥, f⊥, f∥
    assert (err_new[4:] < 0.2 * err_old[4:]).all() and err_new[4] < 2e-3  # the forces, N
