"""The DEKF's process and measurement models, written out plainly with numpy.

These functions are the single readable statement of the model; the fast filter in
:mod:`estimation.dekf` is the same algebra unrolled into scalar arithmetic and is tested
against :mod:`estimation.reference`, which calls these functions.

Continuous model (``docs/conventions.md``, paper eq. 1 and 2)::

    m⊥ ẍ⊥ = u⊥ − f⊥,               f⊥ = F0 + κ x⊥ + d ẋ⊥   (in contact, else 0)
    m∥ ẍ∥ = u∥ − μ n s(ẋ∥),        s(v) = tanh(v / v_ε)

where ``n = |f⊥,meas|`` is the *measured* normal load (0 out of contact). Discretisation
with period Δ (u held over the period, as the drive does), ``ξ_{k+1} = f(ξ_k, u_k, θ_k)``,
docs/estimation.md "Discretisation":

* positions, both axes: ``x' = x + Δ (v + v') / 2 = x + Δ v + Δ δv / 2`` with δv = v' − v,
  exact for a constant acceleration over the period. Explicit Euler's ``x' = x + Δ v`` makes
  v̂_k the mean velocity over the *next* period, v(t_k + Δ/2), which biases κ̂ by d Δ ω²/2.
* normal velocity: the trapezoidal rule ``v' = v + Δ/(2m⊥) [(u − f⊥) + (u − f⊥')]``, solved in
  closed form because f⊥ is linear in (x⊥, ẋ⊥) (see :func:`_normal_step`). The acceleration
  taken at t_k alone (``v' = v + Δ a_k``) misses ``Δ² ȧ / 2`` per step, in phase with ẋ on a
  sinusoid, which biases d̂ by −0.1 … −0.5 %.
* tangential velocity: the linearly implicit friction step (see :func:`_friction_step`):
  friction is stiff inside the smoothing band, where explicit Euler would oscillate and the
  trapezoidal rule would ring.
"""

from __future__ import annotations

import math

import numpy as np

from estimation.params import DekfParams


def contact_active(params: DekfParams, in_contact: bool) -> bool:
    """Whether the contact model (and the θ update) applies this step."""
    return params.bilateral or bool(in_contact)


def friction_load(params: DekfParams, f_normal_meas: float, in_contact: bool) -> float:
    """Normal load n used by the friction law: |f⊥,meas| in contact, else 0."""
    return abs(float(f_normal_meas)) if contact_active(params, in_contact) else 0.0


def smooth_sign(v: float, v_eps: float) -> tuple[float, float]:
    """``s(v) = tanh(v / v_ε)`` and its derivative ``s'(v)``."""
    s = math.tanh(v / v_eps)
    return s, (1.0 - s * s) / v_eps


def normal_force(xi: np.ndarray, theta: np.ndarray, contact: bool) -> float:
    """Model normal contact force f̂⊥ = F0 + κ x⊥ + d ẋ⊥ (0 out of contact)."""
    xi = np.ravel(xi)
    theta = np.ravel(theta)
    if not contact:
        return 0.0
    return float(theta[0] + theta[1] * xi[0] + theta[2] * xi[1])


def transition(
    xi: np.ndarray,
    u: np.ndarray,
    theta: np.ndarray,
    load: float,
    contact: bool,
    params: DekfParams,
) -> np.ndarray:
    """``f(ξ, u, θ)``: one step of the end-effector + contact dynamics (positions exact for
    the mean acceleration, normal velocity trapezoidal, friction linearly implicit)."""
    xi = np.ravel(xi).astype(float)
    u = np.ravel(u)
    dt = params.dt
    out = xi.copy()
    # x' = x + Δ (v + v') / 2 on both axes.
    out[1] = xi[1] + _normal_step(xi, u[0], theta, contact, params)[0]
    out[0] = xi[0] + 0.5 * dt * (xi[1] + out[1])
    out[3] = xi[3] + _friction_step(xi, u[1], load, params)[0]
    out[2] = xi[2] + 0.5 * dt * (xi[3] + out[3])
    out[4] = xi[4]
    return out


