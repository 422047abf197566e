"""H-bot kinematics: forward/inverse, and power consistency τ = Jᵀ F (τ·q̇ = F·ṗ)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hman_driver.config import load_config
from hman_driver.config.schema import DriveNodeConfig, DrivesConfig, KinematicsConfig
from hman_driver.kinematics import HManKinematics

vals = st.floats(-10.0, 10.0, allow_nan=False)
axes = st.sampled_from(["+x", "-x", "+y", "-y"])


def kin_for(normal: str, tangential: str, signs: tuple[int, int] = (1, 1)) -> HManKinematics:
    drives = DrivesConfig(nodes=(DriveNodeConfig("a", 1, signs[0]), DriveNodeConfig("b", 2, signs[1])))
    return HManKinematics(KinematicsConfig(0.015, normal, tangential), drives)  # type: ignore[arg-type]


@st.composite
def kinematics(draw):  # type: ignore[no-untyped-def]
    n = draw(axes)
    t = draw(axes.filter(lambda a: a[1] != n[1]))
    return kin_for(n, t, (draw(st.sampled_from([1, -1])), draw(st.sampled_from([1, -1]))))


@given(kinematics(), vals, vals)
def test_inverse_undoes_forward(kin: HManKinematics, q1: float, q2: float) -> None:
    xn, xt = kin.forward(q1, q2)
    b1, b2 = kin.inverse(xn, xt)
    assert b1 == pytest.approx(q1, abs=1e-9) and b2 == pytest.approx(q2, abs=1e-9)


@given(kinematics(), vals, vals, vals, vals)
def test_power_is_conserved(kin: HManKinematics, fn: float, ft: float, qd1: float, qd2: float) -> None:
    """τ = Jᵀ F: the motors' power equals the end effector's for any motion."""
    t1, t2 = kin.forces_to_torques(fn, ft)
    vn, vt = kin.forward(qd1, qd2)
    assert t1 * qd1 + t2 * qd2 == pytest.approx(fn * vn + ft * vt, abs=1e-9)


@given(kinematics(), vals, vals)
def test_torques_to_forces_inverts_forces_to_torques(kin: HManKinematics, fn: float, ft: float) -> None:
    back = kin.torques_to_forces(*kin.forces_to_torques(fn, ft))
    assert back == pytest.approx((fn, ft), abs=1e-9)


def test_h_bot_geometry_of_the_default_config() -> None:
    """Both motors forward move the carriage along x (the finger's normal by default); opposite
    ways along y; one pulley turn moves the carriage r·π."""
    cfg = load_config()
    kin = HManKinematics(cfg.kinematics, cfg.drives)
    r = cfg.kinematics.pulley_radius_m
    xn, xt = kin.forward(2 * math.pi, 2 * math.pi)
    assert xn == pytest.approx(2 * math.pi * r) and xt == pytest.approx(0.0)
    xn, xt = kin.forward(math.pi, -math.pi)
    assert xn == pytest.approx(0.0) and xt == pytest.approx(math.pi * r)
    # 1 N along ⊥ needs r/2 N·m on each motor
    assert kin.forces_to_torques(1.0, 0.0) == pytest.approx((r / 2, r / 2))


def _finger(ax: tuple[str, str], px: float, py: float) -> tuple[float, float]:
    """Carriage → finger by the config's axis names ("+x", "-y"), written out here (docs/conventions.md)."""
    pick = {"x": px, "y": py}
    return tuple((1.0 if a[0] == "+" else -1.0) * pick[a[1]] for a in ax)  # type: ignore[return-value]


@given(st.sampled_from([("+x", "+y"), ("-x", "+y"), ("+y", "-x"), ("-y", "-x")]),
       st.sampled_from([(1, 1), (-1, 1), (1, -1)]), vals, vals)  # fmt: skip
def test_maps_are_p_equals_j_q_to_the_bit(ax: tuple[str, str], signs: tuple[int, int], q1: float, q2: float) -> None:
    # The same floats as p = (r/2) [[1, 1], [1, −1]] q (and F = J⁻ᵀ τ) with the signs applied
    # around it, −0.0 included: a seed's recording must not change with how the maps are coded.
    kin = kin_for(*ax, signs)
    a, b = signs[0] * q1, signs[1] * q2
    r = 0.015
    for got, want in (
        (kin.forward(q1, q2), _finger(ax, r / 2 * (a + b), r / 2 * (a - b))),
        (kin.torques_to_forces(q1, q2), _finger(ax, (a + b) / r, (a - b) / r)),  # torque_sign 1
    ):
        assert got == want and [math.copysign(1.0, v) for v in got] == [math.copysign(1.0, v) for v in want]
