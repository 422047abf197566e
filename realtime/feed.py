"""The estimator feed: what the loop gives the DEKF each cycle, in one place.

:class:`realtime.trial.Trial` calls it on the live robot state and ``hman replay``
(:mod:`realtime.replay`) on a recording's columns, so the two cannot differ: with the recorded
config the replay reproduces the recorded θ̂ and μ̂ bit for bit.

Per cycle: :meth:`EstimatorFeed.measure` (the DEKF predicts over the period that just ended with
the command that acted over it, then updates with what is fresh: positions when the drives'
TPDOs arrived, the force when its sample arrived — a held-over sample is never counted as new),
then :meth:`EstimatorFeed.sent` with the command written this cycle. Between actions:
:meth:`EstimatorFeed.finished` (the re-base once the surface is found) and
:meth:`EstimatorFeed.starting` (μ̂ re-opened for a sliding).
"""

from __future__ import annotations

import collections
import math
from dataclasses import replace

from estimation import DekfParams, Divergence, DualEKF
from hman_driver.config.schema import HManConfig

from .actions import Context, Indentation, Sliding, SurfaceSearch

#: consecutive fresh encoder samples that must each move faster than the sliding speed before
#: EstimatorFeed calls it sliding. One: the break-away is seen in its first period (over 5 samples
#: μ̂ overshot to 3.5 on acrylic, over 20 to 4.5 on soft silicone).
SLIDING_WINDOW = 1


def dekf_params(cfg: HManConfig) -> DekfParams:
    """The estimator's parameters from the stack config."""
    e, p = cfg.estimator, cfg.plant
    return DekfParams(
        mass_normal=p.mass_normal_kg,
        mass_tangential=p.mass_tangential_kg,
        dt=cfg.period_s,
        xi0=(0.0, 0.0, 0.0, 0.0, e.mu0),
        theta0=e.theta0,
        p_xi0=e.p_xi0,
        p_theta0=e.p_theta0,
        q_xi=e.q_xi,
        r_xi=e.r_xi,
        q_theta=e.q_theta,
        r_theta=e.r_theta,
        friction_velocity_eps=e.friction_velocity_eps_m_per_s,
        bilateral=e.bilateral,
    )


def reopens_friction(action_name: str, cfg: HManConfig) -> bool:
    """Whether starting this action re-opens μ̂'s covariance (:meth:`DualEKF.reopen_friction`,
    before the next step)."""
    return action_name == Sliding.name and cfg.estimator.reopen_friction_on_sliding


def reopens_theta(action_name: str, cfg: HManConfig) -> bool:
    """Whether starting this action re-opens θ̂'s covariance (:meth:`DualEKF.reopen_theta`)."""
    return action_name == Indentation.name and cfg.estimator.reopen_theta_on_indentation


def probe_kappa(dekf: DualEKF, ctx: Context) -> float:
    """The κ scale of the object: the surface search's probe, else the estimate (≥ 100 N/m)."""
    return ctx.kappa_probe if ctx.kappa_probe and ctx.kappa_probe > 0 else max(dekf.kappa, 100.0)


def theta_prior(kp: float, mass_normal: float, cfg: HManConfig) -> tuple[tuple[float, ...], ...]:
    """P_θ for an object of stiffness ``kp``: F0 ±1 N, κ ± ``rebase_kappa_std``·kp, d ± the
    contact's critical damping 2√(kp m⊥)."""
    d_scale = 2.0 * math.sqrt(kp * mass_normal)
    k_var = (cfg.estimator.rebase_kappa_std * kp) ** 2
    return ((1.0, 0.0, 0.0), (0.0, k_var, 0.0), (0.0, 0.0, d_scale**2))


def home_frame(params: DekfParams) -> DekfParams:
    """``params`` without a physical range for θ̂, μ̂ (:meth:`DualEKF.divergence`): the DEKF before
    the re-base, whose θ is in the home frame with the paper's prior (F0 ≈ −κ x0 out of reach,
    κ̂ dips below 0 in the surface search), not yet an object's."""
    off = replace(params.limits, min_kappa=-math.inf, mu_range=(-math.inf, math.inf))
    return replace(params, limits=off)


def rebase(dekf: DualEKF, params: DekfParams, ctx: Context, cfg: HManConfig) -> DualEKF:
    """A DEKF for the rest of the trial, in the surface frame and scaled to the probed object.

    θ = [F0, κ, d] is observed through f⊥ = F0 + κ x⊥ + d ẋ⊥. Far from the origin F0 ≈ −κ x0 is
    huge and tied to κ, and the paper's prior P_θ0 = 5·I (for κ ≈ 1000 N/m) cannot reach the
    10²…10⁵ N/m of real objects in a trial. So once the surface is found: x⊥ is measured from it
    (F0 becomes the small force at the surface point), θ restarts from the probe's κ with a prior
    and a random walk scaled to it, and ξ carries over, shifted. The state block is unchanged.
    """
    origin = ctx.surface()
    kp = probe_kappa(dekf, ctx)
    d_scale = 2.0 * math.sqrt(kp * params.mass_normal)  # critical damping of the contact
    f0 = ctx.contact_force_n  # the surface point was taken where f⊥ crossed the threshold
    theta0 = (f0, kp, 0.1 * d_scale)
    p_theta0 = theta_prior(kp, params.mass_normal, cfg)
    q = cfg.estimator.q_theta
    # the random walk keeps its relative size: the paper's values are for κ = 1000, d ≈ 63
    q_theta = (q[0], q[1] * (kp / 1000.0) ** 2, q[2] * (d_scale / 63.0) ** 2)
    # the divergence bound on the covariances scales with the prior too
    limits = replace(params.limits, max_variance=max(params.limits.max_variance, 100.0 * p_theta0[1][1]))
    new = DualEKF(replace(params, theta0=theta0, p_theta0=p_theta0, q_theta=q_theta, limits=limits))
    xi = list(dekf.xi)
    xi[0] -= origin
    new.load_state(xi, dekf.p_xi(), theta0, p_theta0)
    return new


