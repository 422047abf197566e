"""Exact one-period propagator of the plant while slow (Kelvin–Voigt) contact is linear.

In Kelvin–Voigt contact, with the finger either stuck along ``∥`` or sliding one way, and the
commands held over the period (zero-order hold), the plant (docs/physics.md) is a linear ODE::

    δ̇ = v⊥                       m⊥ v̇⊥ = u⊥ − κ δ − (d + b) v⊥
    ẋ∥ = v∥                       m∥ v̇∥ = u∥ − s μ (κ δ + d v⊥) − b v∥      (s = sign v∥)

so one period is one matrix product with ``exp(A·dt)``: exact, whatever the stiffness, in a few
multiplications instead of ``substeps`` sub-steps. :class:`~.plant.Plant` takes this path only when
it can prove, from bounds on the period, that the law stays linear throughout (no lift-off, no
clamp at ``f⊥ = 0``, no stick/slip transition); every other period keeps the sub-steps.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


def expm(a: np.ndarray) -> np.ndarray:
    """``exp(a)`` of a small square matrix: scaling and squaring with a Taylor series.

    Not ``scipy.linalg.expm``: importing scipy.linalg costs ~0.4 s at every ``hman sim`` start
    (the emulator imports nothing from scipy, see contact._bisect), and this is computed once per
    surface on a 6×6 matrix. The tests compare it with scipy's.
    """
    norm = float(np.abs(a).sum(axis=1).max())
    squarings = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    x = a / 2.0**squarings
    result = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for k in range(1, 30):  # ‖x‖ ≤ 1/4: the terms fall below 1e-18 relative by k ≈ 25
        term = term @ x / k
        result = result + term
        if float(np.abs(term).max()) <= 1e-18 * float(np.abs(result).max()):
            break
    for _ in range(squarings):
        result = result @ result
    return result


class KvPropagator(NamedTuple):
    """One period of linear Kelvin–Voigt contact: the rows of ``exp(A·dt)`` (see the module doc).

    Flat floats so that the plant unpacks them in one go. With state ``(δ, v⊥, v∥, x∥)`` and the
    held inputs ``(u⊥, u∥)``, sliding with ``s = sign v∥``::

        δ'  = dd·δ + dv·v⊥ + du·u⊥
        v⊥' = vd·δ + vv·v⊥ + vu·u⊥
        v∥' = s·(td·δ + tv·v⊥ + tu·u⊥) + tt·v∥ + tf·u∥
        x∥' = x∥ + s·(xd·δ + xv·v⊥ + xu·u⊥) + xt·v∥ + xf·u∥

    (the normal-force coupling, friction ``s·μ f⊥``, changes sign with ``s``; nothing flows back
    from ``∥`` to ``⊥``).
    """

    dd: float
    dv: float
    du: float
    vd: float
    vv: float
    vu: float
    td: float
    tv: float
    tu: float
    tt: float
    tf: float
    xd: float
    xv: float
    xu: float
    xt: float
    xf: float


def kv_propagator(
    mass_normal: float, mass_tangential: float, drag: float, kappa: float, d: float, mu: float, dt: float
) -> KvPropagator:
    """The exact period map of the linear contact dynamics above (state δ, v⊥, v∥, x∥; inputs u⊥, u∥)."""
    a = np.zeros((6, 6))  # rows/columns: δ, v⊥, v∥, x∥, u⊥, u∥ (the inputs are held: zero rows)
    a[0, 1] = 1.0
    a[1, 0], a[1, 1], a[1, 4] = -kappa / mass_normal, -(d + drag) / mass_normal, 1.0 / mass_normal
    a[2, 0], a[2, 1] = -mu * kappa / mass_tangential, -mu * d / mass_tangential
    a[2, 2], a[2, 5] = -drag / mass_tangential, 1.0 / mass_tangential
    a[3, 2] = 1.0
    p = expm(a * dt).tolist()
    return KvPropagator(
        p[0][0], p[0][1], p[0][4],
        p[1][0], p[1][1], p[1][4],
        p[2][0], p[2][1], p[2][4], p[2][2], p[2][5],
        p[3][0], p[3][1], p[3][4], p[3][2], p[3][5],
    )  # fmt: skip


__all__ = ["KvPropagator", "expm", "kv_propagator"]
