"""Find the surface: a slow approach along +⊥ until the normal force crosses a threshold, then a
two-point force probe that gives a first stiffness and a better surface position, used to scale
the later actions to the object (real objects span 10² … 10⁵ N/m).

Probe: command ``probe_force_n`` in force mode (lightly damped) and hold until settled (point 1),
then twice that (point 2).
Each point is the mean force and position over the end of its hold, once the contact transients
have settled: κ = Δf/Δx; the surface is where the line through both points crosses the contact
threshold force. Force mode works on any stiffness, where a position step of a few µm on steel
would not move the force at all."""

from __future__ import annotations

from collections import deque

from hman_driver.config.schema import SurfaceSearchConfig
from hman_driver.robot import RobotState

from .base import Action, ActionError, Context, Setpoint

_AVERAGE_S = 0.05  # each point is the mean over 50 ms once the hold has settled
SETTLED_M_PER_S = 0.5e-3
# The creep rate is the position change over this window, not the instantaneous v⊥: at 1 kHz one
# encoder step per cycle is ~1 mm/s, so a creep of 1-2 mm/s reads 0 on some cycles and would pass
# a 0.5 mm/s test on v⊥ (a viscous foam then probes 3x too stiff).
SETTLE_WINDOW_S = 0.1
MAX_HOLD_S = 3.0


class SurfaceSearch(Action):
    name = "surface_search"

    def __init__(self, cfg: SurfaceSearchConfig, damping_ns_per_m: float = 30.0) -> None:
        self.cfg = cfg
        # light damping, so a soft object settles under the probe force within a second
        self.damping = damping_ns_per_m

    def begin(self, t: float, st: RobotState, ctx: Context) -> None:
        super().begin(t, st, ctx)
        self.x_start = st.x_normal
        self.x_t = st.x_tangential
        self.points: list[tuple[float, float]] = []
        self._phase(t, ctx, "approach")

    def _start_hold(self, t: float, ctx: Context, phase: str, force: float) -> None:
        self.sum_f = self.sum_x = 0.0
        self.n = 0
        self.force = force
        self.t_avg: float | None = None  # when the averaging window began (after settling)
        self._recent: deque[tuple[float, float]] = deque()  # (t, x⊥) over the last SETTLE_WINDOW_S
        self._phase(t, ctx, phase)

    def _creep(self, t: float, x: float) -> float:
        """|Δx⊥|/Δt over the last ``SETTLE_WINDOW_S`` (inf until the window is full)."""
        recent = self._recent
        recent.append((t, x))
        while len(recent) > 1 and recent[1][0] <= t - SETTLE_WINDOW_S:
            recent.popleft()
        t_old, x_old = recent[0]
        if t - t_old < SETTLE_WINDOW_S - 1e-9:
            return float("inf")
        return abs(x - x_old) / (t - t_old)

    def _hold(self, t: float, st: RobotState) -> bool:
        """Hold until settled (slow, force near the command) or ``MAX_HOLD_S``, then average
        over ``_AVERAGE_S``; True once the point is taken. A soft object under a force command
        creeps in for a second or more (time constant (KD + d)/κ); a stiff one rings for ~0.1 s."""
        tau = t - self.t_phase
        if self.t_avg is None:
            creep = self._creep(t, st.x_normal)
            settled = creep < SETTLED_M_PER_S and abs(st.force_normal - self.force) < 0.1 * self.force
            if (tau >= self.cfg.probe_hold_s and settled) or tau >= MAX_HOLD_S:
                self.t_avg = t
            return False
        self.sum_f += st.force_normal
        self.sum_x += st.x_normal
        self.n += 1
        if t - self.t_avg < _AVERAGE_S:
            return False
        self.points.append((self.sum_x / self.n, self.sum_f / self.n))
        return True

    def step(self, t: float, st: RobotState, ctx: Context) -> Setpoint:
        cfg = self.cfg
        v = cfg.speed_m_per_s
        if self.phase == "approach":
            r = self.x_start + v * (t - self.t0)
            if st.force_normal > cfg.force_threshold_n:
                ctx.surface_x = self.x_contact = st.x_normal
                ctx.event(t, self.name, f"contact at x⊥ = {st.x_normal:.5f} m (f⊥ = {st.force_normal:.3f} N)")
                self._start_hold(t, ctx, "hold1", cfg.probe_force_n)
            elif r - self.x_start > cfg.max_travel_m:
                raise ActionError(
                    f"surface search: no contact (f⊥ > {cfg.force_threshold_n} N) within "
                    f"{cfg.max_travel_m} m of the start"
                )
            else:
                return Setpoint(r, v, self.x_t, 0.0)
        if st.x_normal - self.x_contact > cfg.max_probe_depth_m:
            raise ActionError(
                f"surface search: the probe sank {st.x_normal - self.x_contact:.4f} m into the object at "
                f"{self.force:.1f} N (limit max_probe_depth_m = {cfg.max_probe_depth_m} m)"
            )
        if self.phase == "hold1":
            if self._hold(t, st):
                self._start_hold(t, ctx, "hold2", 2.0 * cfg.probe_force_n)
            return Setpoint(
                st.x_normal, 0.0, self.x_t, 0.0, force_normal=self.force, force_damping=self.damping
            )
        if not self._hold(t, st):
            return Setpoint(
                st.x_normal, 0.0, self.x_t, 0.0, force_normal=self.force, force_damping=self.damping
            )
        (x1, f1), (x2, f2) = self.points
        if x2 - x1 > 1e-8 and f2 > f1:
            kappa = (f2 - f1) / (x2 - x1)
            ctx.kappa_probe = kappa
            ctx.surface_x = x1 - (f1 - cfg.force_threshold_n) / kappa
            ctx.event(
                t,
                self.name,
                f"probe: {f1:.2f} N at x⊥ = {x1:.6f} m, {f2:.2f} N at {x2:.6f} m → κ ≈ {kappa:.0f} N/m, "
                f"surface (f⊥ = {cfg.force_threshold_n} N) at {ctx.surface_x:.6f} m",
            )
        else:
            ctx.event(
                t, self.name, f"probe inconclusive ({f1:.2f} N at {x1:.6f} m, {f2:.2f} N at {x2:.6f} m)"
            )
        return Setpoint(
            st.x_normal, 0.0, self.x_t, 0.0, force_normal=self.force, force_damping=self.damping, done=True
        )
