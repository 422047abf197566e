"""Home: off the object and back to the home pose after a trial (``hman run --home``, every
trial of ``hman session``), so that the next trial's set-up — the sensor biased at rest, the
encoders zeroed where the finger is — starts at home, clear of the object.

Phases: ``lift`` (along −⊥ to home's x⊥ = 0, x∥ held: straight off the object) → ``return``
(along ∥ to x∥ = 0, clear of the object) → ``settle`` (hold the home pose). The home pose is
where the set-up zeroed the encoders, and the surface search starts there, so it is off the
object by construction. Speed-limited: each min-jerk move peaks at ``actions.home.speed_m_per_s``
(a min-jerk move's peak speed is 15/8 of its mean). Force-limited: while lifting, f⊥ may only
fall (more than the contact threshold above its start is an :class:`ActionError`); after the
lift it must stay below the contact threshold. The trial's supervisor watches throughout.
Done once the finger has stayed within ``tolerance_m`` of home for ``settle_s``.

Another engineer's retract *reaction* (the supervisor's) may want the same move off the object:
:meth:`Home.begin` from any state is that move.
"""

from __future__ import annotations

from hman_driver.config.schema import HomeConfig
from hman_driver.robot import RobotState

from .base import Action, ActionError, Context, Setpoint, min_jerk

MIN_JERK_PEAK = 15.0 / 8.0  # peak / mean speed of a min-jerk move
MIN_MOVE_S = 0.2  # the shortest move (a finger already home still settles)
MAX_SETTLE_S = 2.0  # not within tolerance this long after the moves: something holds it


class Home(Action):
    name = "home"

    def __init__(self, cfg: HomeConfig, contact_force_n: float) -> None:
        self.cfg = cfg
        self.contact = contact_force_n

    def begin(self, t: float, st: RobotState, ctx: Context) -> None:
        super().begin(t, st, ctx)
        self.f_start = max(st.force_normal, 0.0)
        self.x_t = st.x_tangential
        self._move(t, ctx, "lift", st.x_normal, 0.0)

    def _move(self, t: float, ctx: Context, phase: str, a: float, b: float) -> None:
        self.a, self.b = a, b
        self.t_move = max(MIN_MOVE_S, MIN_JERK_PEAK * abs(b - a) / self.cfg.speed_m_per_s)
        self._phase(t, ctx, phase)

    def step(self, t: float, st: RobotState, ctx: Context) -> Setpoint:
        tau = t - self.t_phase
        f = st.force_normal
        where = f"x⊥ = {st.x_normal:.4f} m, x∥ = {st.x_tangential:.4f} m"
        if self.phase == "lift":
            if f > self.f_start + self.contact:
                raise ActionError(
                    f"home: f⊥ = {f:.2f} N while lifting off (it began at {self.f_start:.2f} N) at {where}: "
                    "something pushes back"
                )
            r, rd = min_jerk(self.a, self.b, self.t_move, tau)
            if tau >= self.t_move:
                self._move(t, ctx, "return", self.x_t, 0.0)
            return Setpoint(r, rd, self.x_t, 0.0)
        if f > self.contact:
            raise ActionError(
                f"home: f⊥ = {f:.2f} N at {where} after lifting off: the finger touches something on its way home"
            )
        if self.phase == "return":
            r, rd = min_jerk(self.a, self.b, self.t_move, tau)
            if tau >= self.t_move:
                self.t_in: float | None = None
                self._phase(t, ctx, "settle")
            return Setpoint(0.0, 0.0, r, rd)
        cfg = self.cfg
        if abs(st.x_normal) <= cfg.tolerance_m and abs(st.x_tangential) <= cfg.tolerance_m:
            self.t_in = t if self.t_in is None else self.t_in
        else:
            self.t_in = None
        done = self.t_in is not None and t - self.t_in >= cfg.settle_s
        if not done and tau > cfg.settle_s + MAX_SETTLE_S:
            raise ActionError(
                f"home: not within actions.home.tolerance_m = {cfg.tolerance_m} m of the home pose "
                f"{tau:.1f} s after the move ({where})"
            )
        return Setpoint(0.0, 0.0, 0.0, 0.0, done=done)
