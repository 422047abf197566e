"""Indentation: x⊥r = A sin(ωτ) + offset from the surface, τ ∈ (0, duration] (paper: A = offset
= 0.01 m, ω = 8 rad/s, 20 s).

On an object so stiff that κ_probe·(A + offset) > ``max_force_n`` (the paper's 2 cm would need
~3 kN on steel, far beyond the saturation M, and a saturated indentation holds the force constant
and excites nothing), the same sine is commanded as a force between min_force_n and max_force_n
(force mode): the paper adjusts its trajectory "according to the allowed surface deformation",
and on steel the allowed deformation is a few µm, below what position control can command.
The paper's soft objects keep its trajectory. On a stiff object the force sine's ω is raised with
√κ_probe (:func:`force_frequency`), so the indentation velocity clears the encoder's resolution.
The approach moves quickly to 1 mm off the surface, then slowly in, so a stiff object is not
struck.

The entry is bounded (``max_entry_travel_m`` beyond where it should end, ``max_entry_s``): a
surface that gives way under it (the force-mode entry presses at ``min_force_n`` until the force
is there) would otherwise let the finger creep on to the workspace limit, 25 s later in a soak
trial; the :class:`ActionError` is the supervisor's ``action`` condition (quick stop or retract)."""

from __future__ import annotations

import math

from hman_driver.config.schema import IndentationConfig
from hman_driver.robot import RobotState

from .base import Action, ActionError, Context, Setpoint, min_jerk, move_time

STANDOFF_M = 0.001


def indentation_scale(cfg: IndentationConfig, kappa_probe: float | None) -> float:
    """s ∈ (0, 1]: 1 unless the probe stiffness says the full indentation would exceed max_force_n."""
    depth = cfg.offset_m + cfg.amplitude_m
    if not kappa_probe or kappa_probe <= 0 or depth <= 0:
        return 1.0
    return min(1.0, cfg.max_force_n / (kappa_probe * depth))


def indentation_reference(
    cfg: IndentationConfig, surface_x: float, tau: float, scale: float = 1.0
) -> tuple[float, float]:
    """The paper's position reference and its velocity at τ (s since the oscillation started):
    x⊥r = surface + s·(offset + A sin ωτ)."""
    a, w = scale * cfg.amplitude_m, cfg.angular_frequency_rad_per_s
    return surface_x + scale * cfg.offset_m + a * math.sin(w * tau), a * w * math.cos(w * tau)


def force_frequency(cfg: IndentationConfig, kappa_probe: float | None) -> float:
    """ω of the force sine: the paper's ω, raised on stiff objects to ω·√(κ_probe/κ_ref) (at most
    ``max_force_angular_frequency_rad_per_s``; κ_ref = ``force_frequency_kappa_n_per_m``, 0 = off).
    The indentation velocity amplitude is ω·ΔF/κ: at 8 rad/s and 3.5 N it is 0.15 mm/s on steel,
    below one encoder step per period, and d·ẋ is lost in the force noise; √κ keeps ω a fixed
    fraction of the contact's natural frequency √(κ/m⊥)."""
    w = cfg.angular_frequency_rad_per_s
    kref = cfg.force_frequency_kappa_n_per_m
    if kref <= 0 or not kappa_probe or kappa_probe <= kref:
        return w
    return max(w, min(cfg.max_force_angular_frequency_rad_per_s, w * math.sqrt(kappa_probe / kref)))


def indentation_force(cfg: IndentationConfig, tau: float, omega: float | None = None) -> float:
    """The force reference of a stiff object's indentation: the same sine between min_force_n and
    max_force_n, starting at its minimum (continuous with the entry); ω = ``omega`` or the paper's."""
    mid = 0.5 * (cfg.max_force_n + cfg.min_force_n)
    amp = 0.5 * (cfg.max_force_n - cfg.min_force_n)
    w = cfg.angular_frequency_rad_per_s if omega is None else omega
    return mid - amp * math.cos(w * tau)