class EstimatorFeed:
    """The DEKF, its x⊥ origin and the command delay line, fed the same way live and in replay.

    ``dekf`` is replaced by the re-base (read it through the feed, do not keep it); ``origin``
    is the DEKF's x⊥ origin: 0 (the home pose), then the surface once found.
    """

    __slots__ = ("_contact_n", "_slid", "_slide_dx", "_u", "_xt", "cfg", "dekf", "origin", "params")

    def __init__(self, cfg: HManConfig) -> None:
        self.cfg = cfg
        self.params = dekf_params(cfg)
        self.dekf = DualEKF(home_frame(self.params) if cfg.estimator.rebase_on_surface else self.params)
        self.origin = 0.0
        self._contact_n = cfg.estimator.contact_force_n
        # The DEKF predicts with the command that acted over the period just ended: with a
        # synchronous RPDO that is the one sent `actuation_delay_cycles` cycles before the last.
        self._u = collections.deque([(0.0, 0.0)] * (cfg.loop.actuation_delay_cycles + 1))
        # Sliding = the encoder moved more than this along ∥ between each of the last
        # SLIDING_WINDOW fresh samples (one encoder step, 1.2 µm, is below it); < 0: always.
        v = cfg.estimator.friction_sliding_speed_m_per_s
        self._slide_dx = v * cfg.period_s if v > 0.0 else -1.0
        self._xt = math.nan  # the last fresh x∥
        self._slid = SLIDING_WINDOW if v <= 0.0 else 0  # consecutive fresh samples sliding

    def measure(self, x_n: float, x_t: float, f_n: float, drives_fresh: bool, force_fresh: bool) -> bool:
        """One period's estimator work from this cycle's measurements (positions in m, f⊥ in N,
        held over when not fresh); returns the contact decision f⊥ > ``contact_force_n``.

        The friction load is f⊥ only while the finger slides (:data:`SLIDING_WINDOW`), else 0:
        a sticking finger's friction is whatever holds it, not μ f⊥ s(ẋ∥), so μ̂ (and P_μ) stay
        as they are until it slides (docs/estimation.md, "Friction only while sliding")."""
        u = self._u[0]
        in_contact = f_n > self._contact_n
        if drives_fresh:
            self._slid = self._slid + 1 if abs(x_t - self._xt) > self._slide_dx else 0
            self._xt = x_t
        sliding = self._slid >= SLIDING_WINDOW
        self.dekf.period(
            u[0],
            u[1],
            f_n if sliding else 0.0,
            in_contact,
            x_n - self.origin if drives_fresh else None,
            x_t,
            f_n if force_fresh else None,
        )
        return in_contact

    def sent(self, u_n: float, u_t: float) -> None:
        """The command written this cycle (N): it acts over the coming periods."""
        u = self._u
        u.popleft()
        u.append((u_n, u_t))

    def finished(self, action_name: str, ctx: Context, t: float) -> None:
        """An action ended: after the surface search the DEKF is re-based on the surface
        (``estimator.rebase_on_surface``). Raises ActionError when no surface was found."""
        if action_name == SurfaceSearch.name and self.cfg.estimator.rebase_on_surface:
            self.dekf = rebase(self.dekf, self.params, ctx, self.cfg)
            self.origin = ctx.surface()
            ctx.event(
                t,
                "estimator",
                f"θ re-based on the surface at x⊥ = {self.origin:.5f} m, "
                f"κ0 = {self.dekf.theta[1]:.0f} N/m from the probe",
            )

    def starting(self, action_name: str, ctx: Context, t: float) -> None:
        """An action starts: an indentation re-opens θ̂'s covariance (:func:`reopens_theta`), a
        sliding μ̂'s (:func:`reopens_friction`)."""
        if reopens_theta(action_name, self.cfg):
            self.dekf.reopen_theta(theta_prior(probe_kappa(self.dekf, ctx), self.params.mass_normal, self.cfg))
            ctx.event(t, "estimator", f"θ re-opened for the indentation (κ̂ = {self.dekf.kappa:.0f} N/m)")
        if reopens_friction(action_name, self.cfg):
            self.dekf.reopen_friction(self.cfg.estimator.reopen_friction_variance)
            ctx.event(t, "estimator", f"μ re-opened for the sliding (μ̂ = {self.dekf.mu:.3f})")

    def divergence(self) -> Divergence | None:
        """:meth:`estimation.DualEKF.divergence` of the current DEKF (for the supervisor)."""
        return self.dekf.divergence()
