"""Fast dual extended Kalman filter (paper section "Online estimation and control").

Estimator 1 tracks ``ξ = [x⊥, ẋ⊥, x∥, ẋ∥, μ]`` from encoder positions ``η = [x⊥, x∥]``;
estimator 2 tracks ``θ = [F0, κ, d]`` (random walk) from the measured normal force with
``C_θ = [1, x̂⊥, ẋ̂⊥]``. The model is in :mod:`estimation.models`; this module is the same
algebra unrolled into scalar float arithmetic, because numpy's per-call overhead (~1 µs)
would cost more than the whole 10 µs budget of one 1 kHz step.

Structure exploited (exact, not an approximation; see ``docs/estimation.md``):

* ``A`` is block diagonal: the normal block (x⊥, ẋ⊥) and the tangential block (x∥, ẋ∥, μ)
  only couple through the friction load, and the friction load is the *measured* force, an
  input, not a function of ξ. ``C`` and ``R_ξ`` are block diagonal too, so with a block-diagonal
  ``P_ξ0`` and ``Q_ξ`` the covariance stays block diagonal forever: a 2×2 and a 3×3 symmetric
  block (3 + 6 numbers instead of 15) and two independent scalar position updates.
* Estimator 2 has a scalar measurement, so its update is a rank-1 correction of a 3×3
  symmetric matrix, no inversion.

Covariances are stored as upper triangles, so they are symmetric by construction; the
measurement updates use the symmetric form ``P − K S Kᵀ``.

The transition (period Δ, u held) updates positions as ``x' = x + Δ (v + v') / 2`` and the
normal velocity with the trapezoidal rule (closed form, the contact force is linear in the
state): explicit Euler made ẋ̂ lead by Δ/2, biasing κ̂ by d Δ ω²/2, and its start-of-period
acceleration biased d̂. The friction term is linearly implicit inside the smoothing band of
the sign function (explicit Euler oscillates there at 1 kHz). See ``docs/estimation.md``
("Discretisation", "Friction step") and for every difference from the paper's printed A, B.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from estimation.params import DekfParams, as_matrix, check_blocks, check_spd

_tanh = math.tanh
_sqrt = math.sqrt  # module globals: a global look-up is cheaper than math.<name> every step


def _health(s: tuple[float, ...], limits: tuple[float, ...]) -> str:
    """Why the state ``s`` is diverged ("" if it is not): non-finite numbers, a covariance
    blow-up, a state beyond the divergence limits, lost positive definiteness."""
    lvar, lx, lv, lpar, npd = limits
    (
        a, b, c, e, mu,
        p00, p01, p11,
        p22, p23, p24, p33, p34, p44,
        f0, k, dd,
        t00, t01, t02, t11, t12, t22,
    ) = s  # fmt: skip
    # one sum catches NaN and ±inf anywhere (inf − inf = nan ≠ 0)
    tot = (
        a + b + c + e + mu + f0 + k + dd
        + p00 + p01 + p11 + p22 + p23 + p24 + p33 + p34 + p44
        + t00 + t01 + t02 + t11 + t12 + t22
    )  # fmt: skip
    reason = ""
    if tot - tot != 0.0:
        reason = "non-finite value in state or covariance"
    elif (
        p00 > lvar or p11 > lvar or p22 > lvar or p33 > lvar or p44 > lvar
        or t00 > lvar or t11 > lvar or t22 > lvar
    ):  # fmt: skip
        reason = "covariance blow-up"
    elif not (
        # |v| ≤ limit as two comparisons (all finite here): no abs() call per value
        -lx <= a <= lx and -lx <= c <= lx and -lv <= b <= lv and -lv <= e <= lv
        and -lpar <= mu <= lpar and -lpar <= f0 <= lpar and -lpar <= k <= lpar and -lpar <= dd <= lpar
    ):  # fmt: skip
        reason = "state outside divergence limits"
    elif p00 <= 0.0 or p11 <= 0.0 or p22 <= 0.0 or p33 <= 0.0 or p44 <= 0.0:
        reason = "state covariance lost positive definiteness"
    elif t00 <= 0.0 or t11 <= 0.0 or t22 <= 0.0:
        reason = "parameter covariance lost positive definiteness"
    else:
        # Sylvester's criterion on the correlation-normalised blocks (scale-free test).
        if 1.0 - p01 * p01 / (p00 * p11) < npd:
            reason = "state covariance lost positive definiteness"
        else:
            r23 = p23 / _sqrt(p22 * p33)
            r24 = p24 / _sqrt(p22 * p44)
            r34 = p34 / _sqrt(p33 * p44)
            if 1.0 - r23 * r23 < npd or 1.0 - r23 * r23 - r24 * r24 - r34 * r34 + 2.0 * r23 * r24 * r34 < npd:
                reason = "state covariance lost positive definiteness"
            else:
                r01 = t01 / _sqrt(t00 * t11)
                r02 = t02 / _sqrt(t00 * t22)
                r12 = t12 / _sqrt(t11 * t22)
                if (
                    1.0 - r01 * r01 < npd
                    or 1.0 - r01 * r01 - r02 * r02 - r12 * r12 + 2.0 * r01 * r02 * r12 < npd
                ):
                    reason = "parameter covariance lost positive definiteness"
    return reason


@dataclass(frozen=True, slots=True)
class Divergence:
    """Why the estimate must not be trusted (:meth:`DualEKF.divergence`).

    ``kind`` is ``"numeric"`` when the filter stopped itself (non-finite numbers, covariance
    blow-up, lost positive definiteness, state beyond :class:`DivergenceLimits`: estimates
    frozen until reset) or ``"physical"`` when it runs but a parameter left its physical range
    (κ̂ < ``min_kappa``, μ̂ outside ``mu_range``)."""

    kind: str
    reason: str


@dataclass(frozen=True)
class DekfEstimate:
    """A snapshot of the DEKF output (all SI)."""

    x_normal: float
    v_normal: float
    x_tangential: float
    v_tangential: float
    mu: float
    f0: float
    kappa: float
    d: float
    force_normal: float
    force_tangential: float
    healthy: bool


class DualEKF:
    """Dual EKF for the HMan finger: state + friction (estimator 1), viscoelasticity (2).

    Call :meth:`step` once per control period with the command *applied during the period
    that just ended* and the measurements taken at its end; afterwards the properties hold the
    filtered estimates at the measurement time. After a divergence (non-finite numbers,
    covariance blow-up, loss of positive definiteness, absurd state) the filter keeps its last
    good estimate, sets :attr:`healthy` to False with a :attr:`fault_reason`, and ignores
    further steps until :meth:`reset`.
    """

    __slots__ = (
        "_cf", "_ck", "_contact", "_cp", "_cx", "_healthy", "_load", "_params", "_phys", "_reason",
        "_s", "_steps",
    )  # fmt: skip

    def __init__(self, params: DekfParams | None = None) -> None:
        self._params = params if params is not None else DekfParams()
        p = self._params
        q = p.q_xi
        qt = p.q_theta
        lim = p.limits
        # Constants, one tuple per piece of the step, unpacked in one go at its top: locals are
        # the fastest thing CPython has, attribute look-ups cost ~20 ns each.
        self._cp = (
            0.5 * p.dt,
            p.dt / p.mass_normal,
            p.dt / p.mass_tangential,
            1.0 / p.friction_velocity_eps,
            q[0][0], q[0][1], q[1][1],
            q[2][2], q[2][3], q[2][4], q[3][3], q[3][4], q[4][4],
            qt[0][0], qt[0][1], qt[0][2], qt[1][1], qt[1][2], qt[2][2],
            p.bilateral,
        )  # fmt: skip
        self._cx = (p.r_xi[0][0], p.r_xi[1][1])
        self._cf = (p.r_theta, 1.0 if p.theta_state_noise else 0.0)
        self._ck = (
            lim.max_variance,
            lim.max_abs_position,
            lim.max_abs_velocity,
            lim.max_abs_parameter,
            -lim.pd_tolerance,
        )
        self._phys = (lim.min_kappa, *lim.mu_range)  # divergence(): asked every cycle
        self.reset()

    # ------------------------------------------------------------------ lifecycle
    def reset(self) -> None:
        """Back to ``params.xi0``, ``theta0``, ``p_xi0``, ``p_theta0``; clears the fault."""
        p = self._params
        x = p.xi0
        t = p.theta0
        px = p.p_xi0
        pt = p.p_theta0
        self._s = (
            x[0], x[1], x[2], x[3], x[4],
            px[0][0], px[0][1], px[1][1],
            px[2][2], px[2][3], px[2][4], px[3][3], px[3][4], px[4][4],
            t[0], t[1], t[2],
            pt[0][0], pt[0][1], pt[0][2], pt[1][1], pt[1][2], pt[2][2],
        )  # fmt: skip
        self._contact = p.bilateral
        self._load = 0.0
        self._healthy = True
        self._reason = ""
        self._steps = 0

    def load_state(
        self,
        xi: Sequence[float],
        p_xi: Sequence[Sequence[float]],
        theta: Sequence[float],
        p_theta: Sequence[Sequence[float]],
    ) -> None:
        """Start from the given estimates and covariances (e.g. a warm start from a previous
        trial on the same object); clears the fault like :meth:`reset`.

        ``p_xi`` must be block diagonal like ``params.p_xi0`` and both covariances symmetric
        positive definite.
        """
        px = as_matrix(p_xi, 5, "p_xi")
        pt = as_matrix(p_theta, 3, "p_theta")
        check_spd(px, "p_xi")
        check_spd(pt, "p_theta")
        check_blocks(px, "p_xi")
        x = tuple(float(v) for v in xi)
        t = tuple(float(v) for v in theta)
        if len(x) != 5 or len(t) != 3 or not all(math.isfinite(v) for v in x + t):
            raise ValueError("xi needs 5 and theta 3 finite values")
        self.reset()
        self._s = (
            x[0], x[1], x[2], x[3], x[4],
            px[0][0], px[0][1], px[1][1],
            px[2][2], px[2][3], px[2][4], px[3][3], px[3][4], px[4][4],
            t[0], t[1], t[2],
            pt[0][0], pt[0][1], pt[0][2], pt[1][1], pt[1][2], pt[2][2],
        )  # fmt: skip

    def reopen_friction(self, variance: float | None = None) -> None:
        """Forget what μ̂'s covariance has learnt: P_μμ back to ``variance`` (default
        ``params.p_xi0[4][4]``), its cross-covariances with x∥, ẋ∥ zeroed; μ̂ itself is kept.

        Called when a sliding starts. While the finger sticks, the smooth sign s(ẋ̂∥) still
        follows the velocity estimate's quantisation jitter, so the filter "measures" a friction
        force that stiction does not produce: μ̂ drifts (towards 0 on some trials) and P_μμ
        collapses, after which the sliding's real friction takes seconds to pull μ̂ back
        (docs/estimation.md, "Friction step")."""
        v = self._params.p_xi0[4][4] if variance is None else float(variance)
        if not (v > 0.0 and math.isfinite(v)):
            raise ValueError(f"reopen_friction: variance must be finite and > 0, got {variance!r}")
        s = list(self._s)
        s[10] = s[12] = 0.0  # P(x∥, μ), P(ẋ∥, μ)
        s[13] = v  # P(μ, μ)
        self._s = tuple(s)

    def reopen_theta(self, p_theta: float | Sequence[float] | Sequence[Sequence[float]]) -> None:
        """Forget what θ̂'s covariance has learnt: P_θ back to ``p_theta`` (a scalar, 3 diagonal
        values or a 3×3 symmetric positive definite matrix); θ̂ itself and ξ̂, P_ξ are kept.

        Called when an indentation starts: the tap before it was an impact, whose force does
        not follow the slow law f⊥ = F0 + κ x⊥ + d ẋ⊥, yet it collapsed P_θ (κ̂ to ±3 N/m on a
        sponge): the indentation's own data then took its whole 20 s to pull θ̂ to the object
        (docs/estimation.md, "Re-opened when an indentation starts")."""
        pt = as_matrix(p_theta, 3, "p_theta")
        check_spd(pt, "p_theta")
        s = list(self._s)
        s[17:23] = (pt[0][0], pt[0][1], pt[0][2], pt[1][1], pt[1][2], pt[2][2])
        self._s = tuple(s)

    # ------------------------------------------------------------------ hot path
    # One period is predict() then the updates the fresh measurements allow. Each piece takes
    # the state tuple and returns the new one; only the public methods check health and store,
    # so step() pays for one check like the fused code it replaced.
    def predict(
        self, u_normal: float, u_tangential: float, f_normal_load: float, in_contact: bool = True
    ) -> bool:
        """Time update of both estimators over the period that just ended (call every period).

        ``u_*``: command (N) applied over that period; ``f_normal_load``: the latest measured f⊥
        (N), the friction load, an *input* (a held-over sample is fine here); ``in_contact``:
        the caller's contact decision (ignored in bilateral mode). Returns False after divergence.
        """
        if not self._healthy:
            return False
        contact, load = self._contact, self._load
        return self._commit_period(
            self._predict(self._s, u_normal, u_tangential, f_normal_load, in_contact), contact, load
        )

    def update_position(self, x_normal_meas: float, x_tangential_meas: float) -> bool:
        """Estimator 1's measurement update with fresh encoder positions (m) at the period's end;
        skip it when the drives' TPDOs did not arrive. Returns False after divergence."""
        if not self._healthy:
            return False
        return self._commit(self._update_position(self._s, x_normal_meas, x_tangential_meas))

    def update_force(self, f_normal_meas: float) -> bool:
        """Estimator 2's measurement update with a *fresh* f⊥ sample (N) at the period's end, at
        the current ξ̂ (so after :meth:`update_position` when both are fresh); skip it when the
        sample is held over. Does nothing out of contact (θ unobservable). False after divergence."""
        if not self._healthy:
            return False
        if not self._contact:
            return True
        return self._commit(self._update_force(self._s, f_normal_meas))

    def step(
        self,
        u_normal: float,
        u_tangential: float,
        x_normal_meas: float,
        x_tangential_meas: float,
        f_normal_meas: float,
        in_contact: bool = True,
    ) -> bool:
        """One period with every measurement fresh: :meth:`predict`, :meth:`update_position`,
        :meth:`update_force`. Returns True if accepted, False after divergence.

        ``u_*``: command (N) applied over the period that just ended; ``x_*_meas``: encoder
        positions (m) at its end; ``f_normal_meas``: measured f⊥ (N) at the same instant;
        ``in_contact``: the caller's contact decision (ignored in bilateral mode).
        """
        if not self._healthy:
            return False
        contact, load = self._contact, self._load
        s = self._predict(self._s, u_normal, u_tangential, f_normal_meas, in_contact)
        s = self._update_position(s, x_normal_meas, x_tangential_meas)
        if self._contact:
            s = self._update_force(s, f_normal_meas)
        return self._commit_period(s, contact, load)

    def period(
        self,
        u_normal: float,
        u_tangential: float,
        f_normal_load: float,
        in_contact: bool,
        x_normal_meas: float | None,
        x_tangential_meas: float,
        f_normal_meas: float | None,
    ) -> bool:
        """One period with the measurements that arrived: :meth:`predict`, then
        :meth:`update_position` unless ``x_normal_meas`` is None (the TPDOs did not arrive), then
        :meth:`update_force` unless ``f_normal_meas`` is None (no fresh sample). The same
        arithmetic as those three calls, with one health check at the end like :meth:`step` (the
        loop's hot path): on a divergence the last good estimate is the one before this period.
        Returns False after divergence."""
        if not self._healthy:
            return False
        contact, load = self._contact, self._load
        s = self._predict(self._s, u_normal, u_tangential, f_normal_load, in_contact)
        if x_normal_meas is not None:
            s = self._update_position(s, x_normal_meas, x_tangential_meas)
        if f_normal_meas is not None and self._contact:
            s = self._update_force(s, f_normal_meas)
        return self._commit_period(s, contact, load)

    def _predict(
        self, s: tuple[float, ...], u_normal: float, u_tangential: float, f_load: float, in_contact: bool
    ) -> tuple[float, ...]:
        """Both time updates; sets the period's contact decision and friction load."""
        (
            hdt, dtmn, dtmt, iveps,
            q00, q01, q11, q22, q23, q24, q33, q34, q44,
            s00, s01, s02, s11, s12, s22, bilateral,
        ) = self._cp  # fmt: skip
        (
            a, b, c, e, mu,
            p00, p01, p11,
            p22, p23, p24, p33, p34, p44,
            f0, k, dd,
            t00, t01, t02, t11, t12, t22,
        ) = s  # fmt: skip
        # float() keeps numpy scalars out of the arithmetic (they are ~3x slower than floats).
        u_normal = float(u_normal)
        u_tangential = float(u_tangential)
        contact = True if (bilateral or in_contact) else False  # noqa: SIM210 (no bool() call)
        if contact:
            # Estimator 2 time update (random walk), only while θ is observable.
            t00 += s00
            t01 += s01
            t02 += s02
            t11 += s11
            t12 += s12
            t22 += s22
            # Trapezoidal normal velocity step (models._normal_step): the model force at the
            # mid-period position, implicit in the damping, d_h = d + Δκ/2.
            dh = dd + hdt * k
            gn = dtmn / (1.0 + 0.5 * dtmn * dh)
            dvn = gn * (u_normal - f0 - k * a - dh * b)
            a10 = -gn * k
            a11 = 1.0 - gn * dh
            load = abs(float(f_load))
        else:
            dvn = dtmn * u_normal
            a10 = 0.0
            a11 = 1.0
            load = 0.0
            # μ is unobservable without a normal load: freeze its random walk.
            q24 = q34 = q44 = 0.0

        # ---- estimator 1, normal block: predict with A_n = [[a00, a01], [a10, a11]]
        # x' = x + Δ (v + v')/2 (exact for the mean acceleration over the period; explicit
        # Euler's x + Δv makes ẋ̂ lead by Δ/2 and biases κ̂), so the position row is Δ/2 times
        # the velocity row plus [1, Δ/2]: a00 = 1 − Δ g κ/2, a01 = Δ − Δ g d_h/2.
        bn = b + dvn
        an = a + hdt * (b + bn)
        a00 = 1.0 + hdt * a10
        a01 = hdt * (1.0 + a11)
        m0 = a00 * p00 + a01 * p01
        m1 = a00 * p01 + a01 * p11
        n00 = a00 * m0 + a01 * m1 + q00
        n01 = a10 * m0 + a11 * m1 + q01
        n11 = a10 * (a10 * p00 + a11 * p01) + a11 * (a10 * p01 + a11 * p11) + q11

        # ---- estimator 1, tangential block: A_t = [[1, a23, a24], [0, a33, a34], [0, 0, 1]]
        # Friction is stiff inside the smoothing band (slope μ n / v_ε): explicit Euler would
        # overshoot and oscillate there once Δ μ n / (m∥ v_ε) > 1, so the friction term is
        # taken linearly implicit, v' = v + g / (1 + α), α = Δ μ n s'(v) / m∥ ≥ 0. Outside the
        # band s' ≈ 0 and this is plain Euler (docs/estimation.md, "Friction step").
        th = _tanh(e * iveps)
        ds = (1.0 - th * th) * iveps
        ml = mu * load
        g = dtmt * (u_tangential - ml * th)
        al = dtmt * ml * ds
        if al > 0.0:
            hi = 1.0 / (1.0 + al)
            en = e + g * hi
            # d/dv and d/dμ of g/(1+α): (g' (1+α) − g α') / (1+α)², s'' = −2 s s' / v_ε.
            gh = g * hi * hi
            a33 = 1.0 - al * hi + gh * 2.0 * dtmt * ml * th * ds * iveps
            a34 = -dtmt * load * th * hi - gh * dtmt * load * ds
        else:
            en = e + g
            a33 = 1.0 - al
            a34 = -dtmt * load * th
        # x∥' = x∥ + Δ (v + v')/2 like the normal axis: a23 = Δ/2 (1 + a33), a24 = Δ/2 a34.
        cn = c + hdt * (e + en)
        a23 = hdt * (1.0 + a33)
        a24 = hdt * a34
        r21 = p23 + a23 * p33 + a24 * p34
        r22 = p24 + a23 * p34 + a24 * p44
        r32 = a33 * p34 + a34 * p44
        self._contact = contact
        self._load = load
        return (
            an, bn, cn, en, mu,
            n00, n01, n11,
            p22 + a23 * p23 + a24 * p24 + a23 * r21 + a24 * r22 + q22,
            a33 * r21 + a34 * r22 + q23,
            r22 + q24,
            a33 * (a33 * p33 + a34 * p34) + a34 * r32 + q33,
            r32 + q34,
            p44 + q44,
            f0, k, dd,
            t00, t01, t02, t11, t12, t22,
        )  # fmt: skip

    def _update_position(
        self, s: tuple[float, ...], x_normal_meas: float, x_tangential_meas: float
    ) -> tuple[float, ...]:
        """Estimator 1's update with η = [x⊥, x∥]: two independent scalar updates (C, R_ξ and
        P_ξ are block diagonal)."""
        rn, rt = self._cx
        (
            a, b, c, e, mu,
            n00, n01, n11,
            n22, n23, n24, n33, n34, n44,
            f0, k, dd,
            t00, t01, t02, t11, t12, t22,
        ) = s  # fmt: skip
        # update with x⊥ (scalar): K = P[:, 0] / S
        si = 1.0 / (n00 + rn)
        y = float(x_normal_meas) - a
        k1 = n01 * si
        a = a + n00 * si * y
        b = b + k1 * y
        # tangential: K = P[:, 0] / S over (x∥, ẋ∥, μ)
        sj = 1.0 / (n22 + rt)
        z = float(x_tangential_meas) - c
        k3 = n23 * sj
        k4 = n24 * sj
        # n00 − n00²/S written as n00·R/S: no cancellation when R ≪ P.
        return (
            a, b, c + n22 * sj * z, e + k3 * z, mu + k4 * z,
            n00 * rn * si, n01 * rn * si, n11 - k1 * n01,
            n22 * rt * sj, n23 * rt * sj, n24 * rt * sj,
            n33 - k3 * n23, n34 - k3 * n24, n44 - k4 * n24,
            f0, k, dd,
            t00, t01, t02, t11, t12, t22,
        )  # fmt: skip

    def _update_force(self, s: tuple[float, ...], f_normal_meas: float) -> tuple[float, ...]:
        """Estimator 2's update with f⊥ and C_θ = [1, x̂⊥, ẋ̂⊥] at the current ξ̂."""
        rth, wsn = self._cf
        (
            a, b, c, e, mu,
            p00, p01, p11,
            p22, p23, p24, p33, p34, p44,
            f0, k, dd,
            t00, t01, t02, t11, t12, t22,
        ) = s  # fmt: skip
        g0 = t00 + t01 * a + t02 * b
        g1 = t01 + t11 * a + t12 * b
        g2 = t02 + t12 * a + t22 * b
        # R_θ plus the variance the estimated regressor x̂⊥ adds, κ̂² P_x⊥ (wsn = 1; 0 = the
        # plain dual EKF). On a stiff object the encoder's quantisation times κ is several
        # times the force noise: without this term θ̂ chases it (docs/estimation.md).
        rv = rth + wsn * (k * k * p00)
        si = 1.0 / (g0 + g1 * a + g2 * b + rv)
        y = (float(f_normal_meas) - (f0 + k * a + dd * b)) * si
        return (
            a, b, c, e, mu,
            p00, p01, p11,
            p22, p23, p24, p33, p34, p44,
            f0 + g0 * y, k + g1 * y, dd + g2 * y,
            t00 - g0 * g0 * si, t01 - g0 * g1 * si, t02 - g0 * g2 * si,
            t11 - g1 * g1 * si, t12 - g1 * g2 * si, t22 - g2 * g2 * si,
        )  # fmt: skip

    def _commit(self, s: tuple[float, ...]) -> bool:
        """Store ``s`` if it passes the health check, else freeze at the last good state."""
        reason = _health(s, self._ck)
        if reason:
            self._fail(reason)
            return False
        self._s = s
        return True

    def _commit_period(self, s: tuple[float, ...], contact: bool, load: float) -> bool:
        """:meth:`_commit` at the end of a period (counted in :attr:`steps`); on divergence the
        last good estimate keeps the contact decision and load it was made under. (The check is
        made here rather than through :meth:`_commit`: one call less on the loop's hot path.)"""
        reason = _health(s, self._ck)
        if reason:
            self._fail(reason)
            self._contact, self._load = contact, load
            return False
        self._s = s
        self._steps += 1
        return True

    def _fail(self, reason: str) -> None:
        self._healthy = False
        self._reason = f"{reason} at step {self._steps}"

    # ------------------------------------------------------------------ read-only view
    @property
    def params(self) -> DekfParams:
        """The configuration this filter was built with."""
        return self._params

    @property
    def healthy(self) -> bool:
        """False once a divergence was detected (estimates frozen until :meth:`reset`)."""
        return self._healthy

    def divergence(self) -> Divergence | None:
        """None while the estimate can be trusted, else why not (no I/O; cheap enough to ask
        every cycle). "Diverged" means :attr:`healthy` is False (the filter froze itself) or
        κ̂ or μ̂ left the physical range of ``params.limits`` (docs/estimation.md)."""
        if not self._healthy:
            return Divergence("numeric", self._reason)
        min_kappa, lo, hi = self._phys
        s = self._s
        if s[15] < min_kappa:
            return Divergence("physical", f"κ̂ = {s[15]:.6g} N/m below {min_kappa:g} at step {self._steps}")
        if not lo <= s[4] <= hi:
            return Divergence("physical", f"μ̂ = {s[4]:.6g} outside [{lo:g}, {hi:g}] at step {self._steps}")
        return None

    @property
    def fault_reason(self) -> str:
        """Why the filter stopped ("" while healthy)."""
        return self._reason

    @property
    def steps(self) -> int:
        """Number of accepted steps since the last reset."""
        return self._steps

    @property
    def in_contact(self) -> bool:
        """Whether the contact model was active in the last accepted step."""
        return self._contact

    @property
    def xi(self) -> tuple[float, float, float, float, float]:
        """ξ̂ = (x⊥, ẋ⊥, x∥, ẋ∥, μ)."""
        s = self._s
        return (s[0], s[1], s[2], s[3], s[4])

    @property
    def theta(self) -> tuple[float, float, float]:
        """θ̂ = (F0, κ, d)."""
        s = self._s
        return (s[14], s[15], s[16])

    @property
    def x_normal(self) -> float:
        """x̂⊥ in m."""
        return self._s[0]

    @property
    def v_normal(self) -> float:
        """ẋ̂⊥ in m/s."""
        return self._s[1]

    @property
    def x_tangential(self) -> float:
        """x̂∥ in m."""
        return self._s[2]

    @property
    def v_tangential(self) -> float:
        """ẋ̂∥ in m/s."""
        return self._s[3]

    @property
    def mu(self) -> float:
        """μ̂ (friction coefficient)."""
        return self._s[4]

    @property
    def f0(self) -> float:
        """F̂0 in N."""
        return self._s[14]

    @property
    def kappa(self) -> float:
        """κ̂ (stiffness) in N/m."""
        return self._s[15]

    @property
    def d(self) -> float:
        """d̂ (viscosity) in N·s/m."""
        return self._s[16]

    @property
    def force_normal(self) -> float:
        """Model f̂⊥ = F̂0 + κ̂ x̂⊥ + d̂ ẋ̂⊥ (0 out of contact): the controller's feed-forward."""
        if not self._contact:
            return 0.0
        s = self._s
        return s[14] + s[15] * s[0] + s[16] * s[1]

    @property
    def force_tangential(self) -> float:
        """Model f̂∥ = μ̂ |f̂⊥| s(ẋ̂∥) (0 out of contact)."""
        s = self._s
        return s[4] * abs(self.force_normal) * _tanh(s[3] * self._cp[3])

    def outputs(self) -> tuple[float, float, float, float, float, float]:
        """(x̂⊥, ẋ̂⊥, x̂∥, ẋ̂∥, f̂⊥, f̂∥) in one call: what the controller takes each cycle (the
        same numbers as the properties of those names, without six property calls)."""
        s = self._s
        a, b, c, e, mu = s[0], s[1], s[2], s[3], s[4]
        fn = s[14] + s[15] * a + s[16] * b if self._contact else 0.0
        return a, b, c, e, fn, mu * abs(fn) * _tanh(e * self._cp[3])

    @property
    def p_xi_diag(self) -> tuple[float, float, float, float, float]:
        """Diagonal of P_ξ."""
        s = self._s
        return (s[5], s[7], s[8], s[11], s[13])

    @property
    def p_theta_diag(self) -> tuple[float, float, float]:
        """Diagonal of P_θ."""
        s = self._s
        return (s[17], s[20], s[22])

    def p_xi(self) -> list[list[float]]:
        """Full 5×5 P_ξ (block diagonal), e.g. for logging or comparison."""
        s = self._s
        return [
            [s[5], s[6], 0.0, 0.0, 0.0],
            [s[6], s[7], 0.0, 0.0, 0.0],
            [0.0, 0.0, s[8], s[9], s[10]],
            [0.0, 0.0, s[9], s[11], s[12]],
            [0.0, 0.0, s[10], s[12], s[13]],
        ]

    def p_theta(self) -> list[list[float]]:
        """Full 3×3 P_θ."""
        s = self._s
        return [
            [s[17], s[18], s[19]],
            [s[18], s[20], s[21]],
            [s[19], s[21], s[22]],
        ]

    def estimate(self) -> DekfEstimate:
        """All estimates as one frozen snapshot."""
        s = self._s
        return DekfEstimate(
            x_normal=s[0],
            v_normal=s[1],
            x_tangential=s[2],
            v_tangential=s[3],
            mu=s[4],
            f0=s[14],
            kappa=s[15],
            d=s[16],
            force_normal=self.force_normal,
            force_tangential=self.force_tangential,
            healthy=self._healthy,
        )
