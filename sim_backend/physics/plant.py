"""The emulated HMan end effector in contact with one object (paper eq. 1 and 2).

Along each finger axis (docs/conventions.md, SI)::

    m⊥ ẍ⊥ = u⊥ − f⊥ − b ẋ⊥ + ω⊥
    m∥ ẍ∥ = u∥ − f∥ − b ẋ∥ + ω∥

with ``u`` the motor command, ``f`` the contact force on the object (:mod:`.contact`,
:mod:`.friction`), ``b`` the robot's own viscous drag and ``ω`` the motor noise: one Gaussian force per
axis and period, held over the period like the command (zero-order hold).

Integration: ``substeps`` semi-implicit Euler sub-steps per period, with every velocity-proportional
term (drag, Kelvin–Voigt ``d``, Hunt–Crossley ``λ δ``) taken implicitly so that stiff damping cannot
destabilise the step.  During an impact phase the sub-step is refined further so that a contact half
period ``π√(m⊥/κ)`` spans at least ``impact_steps`` sub-steps (:data:`IMPACT_STEPS`), and the
touch-down sub-step is rewound to the crossing of the surface.  Out of contact, when the period
provably cannot reach the surface, the free flight is integrated in closed form (one evaluation
instead of ``substeps``): approach and retraction are spent in free space, and this
keeps the emulator's 1 kHz loop cheap.  In slow (Kelvin–Voigt) contact the same holds for periods
that provably stay linear (no lift-off, no stick/slip transition): they are one product with the
exact period map of :mod:`.linear` (:meth:`Plant._linear_contact`), most of an indentation or a slide.

The sub-step code is plain Python on floats: numpy's per-call overhead on scalars would cost more
than the arithmetic.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from hman_driver.config.schema import PlantConfig

from .contact import SurfaceParams, hunt_crossley_x
from .friction import coulomb_substep
from .linear import kv_propagator

# An impact phase starts at touch-down when the approach speed exceeds this (m/s). Below it the
# contact is a slow landing and Kelvin–Voigt governs from the first instant; the force step d·δ̇ that
# this allows at touch-down is below d × 1 mm/s (e.g. 0.03 N for d = 30 N·s/m).
IMPACT_VELOCITY_THRESHOLD_M_PER_S = 1e-3
# Driven contact: if the finger is pushed in faster than it arrived, it is not a free impact; the
# Hunt–Crossley damping then fades into Kelvin–Voigt's d over this time (continuous force).
IMPACT_BLEND_S = 2e-3
# Driven contact, too: the motors press in with more than half the contact force and more than this
# many motor-noise σ (a tap's impact is free, u⊥ = 0: its noise alone never ends the phase).
DRIVEN_PUSH_NOISE_SIGMAS = 10.0
# Minimum sub-steps per half period π√(m/κ) of the finger on the surface during an impact phase.
IMPACT_STEPS = 400

# Motor-noise periods drawn from the generator at once (Plant._refill_noise).
NOISE_BLOCK = 1024

_KEEP = object()


class PlantState(NamedTuple):
    """A snapshot of the plant at the end of the last period (SI, finger frame)."""

    t: float  # s
    x_normal: float
    v_normal: float
    x_tangential: float
    v_tangential: float
    f_normal: float  # f⊥ on the object (≥ 0 unless bilateral)
    f_tangential: float  # f∥ on the object (along the sliding velocity)
    in_contact: bool
    impact_phase: bool


class Plant:
    """Finger mass on two decoupled axes against one surface (or free space).

    ``surface=None`` is free space.  ``bilateral=True`` applies ``f⊥ = F0 + κ x⊥ + d ẋ⊥`` everywhere
    (also pulling, no impacts), as the paper's simulation assumes; friction there is
    ``μ |f⊥| sign(ẋ∥)`` (dissipative also while the surface pulls).  ``in_contact`` is then always true.

    The plant draws from ``rng`` only for the motor noise (two normals per period, drawn in blocks, none if
    ``motor_noise_std_n`` is 0), so the same seed and commands give the same trajectory.
    """

    def __init__(
        self,
        config: PlantConfig,
        surface: SurfaceParams | None,
        rng: np.random.Generator,
        *,
        bilateral: bool = False,
        impact_velocity_threshold_m_per_s: float = IMPACT_VELOCITY_THRESHOLD_M_PER_S,
        impact_blend_s: float = IMPACT_BLEND_S,
        impact_steps: int = IMPACT_STEPS,
    ) -> None:
        if config.mass_normal_kg <= 0 or config.mass_tangential_kg <= 0:
            raise ValueError("plant masses must be > 0")
        if config.substeps < 1:
            raise ValueError("substeps >= 1")
        if config.viscous_drag_ns_per_m < 0 or config.motor_noise_std_n < 0:
            raise ValueError("viscous_drag_ns_per_m >= 0 and motor_noise_std_n >= 0")
        if impact_blend_s <= 0 or impact_steps < 1 or impact_velocity_threshold_m_per_s < 0:
            raise ValueError("impact_blend_s > 0, impact_steps >= 1, threshold >= 0")
        self._config = config
        self._rng = rng
        self._noise_buf: list[float] = []  # motor-noise normals drawn ahead (see _refill_noise)
        self._noise_at = 0
        self._bilateral = bool(bilateral)
        # The exact Kelvin–Voigt period (_linear_contact) is for the unilateral law; the bilateral
        # one (the paper's simulation, also pulling) keeps the sub-steps, and so does a plant
        # without a stiction band (v∥ = 0 would then count as sliding, which the proof excludes).
        self._linear_ok = not self._bilateral and config.stiction_velocity_m_per_s > 0
        self._mn = float(config.mass_normal_kg)
        self._mt = float(config.mass_tangential_kg)
        self._b = float(config.viscous_drag_ns_per_m)
        self._noise = float(config.motor_noise_std_n)
        self._substeps = int(config.substeps)
        self._v_stick = float(config.stiction_velocity_m_per_s)
        self._v_th = float(impact_velocity_threshold_m_per_s)
        self._blend_s = float(impact_blend_s)
        self._push_min = DRIVEN_PUSH_NOISE_SIGMAS * self._noise
        self._impact_steps = int(impact_steps)
        self._free_dt = -1.0  # cache of the closed-form free-flight coefficients for one dt
        self._kv_dt = -1.0  # cache of the exact Kelvin–Voigt period map for one dt and surface
        self._set_surface(surface)
        self.reset()

    # ---------------------------------------------------------------- configuration
    def _set_surface(self, surface: SurfaceParams | None) -> None:
        if self._bilateral and surface is None:
            raise ValueError("bilateral=True needs a surface")
        self._surface = surface
        self._kv_dt = -1.0
        if surface is None:
            self._x0 = math.inf
            self._kappa = self._d = self._mu = 0.0
            self._xe = 0.0
            self._half_period = math.inf
        else:
            self._x0 = float(surface.x0_m)
            self._kappa = float(surface.stiffness_n_per_m)
            self._d = float(surface.viscosity_ns_per_m)
            self._mu = float(surface.friction)
            self._xe = hunt_crossley_x(float(surface.restitution))  # solved once per surface
            self._half_period = math.pi * math.sqrt(self._mn / self._kappa)

    def set_surface(self, surface: SurfaceParams | None) -> None:
        """Swap the object (e.g. a new trial) without touching the finger's state."""
        self._set_surface(surface)
        self._reclassify()

    def reset(
        self,
        x_normal: float = 0.0,
        v_normal: float = 0.0,
        x_tangential: float = 0.0,
        v_tangential: float = 0.0,
        *,
        surface: SurfaceParams | object | None = _KEEP,
        rng: np.random.Generator | None = None,
        t: float = 0.0,
    ) -> None:
        """Put the finger at the given state (default: at rest at home, t = 0).

        A finger placed inside the object starts in slow (Kelvin–Voigt) contact, not in an impact.
        """
        if surface is not _KEEP:
            self._set_surface(surface)  # type: ignore[arg-type]
        if rng is not None:
            self._rng = rng
            self._noise_buf, self._noise_at = [], 0  # the new stream starts at its first draw
        self._t = float(t)
        self._xn = float(x_normal)
        self._vn = float(v_normal)
        self._xt = float(x_tangential)
        self._vt = float(v_tangential)
        self._impact_count = 0
        self._v_in = 0.0
        self._reclassify()

    def _reclassify(self) -> None:
        """Contact flags and reported forces from the current state (no impact phase)."""
        self._impact = False
        self._restituting = False
        self._blend = -1.0
        self._lam = 0.0
        if self._bilateral:
            self._contact = True
        else:
            self._contact = self._xn > self._x0
        self._fn = self._normal_force_now(self._d)
        self._ft = 0.0

    def _normal_force_now(self, c: float) -> float:
        if self._surface is None:
            return 0.0
        delta = self._xn - self._x0
        f = self._kappa * delta + c * self._vn
        if self._bilateral:
            return f
        if delta <= 0.0 or f < 0.0:
            return 0.0
        return f

    # ---------------------------------------------------------------- read-only state
    @property
    def config(self) -> PlantConfig:
        return self._config

    @property
    def surface(self) -> SurfaceParams | None:
        return self._surface

    @property
    def bilateral(self) -> bool:
        return self._bilateral

    @property
    def t(self) -> float:
        return self._t

    @property
    def x_normal(self) -> float:
        return self._xn

    @property
    def v_normal(self) -> float:
        return self._vn

    @property
    def x_tangential(self) -> float:
        return self._xt

    @property
    def v_tangential(self) -> float:
        return self._vt

    @property
    def f_normal(self) -> float:
        """f⊥: normal force on the object at the end of the last period."""
        return self._fn

    @property
    def f_tangential(self) -> float:
        """f∥: friction force on the object at the end of the last period."""
        return self._ft

    @property
    def in_contact(self) -> bool:
        return self._contact

    @property
    def impact_phase(self) -> bool:
        """True while the Hunt–Crossley impact law governs (see docs/physics.md)."""
        return self._impact

    @property
    def impact_count(self) -> int:
        """Impact phases started since the last reset."""
        return self._impact_count

    @property
    def last_impact_velocity_m_per_s(self) -> float:
        """Approach speed of the latest impact (0 if none since reset)."""
        return self._v_in

    @property
    def state(self) -> PlantState:
        return PlantState(
            self._t,
            self._xn,
            self._vn,
            self._xt,
            self._vt,
            self._fn,
            self._ft,
            self._contact,
            self._impact,
        )

    # ---------------------------------------------------------------- dynamics
    def step(self, u_normal: float, u_tangential: float, dt: float) -> None:
        """Advance one control period ``dt`` (s) under the held commands ``u`` (N, finger frame)."""
        if not dt > 0.0:
            raise ValueError("dt > 0")
        noise = self._noise
        if noise > 0.0:
            # This period's two motor-noise normals, inline (a method call cost as much as the
            # exact contact period's arithmetic): see _refill_noise.
            i = self._noise_at
            buf = self._noise_buf
            if i >= len(buf):
                buf = self._refill_noise()
                i = 0
            self._noise_at = i + 2
            fdn = u_normal + noise * buf[i]
            fdt = u_tangential + noise * buf[i + 1]
        else:
            fdn = float(u_normal)
            fdt = float(u_tangential)
        if self._contact:
            if self._linear_ok and not self._impact and self._linear_contact(fdn, fdt, dt):
                self._t += dt
                return
        elif self._free_flight(fdn, fdt, dt):
            self._t += dt
            return
        if self._bilateral:
            self._step_bilateral(fdn, fdt, dt)
        else:
            self._step_unilateral(fdn, fdt, dt)
        self._t += dt

    def _refill_noise(self) -> list[float]:
        """The next ``NOISE_BLOCK`` periods of motor-noise normals (two per period). Drawn from
        ``rng`` in blocks: numpy's Generator gives the same sequence for one draw of 2·k values as
        for k draws of 2 (its normals keep no state between calls), and one call costs about as
        much as the two floats' arithmetic for a whole period."""
        self._noise_buf = self._rng.standard_normal(2 * NOISE_BLOCK).tolist()
        return self._noise_buf

    def _free_coeffs(self, dt: float) -> tuple[float, float, float, float]:
        """Closed-form free flight of ``m ẍ = F − b ẋ`` over ``dt``, for both masses.

        ``v' = v·a + F·p``, ``x' = x + v·q + F·r`` (per axis); cached for the last ``dt``.
        """
        if dt != self._free_dt:
            coeffs = []
            for m in (self._mn, self._mt):
                if self._b > 0.0:
                    tau = m / self._b
                    a = math.exp(-dt / tau)
                    q = -tau * math.expm1(-dt / tau)  # τ(1 − a), without cancellation
                    p = q / m
                    r = (dt - q) / self._b
                else:
                    a, q, p, r = 1.0, dt, dt / m, 0.5 * dt * dt / m
                coeffs.append((a, q, p, r))
            self._free_coeffs_n, self._free_coeffs_t = coeffs
            self._free_dt = dt
        return self._free_coeffs_n + self._free_coeffs_t  # type: ignore[return-value]

    def _free_flight(self, fdn: float, fdt: float, dt: float) -> bool:
        """Integrate a period in closed form if the finger provably stays off the surface."""
        an, qn, pn, rn, at, qt, pt, rt = self._free_coeffs(dt)
        vn = self._vn
        vn_end = vn * an + fdn * pn
        # Under a constant force and linear drag the velocity is monotone over the period, so the
        # furthest the finger can travel towards the surface is dt·max(0, v_start, v_end).
        reach = vn if vn > vn_end else vn_end
        if reach > 0.0 and self._xn + reach * dt >= self._x0:
            return False
        self._xn += vn * qn + fdn * rn
        self._vn = vn_end
        vt = self._vt
        self._xt += vt * qt + fdt * rt
        self._vt = vt * at + fdt * pt
        self._fn = 0.0
        self._ft = 0.0
        return True

    def _kv_map(self, dt: float) -> tuple[float, ...]:
        """The exact Kelvin–Voigt period map for ``dt`` (:func:`.linear.kv_propagator`) followed by
        the bound factors of :meth:`_linear_contact`; cached per surface and ``dt``."""
        if dt != self._kv_dt:
            kappa, d, mn, b = self._kappa, self._d, self._mn, self._b
            at, pt = self._free_coeffs(dt)[4::2]
            self._kv = (
                *kv_propagator(mn, self._mt, b, kappa, d, self._mu, dt),
                # |m⊥ a⊥| = |κ(δ − δ*) + (d + b)v⊥| ≤ √(2E)·√(κ + (d + b)²/m⊥) and
                # |f⊥ − u⊥| = |κ(δ − δ*) + d v⊥| ≤ √(2E)·√(κ + d²/m⊥) (Cauchy–Schwarz)
                math.sqrt(kappa + (d + b) ** 2 / mn) / mn,
                math.sqrt(kappa + d * d / mn),
                1.0 / math.sqrt(mn),  # |v⊥| ≤ √(2E)/√m⊥
                1.0 / math.sqrt(kappa),  # |δ − δ*| ≤ √(2E)/√κ
                at,  # free flight along ∥ (the comparison solution of the sliding test)
                pt,
            )
            self._kv_dt = dt
        return self._kv

    def _linear_contact(self, fdn: float, fdt: float, dt: float) -> bool:
        """Integrate a period of Kelvin–Voigt contact exactly (:mod:`.linear`) if it provably stays
        linear: δ > 0 and f⊥ > 0 throughout, and the finger either stuck along ∥ with
        ``|u∥| ≤ μ f⊥`` throughout or sliding one way outside the stiction band throughout.

        The proof: about the period's equilibrium (δ* = u⊥/κ, v⊥ = 0) the energy
        ``E = κ(δ − δ*)²/2 + m⊥ v⊥²/2`` cannot grow (d + b ≥ 0), which bounds |v⊥|, |a⊥| and
        |f⊥ − u⊥| over the period; f⊥ and δ also move at most dt·max|ḟ⊥| and dt·max|v⊥|. Along ∥,
        v∥ is compared with the solution under the largest friction the bounds allow (the
        comparison solution is monotone, so its end and start bound it).
        Returns False (nothing changed) when any of this fails: the sub-steps then take the period.
        """
        (dd, dv, du, vd, vv, vu, td, tv, tu, tt, tf, xd, xv, xu, xt, xf,
         k_acc, k_force, inv_sqrt_m, inv_sqrt_k, at, pt) = (
            self._kv if dt == self._kv_dt else self._kv_map(dt)
        )  # fmt: skip
        kappa, d = self._kappa, self._d
        delta = self._xn - self._x0
        vn = self._vn
        delta_eq = fdn / kappa
        ed = delta - delta_eq
        r = math.sqrt(kappa * ed * ed + self._mn * vn * vn)  # √(2E)
        a_max = r * k_acc
        v_max = r * inv_sqrt_m
        v_reach = (vn if vn > 0.0 else -vn) + dt * a_max
        if v_reach < v_max:
            v_max = v_reach
        fn0 = kappa * delta + d * vn
        dfn = dt * (kappa * v_max + d * a_max)
        df_energy = r * k_force
        fn_lo = fn0 - dfn
        if fn_lo < fdn - df_energy:
            fn_lo = fdn - df_energy
        if fn_lo <= 0.0 or (delta - dt * v_max <= 0.0 and delta_eq - r * inv_sqrt_k <= 0.0):
            return False
        delta_end = dd * delta + dv * vn + du * fdn
        vn_end = vd * delta + vv * vn + vu * fdn
        fn_end = kappa * delta_end + d * vn_end
        if delta_end <= 0.0 or fn_end <= 0.0:  # rounding at a bound of zero: let the sub-steps decide
            return False
        mu, v_stick = self._mu, self._v_stick
        vt = self._vt
        fc_lo = mu * fn_lo
        if vt == 0.0 and -fc_lo <= fdt <= fc_lo and fc_lo > 0.0:
            ft = fdt  # stuck throughout: the force that holds the finger; v∥ stays 0
        else:
            if mu == 0.0:
                sg = 1.0  # no friction: the coupling terms are 0 and ∥ is free flight
            else:
                fn_hi = fn0 + dfn
                if fn_hi > fdn + df_energy:
                    fn_hi = fdn + df_energy
                if vt >= v_stick:
                    sg = 1.0
                    if vt * at + (fdt - mu * fn_hi) * pt < v_stick:  # v∥ under the most friction
                        return False
                elif vt <= -v_stick:
                    sg = -1.0
                    if vt * at + (fdt + mu * fn_hi) * pt > -v_stick:
                        return False
                else:
                    return False
            self._xt += sg * (xd * delta + xv * vn + xu * fdn) + xt * vt + xf * fdt
            self._vt = vt = sg * (td * delta + tv * vn + tu * fdn) + tt * vt + tf * fdt
            ft = sg * mu * fn_end
        self._xn = self._x0 + delta_end
        self._vn = vn_end
        self._fn = fn_end
        # What _report_friction gives for this end state, without the call: the bounds above keep
        # |v∥| ≥ v_stick when sliding (kinetic μ f⊥) and |u∥| ≤ μ f⊥ when stuck (the holding force).
        self._ft = ft
        return True

    def _step_unilateral(self, fdn: float, fdt: float, dt: float) -> None:
        mn, mt, b = self._mn, self._mt, self._b
        x0, kappa, d, mu = self._x0, self._kappa, self._d, self._mu
        v_th, v_stick = self._v_th, self._v_stick
        xn, vn, xt, vt = self._xn, self._vn, self._xt, self._vt
        contact, impact = self._contact, self._impact
        restituting, blend, lam, v_in = self._restituting, self._blend, self._lam, self._v_in
        n = self._substeps
        n_impact = max(n, math.ceil(dt * self._impact_steps / self._half_period))
        if impact:
            n = n_impact
        h = dt / n
        c = d
        ft = 0.0
        den_kv = 1.0 + h * (d + b) / mn  # the implicit denominators below, for c = d and for c = 0
        den_free = 1.0 + h * b / mn
        stick_band = v_stick > 0.0  # v = 0 is inside the band (coulomb_substep's stick test applies)
        i = 0
        while i < n:
            i += 1
            delta = xn - x0
            if delta > 0.0:
                if contact and not impact:
                    # Slow (Kelvin–Voigt) contact, most of an indentation or a slide: none of the
                    # touch-down and impact branches below apply, and the denominator is the
                    # precomputed one (the same expression: bit-identical).
                    c = d
                    den = den_kv
                else:
                    if not contact:
                        contact = True
                        v_cross = vn - (delta / vn) * fdn / mn if vn > 0.0 else vn
                        if v_cross > v_th:
                            # Touch-down fast enough to be an impact: Hunt–Crossley with λ matched to
                            # this approach speed. The surface was crossed τ = δ/ẋ⊥ ago, inside the
                            # last sub-step, without any contact force: rewind both axes to the
                            # crossing (free flight, first order) so no spurious κδ²/2 enters the
                            # impact, and integrate the rest of the period with impact sub-steps.
                            tau = delta / vn
                            xn = x0
                            vn = v_cross
                            xt -= tau * vt
                            vt -= tau * fdt / mt
                            delta = 0.0
                            remaining = (n - i + 1) * h + tau
                            n = max(1, math.ceil(remaining * n_impact / dt))
                            h = remaining / n
                            den_kv = 1.0 + h * (d + b) / mn
                            den_free = 1.0 + h * b / mn
                            i = 1
                            impact, restituting, blend = True, False, -1.0
                            v_in = vn
                            lam = self._xe * kappa / vn
                            self._impact_count += 1
                    if impact:
                        c = lam * delta
                        if restituting:
                            if vn >= 0.0:
                                # Pushed back in after maximum deformation: here δ̇ = 0, so HC and KV
                                # give the same force and the switch is seamless.
                                impact = False
                                c = d
                        elif vn < 0.0:
                            restituting = True  # past maximum deformation
                        elif blend < 0.0 and (
                            vn > v_in + v_th
                            or (fdn > self._push_min and fdn > 0.5 * (kappa + lam * vn) * delta)
                        ):
                            # Driven in faster than it arrived, or pressed in by the motors: not a
                            # free impact. (A force-mode indentation landing at 5 mm/s under a 1 N
                            # push is never faster than it arrived: with the speed test alone it
                            # stayed Hunt–Crossley, λ = xκ/v_in ≈ 4e5 N·s/m², for 1.3 s.)
                            blend = 0.0
                        if impact and blend >= 0.0:
                            s = blend / self._blend_s
                            if s >= 1.0:
                                impact = False
                                c = d
                            else:
                                c += (d - c) * s
                                blend += h
                    else:
                        c = d
                    den = 1.0 + h * (c + b) / mn
                kd = kappa * delta
                vn_new = (vn + h * (fdn - kd) / mn) / den
                fn = kd + c * vn_new
                if fn < 0.0:
                    # A surface never pulls: the finger leaves faster than the surface recovers.
                    fn = 0.0
                    vn_new = (vn + h * fdn / mn) / den_free
            else:
                if contact:
                    contact = False
                    impact = False  # separation ends any impact phase
                fn = 0.0
                vn_new = (vn + h * fdn / mn) / den_free
            xn += h * vn_new
            vn = vn_new
            fc = mu * fn
            if vt == 0.0 and stick_band and fc != 0.0 and -fc <= (f_hold := fdt + mt * vt / h) <= fc:
                # Stuck and staying stuck (most sub-steps of an indentation): coulomb_substep's
                # stick test with the same expressions, without the call; v stays 0.
                ft = f_hold
            else:
                vt, ft = coulomb_substep(vt, fdt, fc, mt, h, b, v_stick)
            xt += h * vt
        delta = xn - x0
        if contact and delta <= 0.0:
            # Lift-off inside the last sub-step: the flags describe the end-of-period state.
            contact = impact = False
        self._xn, self._vn, self._xt, self._vt = xn, vn, xt, vt
        self._contact, self._impact = contact, impact
        self._restituting, self._blend, self._lam, self._v_in = restituting, blend, lam, v_in
        # Report the force at the end-of-period state (what a sensor sampling now would see). A
        # touch-down inside the last sub-step is processed (and felt) from the next sub-step on.
        fn = 0.0
        if contact:
            if impact:
                c = lam * delta
                if blend >= 0.0:
                    c += (d - c) * min(1.0, blend / self._blend_s)
            else:
                c = d
            fn = kappa * delta + c * vn
            if fn < 0.0:
                fn = 0.0
        self._fn = fn
        self._ft = _report_friction(ft, vt, mu * fn, v_stick)

    def _step_bilateral(self, fdn: float, fdt: float, dt: float) -> None:
        mn, mt, b = self._mn, self._mt, self._b
        x0, kappa, d, mu, v_stick = self._x0, self._kappa, self._d, self._mu, self._v_stick
        xn, vn, xt, vt = self._xn, self._vn, self._xt, self._vt
        n = self._substeps
        h = dt / n
        den = 1.0 + h * (d + b) / mn
        ft = 0.0
        for _ in range(n):
            kd = kappa * (xn - x0)
            vn_new = (vn + h * (fdn - kd) / mn) / den
            fn = kd + d * vn_new
            xn += h * vn_new
            vn = vn_new
            # Friction grows with the magnitude of the normal force, also while the bilateral
            # surface pulls: a pulling surface must not accelerate the finger along it.
            vt, ft = coulomb_substep(vt, fdt, mu * abs(fn), mt, h, b, v_stick)
            xt += h * vt
        self._xn, self._vn, self._xt, self._vt = xn, vn, xt, vt
        self._fn = fn = kappa * (xn - x0) + d * vn
        self._ft = _report_friction(ft, vt, mu * abs(fn), v_stick)


def _report_friction(f_last: float, v: float, f_coulomb: float, v_stick: float) -> float:
    """Friction at the end-of-period state: kinetic if sliding, else the last static force bounded
    by the end-of-period ``|μ f⊥|``."""
    if v >= v_stick:
        return f_coulomb
    if v <= -v_stick:
        return -f_coulomb
    f_max = abs(f_coulomb)
    return f_max if f_last > f_max else (-f_max if f_last < -f_max else f_last)


__all__ = [
    "IMPACT_BLEND_S",
    "IMPACT_STEPS",
    "IMPACT_VELOCITY_THRESHOLD_M_PER_S",
    "Plant",
    "PlantState",
]
