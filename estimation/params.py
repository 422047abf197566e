"""Parameters of the dual extended Kalman filter (DEKF).

All quantities are SI (see ``docs/conventions.md``). Covariances can be given as a scalar
(``s·I``), as a sequence of diagonal values, or as a full square matrix; they are normalised
to tuples of tuples so that the dataclass stays frozen and hashable.

State ``ξ = [x⊥, ẋ⊥, x∥, ẋ∥, μ]``, parameters ``θ = [F0, κ, d]``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

Matrix = tuple[tuple[float, ...], ...]

#: Index sets of the two decoupled blocks of ξ (normal axis, tangential axis + μ).
NORMAL_BLOCK = (0, 1)
TANGENTIAL_BLOCK = (2, 3, 4)


def as_matrix(value: Any, n: int, name: str) -> Matrix:
    """Normalise a scalar, a diagonal sequence or an ``n×n`` matrix to a symmetric tuple matrix."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        mat = np.eye(n) * float(arr)
    elif arr.ndim == 1:
        if arr.shape != (n,):
            raise ValueError(f"{name}: expected {n} diagonal values, got shape {arr.shape}")
        mat = np.diag(arr)
    elif arr.ndim == 2:
        if arr.shape != (n, n):
            raise ValueError(f"{name}: expected a {n}x{n} matrix, got shape {arr.shape}")
        mat = arr
    else:
        raise ValueError(f"{name}: expected scalar, vector or matrix, got ndim={arr.ndim}")
    if not np.all(np.isfinite(mat)):
        raise ValueError(f"{name}: must be finite")
    if not np.allclose(mat, mat.T, rtol=0.0, atol=1e-12 * max(1.0, float(np.abs(mat).max()))):
        raise ValueError(f"{name}: must be symmetric")
    mat = 0.5 * (mat + mat.T)
    return tuple(tuple(float(v) for v in row) for row in mat)


def check_spd(mat: Matrix, name: str) -> None:
    """Raise ValueError unless ``mat`` is symmetric positive definite."""
    _check_psd(mat, name, strict=True)


def _check_psd(mat: Matrix, name: str, strict: bool) -> None:
    eig = np.linalg.eigvalsh(np.array(mat))
    if strict and eig.min() <= 0.0:
        raise ValueError(f"{name}: must be positive definite (min eigenvalue {eig.min():.3g})")
    if not strict and eig.min() < -1e-15 * max(1.0, abs(eig.max())):
        raise ValueError(f"{name}: must be positive semi-definite (min eigenvalue {eig.min():.3g})")


def check_blocks(mat: Matrix, name: str) -> None:
    """Raise ValueError if ``mat`` couples the normal and tangential blocks of ξ."""
    # The fast filter exploits that the normal axis (x⊥, ẋ⊥) and the tangential axis
    # (x∥, ẋ∥, μ) never become correlated (A, C and R are block diagonal, see docs/estimation.md).
    # A covariance that couples them would silently be ignored, so refuse it.
    for i in NORMAL_BLOCK:
        for j in TANGENTIAL_BLOCK:
            if mat[i][j] != 0.0:
                raise ValueError(
                    f"{name}: entry [{i}][{j}] couples the normal and tangential blocks; "
                    "the DEKF requires block-diagonal P_xi0 and Q_xi"
                )


@dataclass(frozen=True)
class DivergenceLimits:
    """Bounds beyond which the DEKF declares itself diverged (see ``DualEKF.healthy``)."""

    max_variance: float = 1e8
    """Any covariance diagonal above this (in the variable's SI unit squared) is a blow-up."""
    max_abs_position: float = 10.0
    """|x⊥|, |x∥| in m; the HMan workspace is well below a metre."""
    max_abs_velocity: float = 100.0
    """|ẋ⊥|, |ẋ∥| in m/s."""
    max_abs_parameter: float = 1e9
    """|μ|, |F0|, |κ|, |d| in their SI units."""
    pd_tolerance: float = 1e-9
    """Positive definiteness test on the correlation-normalised leading minors: a minor below
    ``-pd_tolerance`` counts as lost definiteness (round-off on a near-singular but valid
    covariance stays above it)."""
    min_kappa: float = 0.0
    """κ̂ below this (N/m) is unphysical (a surface that pulls the finger in):
    :meth:`DualEKF.divergence` reports it; the filter itself keeps running (nominal trials dip
    below 0 before the re-base: docs/estimation.md, "Divergence handling")."""
    mu_range: tuple[float, float] = (0.0, 3.0)
    """μ̂ outside this range is unphysical (rubber on rubber is ~1…2):
    :meth:`DualEKF.divergence` reports it; the filter itself keeps running (nominal trials leave
    it transiently: docs/estimation.md, "Divergence handling")."""