def _normal_step(
    xi: np.ndarray, u_n: float, theta: np.ndarray, contact: bool, params: DekfParams
) -> tuple[float, float, float, float]:
    """Normal velocity increment δv and its derivatives w.r.t. x⊥, ẋ⊥ and u⊥.

    Trapezoidal rule with u held: ``δv = Δ/(2m) [(u − f(x, v)) + (u − f(x', v'))]`` and
    ``x' = x + Δ (v + δv/2)``, ``v' = v + δv``. With f = F0 + κx + dẋ this is linear in δv::

        δv = g (u − F0 − κ x − d_h v),   d_h = d + Δκ/2,   g = (Δ/m) / (1 + Δ d_h / (2m))

    i.e. the force at the mid-period position x + Δv/2, implicit in the damping. Out of
    contact f = 0 and δv = Δ u / m.
    """
    dtmn = params.dt / params.mass_normal
    if not contact:
        return dtmn * u_n, 0.0, 0.0, dtmn
    f0, kappa, d = (float(v) for v in np.ravel(theta))
    d_h = d + 0.5 * params.dt * kappa
    g = dtmn / (1.0 + 0.5 * dtmn * d_h)
    return g * (u_n - f0 - kappa * float(xi[0]) - d_h * float(xi[1])), -g * kappa, -g * d_h, g


def _friction_step(xi: np.ndarray, u_t: float, load: float, params: DekfParams) -> tuple[float, float, float]:
    """Velocity increment of the tangential axis and its derivatives w.r.t. ẋ∥ and μ.

    ``Δv = g / (1 + α)`` with ``g = Δ/m∥ (u∥ − μ n s(ẋ∥))`` and ``α = Δ μ n s'(ẋ∥) / m∥`` when
    ``α > 0`` (linearly implicit Euler on the stiff friction term), else plain Euler ``Δv = g``.
    """
    dtmt = params.dt / params.mass_tangential
    v, mu = float(xi[3]), float(xi[4])
    s, ds = smooth_sign(v, params.friction_velocity_eps)
    dds = -2.0 * s * ds / params.friction_velocity_eps
    g = dtmt * (u_t - mu * load * s)
    g_v = -dtmt * mu * load * ds
    g_mu = -dtmt * load * s
    alpha = dtmt * mu * load * ds
    if alpha <= 0.0:
        return g, g_v, g_mu
    h = 1.0 + alpha
    h_v = dtmt * mu * load * dds
    h_mu = dtmt * load * ds
    return g / h, (g_v * h - g * h_v) / h**2, (g_mu * h - g * h_mu) / h**2


def jacobian_a(
    xi: np.ndarray,
    theta: np.ndarray,
    load: float,
    contact: bool,
    params: DekfParams,
    u: np.ndarray | None = None,
) -> np.ndarray:
    """``A = ∂f/∂ξ`` at (ξ, θ, n, u); u matters only inside the friction smoothing band.

    Each position row is ``x' = x + Δ (v + v') / 2``, so it is ``e_x + Δ/2 (e_v + row(v'))``:
    the velocity row's entries reappear, times Δ/2, in the position row above it.
    """
    xi = np.ravel(xi)
    theta = np.ravel(theta)
    hdt = 0.5 * params.dt
    _, d_v, d_mu = _friction_step(xi, 0.0 if u is None else float(np.ravel(u)[1]), load, params)
    _, n_x, n_v, _ = _normal_step(xi, 0.0, theta, contact, params)
    a = np.eye(5)
    # Row 2 (in contact): −gκ, 1 − g d_h — the model force depends on x⊥ and ẋ⊥.
    a[1, 0] = n_x
    a[1, 1] = 1.0 + n_v
    # Row 1: 1 − Δ g κ / 2, Δ − Δ g d_h / 2.
    a[0, 0] = 1.0 + hdt * a[1, 0]
    a[0, 1] = hdt * (1.0 + a[1, 1])
    a[3, 3] = 1.0 + d_v
    a[3, 4] = d_mu
    # Row 3: Δ (1 + ∂δv/∂ẋ∥ / 2), Δ/2 ∂δv/∂μ.
    a[2, 3] = hdt * (1.0 + a[3, 3])
    a[2, 4] = hdt * a[3, 4]
    return a


