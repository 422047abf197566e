"""Online estimation of mechanical properties (pure maths, no I/O, no CAN).

* :class:`DualEKF` — dual extended Kalman filter for ξ = [x⊥, ẋ⊥, x∥, ẋ∥, μ] and θ = [F0, κ, d]
* :class:`RestitutionEstimator` — coefficient of restitution from a tap (paper eq. 3)
* :class:`RecursiveLeastSquares` — RLS baseline for θ
* :mod:`estimation.summary` — a trial's closing estimates (means over the end of an action)

The filterpy reference lives in :mod:`estimation.reference` (imported on demand: it pulls in
filterpy and is only meant for tests and benchmarks).
"""

from estimation.dekf import DekfEstimate, Divergence, DualEKF
from estimation.params import DekfParams, DivergenceLimits
from estimation.restitution import RestitutionEstimator, RestitutionResult
from estimation.rls import RecursiveLeastSquares

__all__ = [
    "DekfEstimate",
    "DekfParams",
    "Divergence",
    "DivergenceLimits",
    "DualEKF",
    "RecursiveLeastSquares",
    "RestitutionEstimator",
    "RestitutionResult",
]