@dataclass(frozen=True)
class DekfParams:
    """Configuration of :class:`estimation.dekf.DualEKF` and its filterpy reference.

    Defaults follow the paper where it is explicit (``Δ = 1 ms``, ``P_ξ0 = 10·I5``,
    ``P_θ0 = 5·I3``, ``R = 4e-4`` applied to the force measurement) and are tuned for the
    1 kHz HMan loop where the paper is silent or its values are in unstated units; see
    ``docs/estimation.md`` ("Noise parameters") and :meth:`paper` for the literal values.
    """

    mass_normal: float = 1.0
    """m⊥ in kg."""
    mass_tangential: float = 1.0
    """m∥ in kg."""
    dt: float = 1e-3
    """Δ, the filter period in s."""
    xi0: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    """Initial ξ = [x⊥, ẋ⊥, x∥, ẋ∥, μ]."""
    theta0: tuple[float, ...] = (0.0, 0.0, 0.0)
    """Initial θ = [F0, κ, d]."""
    p_xi0: Any = 10.0
    """Initial covariance of ξ (scalar, 5 diagonal values or 5×5, block diagonal)."""
    p_theta0: Any = 5.0
    """Initial covariance of θ (scalar, 3 diagonal values or 3×3)."""
    q_xi: Any = (1e-12, 1e-7, 1e-12, 1e-7, 1e-8)
    """Process noise of ξ per step (block diagonal)."""
    r_xi: Any = (1e-12, 1e-12)
    """Position measurement noise (x⊥, x∥) in m²; diagonal (the encoders are independent)."""
    q_theta: Any = (1e-6, 1e-2, 1e-4)
    """Random-walk noise of θ per step (only applied while θ is being updated)."""
    r_theta: float = 4e-4
    """Normal-force measurement noise in N² (paper's R; 0.02 N std)."""
    friction_velocity_eps: float = 1e-3
    """v_ε in m/s of the smooth sign s(v) = tanh(v / v_ε) used in the friction law."""
    theta_state_noise: bool = True
    """If True estimator 2's force measurement noise is ``R_θ + κ̂² P_x⊥x⊥`` (P_ξ after its update):
    the regressor x̂⊥ is an estimate, and on a stiff object κ̂²·P_x⊥ (the encoder's quantisation
    times up to 2e5 N/m) is several times R_θ. False is the plain dual EKF (R_θ alone);
    docs/estimation.md, "Stiff objects"."""
    bilateral: bool = False
    """If True the surface model holds everywhere (θ always updated, as in the paper's
    simulation); if False the caller's ``in_contact`` flag gates the contact model."""
    limits: DivergenceLimits = field(default_factory=DivergenceLimits)

    def __post_init__(self) -> None:
        for name in ("mass_normal", "mass_tangential", "dt", "friction_velocity_eps"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
            object.__setattr__(self, name, v)
        xi0 = tuple(float(v) for v in self.xi0)
        th0 = tuple(float(v) for v in self.theta0)
        if len(xi0) != 5 or len(th0) != 3:
            raise ValueError("xi0 needs 5 values and theta0 needs 3 values")
        if not all(math.isfinite(v) for v in xi0 + th0):
            raise ValueError("xi0 and theta0 must be finite")
        object.__setattr__(self, "xi0", xi0)
        object.__setattr__(self, "theta0", th0)
        p_xi0 = as_matrix(self.p_xi0, 5, "p_xi0")
        q_xi = as_matrix(self.q_xi, 5, "q_xi")
        r_xi = as_matrix(self.r_xi, 2, "r_xi")
        p_th0 = as_matrix(self.p_theta0, 3, "p_theta0")
        q_th = as_matrix(self.q_theta, 3, "q_theta")
        _check_psd(p_xi0, "p_xi0", strict=True)
        _check_psd(p_th0, "p_theta0", strict=True)
        _check_psd(q_xi, "q_xi", strict=False)
        _check_psd(q_th, "q_theta", strict=False)
        check_blocks(p_xi0, "p_xi0")
        check_blocks(q_xi, "q_xi")
        if r_xi[0][1] != 0.0:
            raise ValueError("r_xi must be diagonal (independent x⊥ and x∥ measurements)")
        if not (r_xi[0][0] > 0.0 and r_xi[1][1] > 0.0):
            raise ValueError("r_xi diagonal must be > 0")
        r_th = float(self.r_theta)
        if not (math.isfinite(r_th) and r_th > 0.0):
            raise ValueError("r_theta must be finite and > 0")
        object.__setattr__(self, "p_xi0", p_xi0)
        object.__setattr__(self, "q_xi", q_xi)
        object.__setattr__(self, "r_xi", r_xi)
        object.__setattr__(self, "p_theta0", p_th0)
        object.__setattr__(self, "q_theta", q_th)
        object.__setattr__(self, "r_theta", r_th)
        object.__setattr__(self, "bilateral", bool(self.bilateral))
        object.__setattr__(self, "theta_state_noise", bool(self.theta_state_noise))

    @classmethod
    def paper(cls, **overrides: Any) -> DekfParams:
        """The paper's literal values: Q_ξ = 2.5e-3·I5 and R = 4e-4 on every measurement.

        Useful to reproduce the paper; on the 1 kHz loop the defaults estimate better because
        the paper's Q_ξ lets the filter ignore the dynamics (see docs/estimation.md).
        """
        kw: dict[str, Any] = {
            "p_xi0": 10.0,
            "p_theta0": 5.0,
            "dt": 1e-3,
            "q_xi": 2.5e-3,
            "r_xi": 4e-4,
            "r_theta": 4e-4,
        }
        kw.update(overrides)
        return cls(**kw)


def matrix_array(mat: Sequence[Sequence[float]]) -> np.ndarray:
    """A tuple matrix as a fresh float ndarray."""
    return np.array(mat, dtype=float)
