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

    __slots__ = ("_c", "_contact", "_healthy", "_load", "_params", "_reason", "_s", "_steps")

    def __init__(self, params: DekfParams | None = None) -> None:
        self._params = params if params is not None else DekfParams()
        p = self._params
        q = p.q_xi
        qt = p.q_theta
        lim = p.limits
        # Constants unpacked in one go at the top of step(): locals are the fastest thing
        # CPython has, attribute look-ups cost ~20 ns each.
        self._c = (
            0.5 * p.dt,
            p.dt / p.mass_normal,
            p.dt / p.mass_tangential,
            1.0 / p.friction_velocity_eps,
            p.r_xi[0][0],
            p.r_xi[1][1],
            q[0][0],
            q[0][1],
            q[1][1],
            q[2][2],
            q[2][3],
            q[2][4],
            q[3][3],
            q[3][4],
            q[4][4],
            qt[0][0],
            qt[0][1],
            qt[0][2],
            qt[1][1],
            qt[1][2],
            qt[2][2],
            p.r_theta,
            1.0 if p.theta_state_noise else 0.0,
            p.bilateral,
            lim.max_variance,
            lim.max_abs_position,
            lim.max_abs_velocity,
            lim.max_abs_parameter,
            -lim.pd_tolerance,
        )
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

    # ------------------------------------------------------------------ hot path
    def step(
        self,
        u_normal: float,
        u_tangential: float,
        x_normal_meas: float,
        x_tangential_meas: float,
        f_normal_meas: float,
        in_contact: bool = True,
    ) -> bool:
        """Advance one period. Returns True if the step was accepted, False after divergence.

        ``u_*``: command (N) applied over the period that just ended; ``x_*_meas``: encoder
        positions (m) at its end; ``f_normal_meas``: measured f⊥ (N) at the same instant;
        ``in_contact``: the caller's contact decision (ignored in bilateral mode).
        """
        if not self._healthy:
            return False
        (
            hdt, dtmn, dtmt, iveps, rn, rt,
            q00, q01, q11, q22, q23, q24, q33, q34, q44,
            s00, s01, s02, s11, s12, s22, rth, wsn,
            bilateral, lvar, lx, lv, lpar, npd,
        ) = self._c  # fmt: skip
        (
            a, b, c, e, mu,
            p00, p01, p11,
            p22, p23, p24, p33, p34, p44,
            f0, k, dd,
            t00, t01, t02, t11, t12, t22,
        ) = self._s  # fmt: skip

        # float() keeps numpy scalars out of the arithmetic (they are ~3x slower than floats).
        u_normal = float(u_normal)
        u_tangential = float(u_tangential)
        x_normal_meas = float(x_normal_meas)
        x_tangential_meas = float(x_tangential_meas)
        f_normal_meas = float(f_normal_meas)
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
            load = abs(f_normal_meas)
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
        # update with x⊥ (scalar): K = P[:, 0] / S
        si = 1.0 / (n00 + rn)
        y = x_normal_meas - an
        k0 = n00 * si
        k1 = n01 * si
        a = an + k0 * y
        b = bn + k1 * y
        # n00 − n00²/S written as n00·R/S: no cancellation when R ≪ P.
        p00 = n00 * rn * si
        p01 = n01 * rn * si
        p11 = n11 - k1 * n01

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
        n22 = p22 + a23 * p23 + a24 * p24 + a23 * r21 + a24 * r22 + q22
        n23 = a33 * r21 + a34 * r22 + q23
        n24 = r22 + q24
        n33 = a33 * (a33 * p33 + a34 * p34) + a34 * r32 + q33
        n34 = r32 + q34
        n44 = p44 + q44
        si = 1.0 / (n22 + rt)
        y = x_tangential_meas - cn
        k2 = n22 * si
        k3 = n23 * si
        k4 = n24 * si
        c = cn + k2 * y
        e = en + k3 * y
        mu = mu + k4 * y
        p22 = n22 * rt * si
        p23 = n23 * rt * si
        p24 = n24 * rt * si
        p33 = n33 - k3 * n23
        p34 = n34 - k3 * n24
        p44 = n44 - k4 * n24

        # ---- estimator 2: force measurement with C_θ = [1, x̂⊥, ẋ̂⊥] at the new ξ̂
        if contact:
            g0 = t00 + t01 * a + t02 * b
            g1 = t01 + t11 * a + t12 * b
            g2 = t02 + t12 * a + t22 * b
            # R_θ plus the variance the estimated regressor x̂⊥ adds, κ̂² P_x⊥ (wsn = 1; 0 = the
            # plain dual EKF). On a stiff object the encoder's quantisation times κ is several
            # times the force noise: without this term θ̂ chases it (docs/estimation.md).
            rv = rth + wsn * (k * k * p00)
            si = 1.0 / (g0 + g1 * a + g2 * b + rv)
            y = (f_normal_meas - (f0 + k * a + dd * b)) * si
            f0 += g0 * y
            k += g1 * y
            dd += g2 * y
            t00 -= g0 * g0 * si
            t01 -= g0 * g1 * si
            t02 -= g0 * g2 * si
            t11 -= g1 * g1 * si
            t12 -= g1 * g2 * si
            t22 -= g2 * g2 * si

        # ---- health: one sum catches NaN and ±inf anywhere (inf − inf = nan ≠ 0)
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
        elif (
            abs(a) > lx or abs(c) > lx or abs(b) > lv or abs(e) > lv
            or abs(mu) > lpar or abs(f0) > lpar or abs(k) > lpar or abs(dd) > lpar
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
                r23 = p23 / math.sqrt(p22 * p33)
                r24 = p24 / math.sqrt(p22 * p44)
                r34 = p34 / math.sqrt(p33 * p44)
                if (
                    1.0 - r23 * r23 < npd
                    or 1.0 - r23 * r23 - r24 * r24 - r34 * r34 + 2.0 * r23 * r24 * r34 < npd
                ):
                    reason = "state covariance lost positive definiteness"
                else:
                    r01 = t01 / math.sqrt(t00 * t11)
                    r02 = t02 / math.sqrt(t00 * t22)
                    r12 = t12 / math.sqrt(t11 * t22)
                    if (
                        1.0 - r01 * r01 < npd
                        or 1.0 - r01 * r01 - r02 * r02 - r12 * r12 + 2.0 * r01 * r02 * r12 < npd
                    ):
                        reason = "parameter covariance lost positive definiteness"
        if reason:
            self._healthy = False
            self._reason = f"{reason} at step {self._steps}"
            return False

        self._s = (
            a, b, c, e, mu,
            p00, p01, p11,
            p22, p23, p24, p33, p34, p44,
            f0, k, dd,
            t00, t01, t02, t11, t12, t22,
        )  # fmt: skip
        self._contact = contact
        self._load = load
        self._steps += 1
        return True

    # ------------------------------------------------------------------ read-only view
    @property
    def params(self) -> DekfParams:
        """The configuration this filter was built with."""
        return self._params

    @property
    def healthy(self) -> bool:
        """False once a divergence was detected (estimates frozen until :meth:`reset`)."""
        return self._healthy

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
        return s[4] * abs(self.force_normal) * _tanh(s[3] * self._c[3])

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