def jacobian_b(
    params: DekfParams,
    xi: np.ndarray | None = None,
    load: float = 0.0,
    theta: np.ndarray | None = None,
    contact: bool = True,
) -> np.ndarray:
    """``B = ∂f/∂u``: u⊥ drives ẋ⊥ (row 2) and x⊥ (row 1), u∥ drives ẋ∥ (row 4) and x∥ (row 3).

    The velocity entries are Δ/m (out of contact), ``g = Δ/m⊥ / (1 + Δ d_h/(2m⊥))`` for u⊥ in
    contact (trapezoidal step, needs ``theta``), ``Δ/m∥ / (1 + α)`` for u∥ inside the friction
    band (needs ``xi``); the position entries are Δ/2 times them (``x' = x + Δ (v + v')/2``).
    Without ``theta`` (or with ``contact=False``) the normal axis has no contact force, without
    ``xi`` the band is ignored (α = 0). The filter itself never needs B: it propagates the
    mean through f and the covariance through A.
    """
    b = np.zeros((5, 2))
    contact = contact and theta is not None
    b[1, 0] = _normal_step(np.zeros(5), 0.0, theta if contact else np.zeros(3), contact, params)[3]
    b[3, 1] = params.dt / params.mass_tangential
    if xi is not None:
        xi = np.ravel(xi)
        _, ds = smooth_sign(float(xi[3]), params.friction_velocity_eps)
        alpha = b[3, 1] * float(xi[4]) * load * ds
        if alpha > 0.0:
            b[3, 1] /= 1.0 + alpha
    b[0, 0] = 0.5 * params.dt * b[1, 0]
    b[2, 1] = 0.5 * params.dt * b[3, 1]
    return b


def measurement_c() -> np.ndarray:
    """``C = ∂h/∂ξ`` for the position measurement η = [x⊥, x∥]."""
    c = np.zeros((2, 5))
    c[0, 0] = 1.0
    c[1, 2] = 1.0
    return c


def measurement_c_theta(xi: np.ndarray) -> np.ndarray:
    """``C_θ = ∂h_θ/∂θ = [1, x̂⊥, ẋ̂⊥]`` for the normal-force measurement."""
    xi = np.ravel(xi)
    return np.array([[1.0, xi[0], xi[1]]])


def measurement_noise_theta(params: DekfParams, theta: np.ndarray, p_xi: np.ndarray) -> np.ndarray:
    """Estimator 2's force-measurement noise: ``R_θ + κ̂² P_x⊥x⊥`` (the updated P_ξ) when
    ``params.theta_state_noise``, else ``R_θ``. The ẋ⊥ part of ``C_ξ P_ξ C_ξᵀ`` (d̂² P_ẋ⊥ẋ⊥) is left
    out on purpose: Q_ẋ⊥ is inflated to cover model-force error, so P_ẋ⊥ overstates the velocity
    error and that term would only slow θ̂ on soft objects (docs/estimation.md)."""
    r = params.r_theta
    if params.theta_state_noise:
        kappa = float(np.ravel(theta)[1])
        r = r + kappa * kappa * float(np.asarray(p_xi)[0, 0])
    return np.array([[r]])


def process_noise_xi(params: DekfParams, contact: bool) -> np.ndarray:
    """Q_ξ for this step; μ's random walk is frozen while nothing touches the surface."""
    q = np.array(params.q_xi, dtype=float)
    if not contact:
        q[4, :] = 0.0
        q[:, 4] = 0.0
    return q
