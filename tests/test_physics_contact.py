"""Normal contact: Hunt–Crossley impacts hit their restitution, Kelvin–Voigt governs slow contact,
the surface never pulls, the plant is deterministic and the free flight is exact."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hman_driver.config import PlantConfig, load_objects
from sim_backend.physics import (
    Plant,
    SurfaceParams,
    hunt_crossley_lambda,
    hunt_crossley_rebound_ratio,
    hunt_crossley_x,
)

DT = 1e-3
X0 = 0.03


def quiet_config(**kw: float) -> PlantConfig:
    """The default plant without motor noise (exact rebound measurements)."""
    return dataclasses.replace(PlantConfig(), motor_noise_std_n=0.0, **kw)


def surface(kappa: float, e: float, d: float = 10.0, mu: float = 0.5) -> SurfaceParams:
    return SurfaceParams(X0, kappa, d, mu, e)


def free_tap(plant: Plant, v_in: float, max_periods: int = 5000) -> tuple[float, int]:
    """Start just off the surface at ``v_in`` with u = 0; return (v_out/v_in, periods in contact)."""
    # Start a fraction of a period away so the touch-down falls inside a period, not on its edge.
    plant.reset(X0 - 0.37 * v_in * DT, v_in)
    in_contact = 0
    for _ in range(max_periods):
        plant.step(0.0, 0.0, DT)
        in_contact += plant.in_contact
        if plant.impact_count and not plant.in_contact and plant.v_normal < 0.0:
            return -plant.v_normal / v_in, in_contact
    raise AssertionError("no rebound")


# ------------------------------------------------------------------ the Hunt–Crossley relation


@settings(deadline=None)  # the first example imports scipy.optimize: seconds on a loaded machine
@given(st.floats(min_value=0.01, max_value=0.99))
def test_hc_solution_satisfies_the_exact_relation(e: float) -> None:
    x = hunt_crossley_x(e)
    assert 0.0 < x <= 1.0 / e  # for tiny e, 1 − e·x underflows: x rounds to 1/e
    # Independent inverse: the rebound ratio of the relation at this x is e again.
    assert hunt_crossley_rebound_ratio(x) == pytest.approx(e, rel=1e-9)


def test_classic_formula_is_only_the_high_e_limit() -> None:
    for e in (0.95, 0.99):
        assert hunt_crossley_x(e) == pytest.approx(1.5 * (1 - e), rel=0.1)
    # At low e the classic λ = 3(1−e)κ/(2v) is several times too small.
    assert hunt_crossley_x(0.1) > 5 * 1.5 * (1 - 0.1)


def test_lambda_scales_with_stiffness_over_speed() -> None:
    lam = hunt_crossley_lambda(1000.0, 0.5, 0.1)
    assert hunt_crossley_lambda(2000.0, 0.5, 0.1) == pytest.approx(2 * lam)
    assert hunt_crossley_lambda(1000.0, 0.5, 0.2) == pytest.approx(lam / 2)
    with pytest.raises(ValueError):
        hunt_crossley_lambda(1000.0, 0.5, 0.0)


# ------------------------------------------------------------------ free taps


@pytest.mark.parametrize("kappa", [300.0, 2e4, 2e5])
@pytest.mark.parametrize("e", [0.1, 0.3, 0.5, 0.8])
@pytest.mark.parametrize("v_in", [0.03, 0.1, 0.4])
def test_free_tap_rebounds_with_target_restitution(kappa: float, e: float, v_in: float) -> None:
    plant = Plant(quiet_config(), surface(kappa, e), np.random.default_rng(0))
    ratio, _ = free_tap(plant, v_in)
    assert ratio == pytest.approx(e, rel=0.02)
    assert plant.impact_count == 1
    assert not plant.impact_phase


@pytest.mark.parametrize("substeps", [1, 5])
def test_coarse_substeps_still_resolve_a_stiff_tap(substeps: int) -> None:
    # The impact phase refines its own sub-steps, so even a coarse config keeps the rebound right.
    plant = Plant(quiet_config(substeps=substeps), surface(2e5, 0.632), np.random.default_rng(0))
    ratio, _ = free_tap(plant, 0.1)
    assert ratio == pytest.approx(0.632, rel=0.02)


@pytest.mark.parametrize("name", sorted(load_objects().objects))
@pytest.mark.parametrize("v_in", [0.05, 0.2])
def test_free_tap_on_library_objects(name: str, v_in: float) -> None:
    obj = load_objects().objects[name]
    s = SurfaceParams(X0, obj.stiffness_n_per_m, obj.viscosity_ns_per_m, obj.friction, obj.restitution)
    plant = Plant(quiet_config(), s, np.random.default_rng(0))
    ratio, _ = free_tap(plant, v_in)
    assert ratio == pytest.approx(obj.restitution, rel=0.02)


def test_stiff_tap_lasts_a_few_milliseconds_and_is_sampled() -> None:
    plant = Plant(quiet_config(), surface(1.77e5, 0.632), np.random.default_rng(0))
    plant.reset(X0 - 0.37 * 0.1 * DT, 0.1)
    forces = []
    while not (plant.impact_count and not plant.in_contact):
        plant.step(0.0, 0.0, DT)
        forces.append(plant.f_normal)
    n_contact = sum(f > 0 for f in forces)
    assert 3 <= n_contact <= 15  # a few ms at 1 kHz, several force samples
    # Peak ≈ √(κ m) v of a nearly elastic spring, seen by the sampled force (within 30 %).
    assert max(forces) == pytest.approx(math.sqrt(1.77e5 * 1.0) * 0.1, rel=0.3)


def test_impact_velocity_and_phase_flags() -> None:
    plant = Plant(quiet_config(), surface(2e4, 0.4), np.random.default_rng(0))
    plant.reset(X0 - 1e-4, 0.15)
    seen_impact = False
    while not (plant.impact_count and not plant.in_contact):
        plant.step(0.0, 0.0, DT)
        seen_impact |= plant.impact_phase
        if plant.impact_phase:
            assert plant.in_contact
    assert seen_impact
    assert plant.last_impact_velocity_m_per_s == pytest.approx(0.15, rel=1e-3)
    assert not plant.impact_phase


# ------------------------------------------------------------------ impact phase ends


def test_slow_landing_is_not_an_impact() -> None:
    plant = Plant(quiet_config(), surface(1e3, 0.3, d=20.0), np.random.default_rng(0))
    plant.reset(X0, 0.0)  # resting on the surface: pressing starts far below the impact threshold
    for _ in range(1000):
        plant.step(2.0, 0.0, DT)
        assert not plant.impact_phase
    assert plant.impact_count == 0
    assert plant.in_contact
    # At rest under 2 N the Kelvin–Voigt spring alone holds the finger.
    assert plant.f_normal == pytest.approx(2.0, rel=0.05)


def test_driven_contact_leaves_the_impact_phase_before_max_deformation() -> None:
    # Touch down at 0.05 m/s, then push hard: the finger speeds up into the object, which no free
    # impact does, so the Hunt–Crossley damping must hand over to Kelvin–Voigt.
    plant = Plant(quiet_config(), surface(500.0, 0.2, d=20.0), np.random.default_rng(0))
    plant.reset(X0 - 1e-5, 0.05)
    left_while_pressing = False
    for _ in range(100):
        plant.step(15.0, 0.0, DT)
        if plant.impact_count and not plant.impact_phase and plant.in_contact:
            left_while_pressing = plant.v_normal > 0.05
            break
    assert left_while_pressing


def test_a_press_that_lands_slowly_is_kelvin_voigt_within_milliseconds() -> None:
    # A force-mode indentation's entry on a sponge: touch down at 5 mm/s while the motors' press
    # rises to 1 N over 0.5 s. The finger never moves in faster than it arrived, but it is not a
    # free impact either. With λ = xκ/v_in ≈ 4e5 N·s/m² the Hunt–Crossley damping held it at
    # ~1 mm/s for over a second (in a trial: 1.3 s), a law the estimator's κ, d cannot describe.
    plant = Plant(PlantConfig(), surface(436.0, 0.2, d=11.8), np.random.default_rng(0))
    plant.reset(X0 - 1e-6, 0.005)
    periods_in_impact = 0
    for k in range(1500):
        plant.step(min(1.0, 2.0 * k * DT), 0.0, DT)
        periods_in_impact += plant.impact_phase
    assert plant.impact_count == 1
    assert 1 <= periods_in_impact <= 100  # ends once the press exceeds 10 σ of the motor noise
    # Kelvin–Voigt at rest under 1 N: the spring alone holds it (Hunt–Crossley would still creep).
    assert plant.f_normal == pytest.approx(1.0, rel=0.02)
    assert (plant.x_normal - X0) * 436.0 == pytest.approx(1.0, rel=0.02)


def test_motor_noise_alone_does_not_end_a_free_impact() -> None:
    # u⊥ = 0 with the default motor noise (σ 0.01 N): the impact lasts to maximum deformation.
    plant = Plant(PlantConfig(), surface(436.0, 0.2, d=11.8), np.random.default_rng(3))
    plant.reset(X0 - 1e-5, 0.05)
    while not plant.impact_count:
        plant.step(0.0, 0.0, DT)
    while plant.v_normal > 0.0:
        assert plant.impact_phase
        plant.step(0.0, 0.0, DT)


def test_push_back_after_max_deformation_ends_the_impact() -> None:
    plant = Plant(quiet_config(), surface(2e4, 0.3, d=30.0), np.random.default_rng(0))
    plant.reset(X0 - 1e-5, 0.1)
    pushed = False
    for _ in range(200):
        # Coast through the deformation, then push back in once the finger recoils.
        u = 30.0 if (plant.impact_count and plant.v_normal < 0.0) or pushed else 0.0
        pushed |= u > 0
        plant.step(u, 0.0, DT)
        if pushed and plant.in_contact and not plant.impact_phase:
            break
    assert pushed and plant.in_contact and not plant.impact_phase
    assert plant.impact_count == 1


# ------------------------------------------------------------------ unilateral, bilateral


@settings(max_examples=40, deadline=None)
@given(
    kappa=st.floats(100.0, 2e5),
    d=st.floats(0.0, 300.0),
    mu=st.floats(0.0, 1.5),
    e=st.floats(0.05, 0.95),
    commands=st.lists(st.tuples(st.floats(-30.0, 30.0), st.floats(-30.0, 30.0)), min_size=20, max_size=200),
)
def test_surface_never_pulls(
    kappa: float, d: float, mu: float, e: float, commands: list[tuple[float, float]]
) -> None:
    plant = Plant(PlantConfig(), SurfaceParams(X0, kappa, d, mu, e), np.random.default_rng(1))
    plant.reset(X0 - 0.002, 0.0)
    for u_n, u_t in commands:
        plant.step(u_n, u_t, DT)
        assert plant.f_normal >= 0.0
        if not plant.in_contact:
            assert plant.f_normal == 0.0 and plant.f_tangential == 0.0
        assert abs(plant.f_tangential) <= mu * plant.f_normal * (1 + 1e-12) + 1e-12


def test_bilateral_law_holds_everywhere_and_pulls() -> None:
    s = SurfaceParams(0.0, 1000.0, 10.0, 0.5, 0.5)  # the paper's stiff-and-smooth, x0 = 0
    s = dataclasses.replace(s, x0_m=-1.0 / 1000.0)  # F0 = −κ x0 = 1 N as in the paper
    plant = Plant(quiet_config(), s, np.random.default_rng(0), bilateral=True)
    assert s.f0_n == pytest.approx(1.0)
    pulled = False
    for k in range(3000):
        t = k * DT
        plant.step(-1000.0 * (plant.x_normal - 0.012 * math.sin(15 * t)) - 200 * plant.v_normal, 0.0, DT)
        law = s.f0_n + s.stiffness_n_per_m * plant.x_normal + s.viscosity_ns_per_m * plant.v_normal
        assert plant.f_normal == pytest.approx(law, abs=1e-9)
        assert plant.in_contact and not plant.impact_phase
        pulled |= plant.f_normal < -1.0
    assert pulled


def test_bilateral_needs_a_surface() -> None:
    with pytest.raises(ValueError):
        Plant(PlantConfig(), None, np.random.default_rng(0), bilateral=True)


# ------------------------------------------------------------------ determinism, free space


def _trajectory(seed: int) -> list[tuple]:
    obj = load_objects().objects["sponge"]
    s = SurfaceParams(X0, obj.stiffness_n_per_m, obj.viscosity_ns_per_m, obj.friction, obj.restitution)
    plant = Plant(PlantConfig(), s, np.random.default_rng(seed))
    cmd = np.random.default_rng(99).uniform(-5.0, 12.0, size=(1500, 2))
    out = []
    for u_n, u_t in cmd:
        plant.step(float(u_n), float(u_t), DT)
        out.append(tuple(plant.state))
    return out


def test_deterministic_for_the_same_seed() -> None:
    a, b, c = _trajectory(5), _trajectory(5), _trajectory(6)
    assert a == b
    assert a != c
    assert any(state[7] for state in a)  # the trajectory did touch the sponge


@pytest.mark.parametrize("drag", [0.0, 3.0])
def test_free_flight_is_exact(drag: float) -> None:
    cfg = quiet_config(viscous_drag_ns_per_m=drag)
    plant = Plant(cfg, None, np.random.default_rng(0))
    plant.reset(0.0, 0.01, 0.0, -0.02)
    f_n, f_t = 0.7, -0.4
    for _ in range(500):
        plant.step(f_n, f_t, DT)
    t = 0.5

    def exact(m: float, v0: float, f: float) -> tuple[float, float]:
        if drag == 0.0:
            return v0 * t + 0.5 * f / m * t * t, v0 + f / m * t
        tau, v_inf = m / drag, f / drag
        decay = math.exp(-t / tau)
        return v_inf * t + (v0 - v_inf) * tau * (1 - decay), v_inf + (v0 - v_inf) * decay

    xn, vn = exact(cfg.mass_normal_kg, 0.01, f_n)
    xt, vt = exact(cfg.mass_tangential_kg, -0.02, f_t)
    assert plant.x_normal == pytest.approx(xn, rel=1e-9)
    assert plant.v_normal == pytest.approx(vn, rel=1e-9)
    assert plant.x_tangential == pytest.approx(xt, rel=1e-9)
    assert plant.v_tangential == pytest.approx(vt, rel=1e-9)
    assert plant.f_normal == 0.0 and not plant.in_contact


def test_touch_down_time_matches_free_flight() -> None:
    # Approaching at constant speed from 9.97 mm away, contact starts after 99.7 ms (± a period).
    plant = Plant(quiet_config(), surface(2e4, 0.5), np.random.default_rng(0))
    plant.reset(X0 - 0.00997, 0.1)
    k = 0
    while not plant.in_contact:
        plant.step(0.0, 0.0, DT)
        k += 1
    assert k * DT == pytest.approx(0.0997, abs=DT)


def test_motor_noise_has_the_configured_std() -> None:
    cfg = dataclasses.replace(PlantConfig(), motor_noise_std_n=0.05)
    plant = Plant(cfg, None, np.random.default_rng(3))
    dv = []
    for _ in range(4000):
        v0 = plant.v_normal
        plant.step(0.0, 0.0, DT)
        dv.append((plant.v_normal - v0) * cfg.mass_normal_kg / DT)  # the force that acted
    assert np.std(dv) == pytest.approx(0.05, rel=0.05)
    assert abs(np.mean(dv)) < 0.005


def test_motor_noise_is_one_pair_of_normals_per_period_in_the_generators_order() -> None:
    # Free space, no drag: v after k periods is Σ (u + σ·w) dt / m, with w the generator's normals
    # taken two per period (normal axis first), also across the plant's draw-ahead blocks
    # (1500 periods > one block of 1024).
    sigma, u, dt, periods = 0.05, 0.3, 1e-3, 1500
    cfg = dataclasses.replace(PlantConfig(), motor_noise_std_n=sigma, viscous_drag_ns_per_m=0.0)
    plant = Plant(cfg, None, np.random.default_rng(7))
    reference = np.random.default_rng(7)
    vn = vt = 0.0
    for _ in range(periods):
        plant.step(u, -u, dt)
        w = reference.standard_normal(2)
        vn += (u + sigma * w[0]) * dt / cfg.mass_normal_kg
        vt += (-u + sigma * w[1]) * dt / cfg.mass_tangential_kg
    assert plant.v_normal == pytest.approx(vn, rel=1e-12, abs=1e-15)
    assert plant.v_tangential == pytest.approx(vt, rel=1e-12, abs=1e-15)
    # a new generator restarts the stream (nothing drawn ahead from the old one is used)
    plant.reset(rng=np.random.default_rng(8))
    plant.step(0.0, 0.0, dt)
    w = np.random.default_rng(8).standard_normal(2)
    assert plant.v_normal == pytest.approx(sigma * w[0] * dt / cfg.mass_normal_kg, rel=1e-12)