class Indentation(Action):
    name = "indentation"

    def __init__(self, cfg: IndentationConfig) -> None:
        self.cfg = cfg
        self.scale = 1.0
        self.omega = cfg.angular_frequency_rad_per_s

    @property
    def force_mode(self) -> bool:
        return self.scale < 1.0

    def begin(self, t: float, st: RobotState, ctx: Context) -> None:
        super().begin(t, st, ctx)
        self.scale = indentation_scale(self.cfg, ctx.kappa_probe)
        if self.force_mode:
            self.omega = force_frequency(self.cfg, ctx.kappa_probe)
            ctx.event(
                t,
                self.name,
                f"stiff object (κ_probe = {ctx.kappa_probe:.0f} N/m): force sine "
                f"{self.cfg.min_force_n}–{self.cfg.max_force_n} N at {self.omega:.1f} rad/s "
                "instead of the 2 cm position sine",
            )
        else:
            self.omega = self.cfg.angular_frequency_rad_per_s
        self.x_t = st.x_tangential
        self.a = st.x_normal
        self.standoff = ctx.surface() - STANDOFF_M
        self.b = ctx.surface() + self.scale * self.cfg.offset_m
        # where the entry ends: the force-mode press stays within min_force_n/κ_probe of the surface
        self.entry_end = ctx.surface() if self.force_mode else self.b
        if self.a < self.standoff:
            self.t_move = move_time(self.standoff - self.a, speed=0.02, minimum=0.3)
            self._phase(t, ctx, "approach")
        else:  # already at or in the surface (e.g. after the probe)
            self.standoff = self.a
            self._phase(t, ctx, "enter")

    def step(self, t: float, st: RobotState, ctx: Context) -> Setpoint:
        cfg = self.cfg
        tau = t - self.t_phase
        if self.phase == "approach":
            r, rd = min_jerk(self.a, self.standoff, self.t_move, tau)
            if tau >= self.t_move:
                self._phase(t, ctx, "enter")
            return Setpoint(r, rd, self.x_t, 0.0)
        if self.phase == "enter":
            self._check_entry(tau, st)
            if self.force_mode:
                # press with the minimum force until the contact has settled
                if tau >= cfg.approach_s and st.force_normal > 0.5 * cfg.min_force_n:
                    self._phase(t, ctx, "indent")
                return Setpoint(st.x_normal, 0.0, self.x_t, 0.0, force_normal=cfg.min_force_n)
            r, rd = min_jerk(self.standoff, self.b, cfg.approach_s, tau)
            if tau >= cfg.approach_s:
                self._phase(t, ctx, "indent")
            return Setpoint(r, rd, self.x_t, 0.0)
        done = tau >= cfg.duration_s
        if self.force_mode:
            return Setpoint(
                st.x_normal,
                0.0,
                self.x_t,
                0.0,
                done=done,
                force_normal=indentation_force(cfg, tau, self.omega),
            )
        r, rd = indentation_reference(cfg, ctx.surface(), tau, self.scale)
        return Setpoint(r, rd, self.x_t, 0.0, done=done)

    def _check_entry(self, tau: float, st: RobotState) -> None:
        """The entry's travel and time bounds: :class:`ActionError` naming the one exceeded."""
        cfg = self.cfg
        beyond = st.x_normal - self.entry_end
        if beyond > cfg.max_entry_travel_m:
            raise ActionError(
                f"indentation: the entry went {beyond * 1e3:.1f} mm beyond its end point x⊥ = "
                f"{self.entry_end:.5f} m (limit actions.indentation.max_entry_travel_m = "
                f"{cfg.max_entry_travel_m} m, f⊥ = {st.force_normal:.2f} N): the surface gave way"
            )
        if tau > cfg.max_entry_s:
            raise ActionError(
                f"indentation: no contact force after {tau:.2f} s of entry (limit actions.indentation."
                f"max_entry_s = {cfg.max_entry_s} s, f⊥ = {st.force_normal:.2f} N at x⊥ = {st.x_normal:.5f} m)"
            )
