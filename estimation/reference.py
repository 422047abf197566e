"""Straightforward filterpy implementation of the same DEKF (test oracle and benchmark baseline).

Two ``filterpy.kalman.ExtendedKalmanFilter`` objects, fed by the plain numpy model of
:mod:`estimation.models`, in the same order as :class:`estimation.dekf.DualEKF`:

1. θ time update (random walk) while the contact model is active;
2. ξ predict with ``f(ξ̂, u, θ̂)`` and ``A(ξ̂, θ̂)`` (1 and 2: ``predict``, every period);
3. ξ update with η = [x⊥, x∥] (``update_position``, when the positions are fresh);
4. θ update (``update_force``, when the force sample is fresh) with f⊥,meas and
   ``C_θ = [1, x̂⊥, ẋ̂⊥]`` at the updated ξ̂ (noise ``R_θ + C_ξ P_ξ C_ξᵀ``,
   :func:`estimation.models.measurement_noise_theta`).

It has no divergence handling: it exists to check the algebra, not to run the robot.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from estimation import models
from estimation.params import DekfParams


class _StateEKF(ExtendedKalmanFilter):
    """filterpy EKF whose predict step uses the nonlinear transition ``f``."""

    def __init__(self, params: DekfParams) -> None:
        super().__init__(dim_x=5, dim_z=2, dim_u=2)
        self.params = params
        self.theta = np.zeros(3)
        self.load = 0.0
        self.contact = False

    def predict_x(self, u: np.ndarray | float = 0) -> None:
        self.x = models.transition(
            self.x, np.asarray(u), self.theta, self.load, self.contact, self.params
        ).reshape(5, 1)


class ReferenceDEKF:
    """The DEKF written the obvious way with filterpy and numpy matrices."""

    def __init__(self, params: DekfParams | None = None) -> None:
        self.params = params if params is not None else DekfParams()
        self.reset()

    def reset(self) -> None:
        """Back to the initial estimates and covariances."""
        p = self.params
        self.kf_xi = _StateEKF(p)
        self.kf_xi.x = np.array(p.xi0, dtype=float).reshape(5, 1)
        self.kf_xi.P = np.array(p.p_xi0, dtype=float)
        self.kf_xi.R = np.array(p.r_xi, dtype=float)
        self.kf_theta = ExtendedKalmanFilter(dim_x=3, dim_z=1)
        self.kf_theta.x = np.array(p.theta0, dtype=float).reshape(3, 1)
        self.kf_theta.P = np.array(p.p_theta0, dtype=float)
        self.kf_theta.Q = np.array(p.q_theta, dtype=float)
        self.kf_theta.R = np.array([[p.r_theta]])
        self.kf_theta.F = np.eye(3)
        self._c = models.measurement_c()
        self._contact = p.bilateral

    def predict(
        self, u_normal: float, u_tangential: float, f_normal_load: float, in_contact: bool = True
    ) -> None:
        """Same contract as :meth:`estimation.dekf.DualEKF.predict`: θ and ξ time updates."""
        p = self.params
        contact = models.contact_active(p, in_contact)
        if contact:
            self.kf_theta.predict()
        theta = self.kf_theta.x.ravel()
        load = models.friction_load(p, f_normal_load, in_contact)
        kf = self.kf_xi
        kf.theta = theta
        kf.load = load
        kf.contact = contact
        u = np.array([[u_normal], [u_tangential]])
        kf.F = models.jacobian_a(kf.x, theta, load, contact, p, u)
        kf.Q = models.process_noise_xi(p, contact)
        kf.predict(u=u)
        self._contact = contact

    def update_position(self, x_normal_meas: float, x_tangential_meas: float) -> None:
        """ξ update with η = [x⊥, x∥] (:meth:`estimation.dekf.DualEKF.update_position`)."""
        c = self._c
        self.kf_xi.update(
            np.array([[x_normal_meas], [x_tangential_meas]]),
            HJacobian=lambda _x: c,
            Hx=lambda x: c @ x,
        )

    def update_force(self, f_normal_meas: float) -> None:
        """θ update with f⊥ at the current ξ̂ (:meth:`estimation.dekf.DualEKF.update_force`)."""
        if not self._contact:
            return
        kf = self.kf_xi
        c_theta = models.measurement_c_theta(kf.x)
        self.kf_theta.update(
            np.array([[f_normal_meas]]),
            HJacobian=lambda _t: c_theta,
            Hx=lambda t: c_theta @ t,
            R=models.measurement_noise_theta(self.params, self.kf_theta.x, kf.P),
        )

    def step(
        self,
        u_normal: float,
        u_tangential: float,
        x_normal_meas: float,
        x_tangential_meas: float,
        f_normal_meas: float,
        in_contact: bool = True,
    ) -> None:
        """Same contract as :meth:`estimation.dekf.DualEKF.step` (without health checks)."""
        self.predict(u_normal, u_tangential, f_normal_meas, in_contact)
        self.update_position(x_normal_meas, x_tangential_meas)
        self.update_force(f_normal_meas)

    @property
    def xi(self) -> np.ndarray:
        """ξ̂ as a flat array."""
        return self.kf_xi.x.ravel().copy()

    @property
    def theta(self) -> np.ndarray:
        """θ̂ = (F0, κ, d) as a flat array."""
        return self.kf_theta.x.ravel().copy()

    @property
    def p_xi(self) -> np.ndarray:
        """P_ξ (5×5)."""
        return self.kf_xi.P.copy()

    @property
    def p_theta(self) -> np.ndarray:
        """P_θ (3×3)."""
        return self.kf_theta.P.copy()

    @property
    def force_normal(self) -> float:
        """Model f̂⊥ at the current estimates (0 out of contact)."""
        return models.normal_force(self.kf_xi.x, self.kf_theta.x, self._contact)


#: Alias used by ``realtime/bench/loop.py``.
FilterpyDualEKF = ReferenceDEKF
