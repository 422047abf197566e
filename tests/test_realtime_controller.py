"""The interaction controller u = sat_M(ι + φ), ι = +f̂, φ = −KP e − KD ė (docs/conventions.md)."""

from __future__ import annotations

import pytest

from hman_driver.config.schema import ControllerConfig
from realtime.controller import InteractionController, saturate

CFG = ControllerConfig(kp_n_per_m=(1000.0, 400.0), kd_ns_per_m=(200.0, 50.0), saturation_n=(15.0, 10.0))
ZERO = (0.0, 0.0)


def test_saturate() -> None:
    assert saturate(3.0, 5.0) == 3.0
    assert saturate(5.0, 5.0) == 5.0
    assert saturate(7.0, 5.0) == 5.0
    assert saturate(-7.0, 5.0) == -5.0
    assert saturate(-5.0, 5.0) == -5.0


def test_sign_conventions_and_gains_per_axis() -> None:
    c = InteractionController(CFG)
    # Behind the reference (e = x − r < 0) and slower than it: push along +, both axes.
    out = c((0.001, 0.002), (0.01, 0.0), (0.003, 0.004), (0.02, 0.01), ZERO)
    assert out.phi_normal == pytest.approx(-1000.0 * (0.001 - 0.003) - 200.0 * (0.01 - 0.02))  # 4.0
    assert out.phi_tangential == pytest.approx(-400.0 * (0.002 - 0.004) - 50.0 * (0.0 - 0.01))  # 1.3
    assert out.phi_normal > 0 and out.phi_tangential > 0
    assert (out.u_normal, out.u_tangential) == pytest.approx((out.phi_normal, out.phi_tangential))
    # Ahead of the reference: pull back.
    out = c((0.005, 0.0), ZERO, (0.004, 0.0), ZERO, ZERO)
    assert out.u_normal == pytest.approx(-1.0) and out.u_tangential == 0.0


def test_feed_forward_is_plus_f_hat() -> None:
    c = InteractionController(CFG)
    # On the reference: u = ι = +f̂ (the force the finger must exert on the object to stay there).
    out = c((0.01, 0.0), ZERO, (0.01, 0.0), ZERO, (4.0, -1.2))
    assert (out.iota_normal, out.iota_tangential) == (4.0, -1.2)
    assert (out.phi_normal, out.phi_tangential) == (0.0, 0.0)
    assert (out.u_normal, out.u_tangential) == (4.0, -1.2)
    # ι and φ add.
    out = c((0.009, 0.0), ZERO, (0.01, 0.0), ZERO, (4.0, 0.0))
    assert out.u_normal == pytest.approx(4.0 + 1.0)


def test_feed_forward_off_by_config_or_per_call() -> None:
    f_hat = (4.0, 2.0)
    args = ((0.009, 0.0), ZERO, (0.01, 0.0), ZERO, f_hat)
    on = InteractionController(CFG)(*args)
    off_call = InteractionController(CFG)(*args, feed_forward=False)  # e.g. unhealthy estimator
    off_cfg = InteractionController(ControllerConfig(**{**CFG.__dict__, "feed_forward": False}))(*args)
    assert on.u_normal == pytest.approx(5.0) and on.u_tangential == pytest.approx(2.0)
    for off in (off_call, off_cfg):
        assert (off.iota_normal, off.iota_tangential) == (0.0, 0.0)
        assert off.u_normal == pytest.approx(1.0) and off.u_tangential == 0.0
        assert off.phi_normal == on.phi_normal


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_saturation_per_axis_with_flags(sign: float) -> None:
    c = InteractionController(CFG)
    # ⊥ far beyond M⊥ = 15 N, ∥ within M∥ = 10 N.
    out = c((0.0, 0.0), ZERO, (sign * 0.1, sign * 0.01), ZERO, ZERO)
    assert out.u_normal == sign * 15.0 and out.saturated_normal
    assert out.u_tangential == pytest.approx(sign * 4.0) and not out.saturated_tangential
    # φ and ι are reported unsaturated (what the controller wanted).
    assert out.phi_normal == pytest.approx(sign * 100.0)
    # ∥ beyond its own M∥ = 10 N, ⊥ within.
    out = c((0.0, 0.0), ZERO, (sign * 0.001, sign * 0.05), ZERO, ZERO)
    assert out.u_tangential == sign * 10.0 and out.saturated_tangential
    assert out.u_normal == pytest.approx(sign * 1.0) and not out.saturated_normal
    # The feed-forward is saturated too: the sum is what is limited.
    out = c(ZERO, ZERO, ZERO, ZERO, (sign * 20.0, 0.0))
    assert out.u_normal == sign * 15.0 and out.saturated_normal and out.iota_normal == sign * 20.0


def test_exactly_at_the_limit_is_not_flagged() -> None:
    out = InteractionController(CFG)(ZERO, ZERO, (0.015, 0.0), ZERO, ZERO)
    assert out.u_normal == pytest.approx(15.0)
    assert not out.saturated_normal


def test_for_setpoint_position_free_and_force_modes() -> None:
    from realtime.actions.base import Setpoint

    c = InteractionController(CFG)
    x, xd = (0.001, 0.002), (0.01, 0.0)
    # position mode: u⊥ is the law's (φ⊥ = −1000·(0.001 − 0.003) − 200·(0.01 − 0.02) = 4 N)
    out, un = c.for_setpoint(x, xd, Setpoint(0.003, 0.02, 0.004, 0.01), ZERO)
    assert un == out.u_normal == pytest.approx(4.0)
    # free flight along ⊥: no force, ∥ still controlled
    out, un = c.for_setpoint(x, xd, Setpoint(0.003, 0.02, 0.004, 0.01, free_normal=True), ZERO)
    assert un == 0.0 and out.u_tangential == pytest.approx(1.3)
    # force mode with KD⊥: 2 N − 200 N·s/m · 0.01 m/s = 0 N; with c = 30: 2 − 0.3 = 1.7 N
    out, un = c.for_setpoint(x, xd, Setpoint(0.0, 0.0, 0.004, 0.01, force_normal=2.0), (5.0, 0.0))
    assert un == pytest.approx(0.0)
    out, un = c.for_setpoint(x, xd, Setpoint(0.0, 0.0, 0.0, 0.0, force_normal=2.0, force_damping=30.0), ZERO)
    assert un == pytest.approx(1.7)
    # force mode saturates at M⊥ = 15 N
    out, un = c.for_setpoint(x, (-1.0, 0.0), Setpoint(0.0, 0.0, 0.0, 0.0, force_normal=2.0), ZERO)
    assert un == 15.0
