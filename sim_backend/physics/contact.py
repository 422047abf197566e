"""Normal contact laws: Kelvin–Voigt for slow indentation, Hunt–Crossley for impacts.

Conventions (docs/conventions.md): ``+⊥`` points into the object, the surface sits at ``x⊥ = x0``,
penetration ``δ = x⊥ − x0``, and ``f⊥`` is the force the finger exerts on the object.

* Slow indentation (paper eq. 2): ``f⊥ = κ δ + d δ̇ = F0 + κ x⊥ + d ẋ⊥`` with ``F0 = −κ x0``.
* Impact phase: linear Hunt–Crossley ``f⊥ = κ δ + λ δ δ̇``.  Its damping vanishes at ``δ = 0``, so the
  force is continuous at touch-down and at lift-off, and for a free impact (no other force) the
  rebound ratio depends only on ``x = λ v_in / κ`` through the exact relation

      x − ln(1 + x) = −e·x − ln(1 − e·x)

  (integrate ``m v dv/dδ = −δ (κ + λ v)`` from touch-down to lift-off).  :func:`hunt_crossley_x`
  solves it for ``x`` in ``(0, 1/e)``; ``λ = x κ / v_in`` then gives exactly the target ``e`` for the
  measured approach speed of each impact.  The often quoted ``λ = 3(1 − e) κ / (2 v_in)`` is the
  first-order expansion of this relation around ``e = 1``; at ``e = 0.1`` it is off by a factor 7.

See docs/physics.md for when an impact phase starts and ends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache


@dataclass(frozen=True)
class SurfaceParams:
    """One trial's object surface, in the finger frame (SI).

    ``x0_m`` is where the undeformed surface sits along ``+⊥`` (metres from the home pose);
    ``stiffness_n_per_m`` = κ, ``viscosity_ns_per_m`` = d (slow-indentation law), ``friction`` = μ
    (Coulomb), ``restitution`` = e (target coefficient of restitution of a free tap).
    """

    x0_m: float
    stiffness_n_per_m: float
    viscosity_ns_per_m: float
    friction: float
    restitution: float
    name: str = ""

    def __post_init__(self) -> None:
        if not math.isfinite(self.x0_m):
            raise ValueError("x0_m must be finite")
        if not self.stiffness_n_per_m > 0 or not math.isfinite(self.stiffness_n_per_m):
            raise ValueError("stiffness_n_per_m > 0")
        if not self.viscosity_ns_per_m >= 0 or not self.friction >= 0:
            raise ValueError("viscosity_ns_per_m >= 0 and friction >= 0")
        if not 0.0 < self.restitution < 1.0:
            raise ValueError("restitution in (0, 1)")

    @property
    def f0_n(self) -> float:
        """The paper's ``F0 = −κ x0`` (eq. 2)."""
        return -self.stiffness_n_per_m * self.x0_m


def _hc_residual(u: float, e: float) -> float:
    # Parameterised by u = −ln(1 − e·x) so that roots with 1 − e·x below the smallest float (tiny e)
    # stay representable: e·x = 1 − exp(−u), computed without cancellation by expm1.
    ex = -math.expm1(-u)
    x = ex / e
    return x - math.log1p(x) + ex - u


def _bisect(f, lo: float, hi: float, e: float) -> float:  # type: ignore[no-untyped-def]
    """The root of ``f(·, e)`` in ``[lo, hi]`` (``f(lo) > 0 > f(hi)``), to the last float.

    Bisection rather than ``scipy.optimize.brentq``: this is the only root the emulator solves
    (once per object), and importing scipy.optimize is 60 % of ``import sim_backend`` (0.3 s
    here, 5-10 s under the vcan VM's TCG, at every ``hman sim`` start). ~60 halvings of a
    bracket of width ≤ 1/e + 2 reach the spacing of the floats; the tests compare the result
    with brentq (``hunt_crossley_rebound_ratio`` still uses it)."""
    for _ in range(2000):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:  # no float left between them
            break
        if f(mid, e) > 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@lru_cache(maxsize=1024)
def hunt_crossley_x(e: float) -> float:
    """The dimensionless Hunt–Crossley damping ``x = λ v_in / κ`` that rebounds with ratio ``e``.

    Solves ``x − ln(1 + x) = −e·x − ln(1 − e·x)`` on ``(0, 1/e)`` by bisection (cached: it
    depends on ``e`` only).
    """
    if not 0.0 < e < 1.0:
        raise ValueError("restitution in (0, 1)")
    # Near x = 0 the residual is x²(1 − e²)/2 − x³(1 + e³)/3 + …, positive below this x:
    x_lo = 0.1 * (1.0 - e * e) / (1.0 + e**3)
    u_lo = -math.log1p(-e * x_lo)
    # At u = 1/e + 2 the residual is below 1/e − (1/e + 2) + 1 < 0 (x − ln(1+x) ≤ x ≤ 1/e).
    u_hi = 1.0 / e + 2.0
    u = _bisect(_hc_residual, u_lo, u_hi, e)
    return -math.expm1(-u) / e


def hunt_crossley_lambda(stiffness_n_per_m: float, e: float, v_in_m_per_s: float) -> float:
    """``λ`` (N·s/m²) of ``f = κ δ + λ δ δ̇`` for an impact at approach speed ``v_in`` > 0."""
    if not v_in_m_per_s > 0:
        raise ValueError("approach speed must be > 0")
    return hunt_crossley_x(e) * stiffness_n_per_m / v_in_m_per_s


def hunt_crossley_rebound_ratio(x: float) -> float:
    """Inverse of :func:`hunt_crossley_x`: the free-impact ``v_out / v_in`` for a given ``x > 0``.

    Used by the tests as an independent check of the solver.
    """
    from scipy.optimize import brentq  # test-side check of _bisect; not imported by the emulator

    if not x > 0:
        raise ValueError("x > 0")
    target = x - math.log1p(x)

    # Same parameterisation as above: r·x = 1 − exp(−u); the residual −r·x − ln(1 − r·x) − target
    # becomes u − (1 − exp(−u)) − target, negative at u → 0 and positive at u = target + 2.
    def res(u: float) -> float:
        return u + math.expm1(-u) - target

    u = brentq(res, 1e-12, target + 2.0, xtol=1e-15, rtol=1e-15, maxiter=200)
    return -math.expm1(-u) / x


def kelvin_voigt_force(delta_m: float, ddelta_m_per_s: float, kappa: float, d: float) -> float:
    """Unilateral slow-indentation force ``max(0, κ δ + d δ̇)`` (zero out of contact)."""
    if delta_m <= 0.0:
        return 0.0
    f = kappa * delta_m + d * ddelta_m_per_s
    return f if f > 0.0 else 0.0


def hunt_crossley_force(delta_m: float, ddelta_m_per_s: float, kappa: float, lam: float) -> float:
    """Unilateral impact force ``max(0, κ δ + λ δ δ̇)`` (zero out of contact)."""
    if delta_m <= 0.0:
        return 0.0
    f = delta_m * (kappa + lam * ddelta_m_per_s)
    return f if f > 0.0 else 0.0


def contact_frequency_rad_per_s(stiffness_n_per_m: float, mass_kg: float) -> float:
    """Natural frequency ``√(κ/m)`` of the finger on the surface (for step-size choices)."""
    return math.sqrt(stiffness_n_per_m / mass_kg)


__all__ = [
    "SurfaceParams",
    "contact_frequency_rad_per_s",
    "hunt_crossley_force",
    "hunt_crossley_lambda",
    "hunt_crossley_rebound_ratio",
    "hunt_crossley_x",
    "kelvin_voigt_force",
]
