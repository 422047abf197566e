"""The retract: the supervisor's ``retract`` reaction (hman_driver/config/reactions.py).

The trial's action is cut short; the finger moves back along −⊥ at ``safety.retract_speed_m_per_s``
(reached over :data:`~hman_driver.config.bounds.RETRACT_ACCEL_S`), ∥ held where it was, the
command saturated at ``retract_max_force_n`` per axis and without the feed-forward ι (which
would push into the object). Once the contact is lost (f⊥ below the contact force) it goes on
back ``retract_clearance_m`` from there (at least that far from where it stopped), holds, and is
done when the finger has settled there off the surface. Moving out of a viscous object d·ẋ hides
a contact that holds at rest; the clearance covers that. Never past the workspace's low end. It
fails (:class:`RetractFailed`; the trial then quick-stops) when that takes longer than
``retract_timeout_s`` or a force or the speed rises 20 % (:data:`LIMIT_MARGIN`) above where it
started or above its limit, whichever is higher (the finger's momentum and the actuation delay
carry it a little further first: 1 % in the force-limit test). A stop beyond the workspace's low
end holds where it is: a retract never moves forward.
"""

from __future__ import annotations

from hman_driver.config.bounds import RETRACT_ACCEL_S
from hman_driver.config.schema import SafetyConfig
from hman_driver.robot import RobotState

from .base import Action, Context, Setpoint

#: the retract fails when a force or the speed rises this much above where it started (or its limit, if higher)
LIMIT_MARGIN = 1.2


class RetractFailed(RuntimeError):
    """The retract could not finish; ``str()`` says why (the trial quick-stops)."""


def ramp(x0: float, x1: float, speed: float, accel_s: float, tau: float) -> tuple[float, float]:
    """From ``x0`` towards ``x1`` at ``speed``, reached with a constant acceleration over
    ``accel_s``: position and velocity at ``tau``, stopping at ``x1``."""
    sign = 1.0 if x1 >= x0 else -1.0
    if tau <= accel_s:
        d, v = 0.5 * speed * tau * tau / accel_s, speed * tau / accel_s
    else:
        d, v = speed * (tau - 0.5 * accel_s), speed
    if d >= abs(x1 - x0):
        return x1, 0.0
    return x0 + sign * d, sign * v


class Retract(Action):
    name = "retract"

    def __init__(self, cfg: SafetyConfig, why: str) -> None:
        self.cfg = cfg
        self.why = why  # the stop that started it (its events and the trial's reason)

    def begin(self, t: float, st: RobotState, ctx: Context) -> None:
        super().begin(t, st, ctx)
        cfg = self.cfg
        self.x_start = x0 = st.x_normal
        self.x_tangential = st.x_tangential
        # never forward: a stop beyond the workspace's low end holds there
        self.x_low = min(cfg.workspace_normal_m[0], x0)
        self.target: float | None = None  # once the contact is lost: the clearance behind it
        # the finger's momentum and the actuation delay carry the force a little further first
        self.f_limit = LIMIT_MARGIN * max(cfg.max_normal_force_n, st.force_normal)
        self.ft_limit = LIMIT_MARGIN * max(cfg.max_tangential_force_n, abs(st.force_tangential))
        self.v_limit = LIMIT_MARGIN * max(cfg.max_speed_m_per_s, abs(st.v_normal), abs(st.v_tangential))
        self._phase(t, ctx, f"back from x⊥ = {x0:.4f} m (f⊥ = {st.force_normal:.2f} N)")

    def step(self, t: float, st: RobotState, ctx: Context) -> Setpoint:
        cfg, tau = self.cfg, t - self.t0
        if st.force_normal > self.f_limit:
            raise RetractFailed(f"f⊥ rose to {st.force_normal:.2f} N during the retract (limit {self.f_limit:.2f} N)")
        if abs(st.force_tangential) > self.ft_limit:
            raise RetractFailed(
                f"|f∥| rose to {abs(st.force_tangential):.2f} N during the retract (limit {self.ft_limit:.2f} N)"
            )
        if max(abs(st.v_normal), abs(st.v_tangential)) > self.v_limit:
            raise RetractFailed(
                f"speed ({st.v_normal:.3f}, {st.v_tangential:.3f}) m/s during the retract (limit {self.v_limit:.3f} m/s)"
            )
        if tau > cfg.retract_timeout_s:
            raise RetractFailed(
                f"not clear after safety.retract_timeout_s = {cfg.retract_timeout_s:g} s: x⊥ = "
                f"{st.x_normal:.4f} m (from {self.x_start:.4f} m), f⊥ = {st.force_normal:.2f} N"
            )
        off = st.force_normal < ctx.contact_force_n
        if self.target is None and off:
            self.target = max(min(st.x_normal, self.x_start) - cfg.retract_clearance_m, self.x_low)
            self._phase(t, ctx, f"contact lost at x⊥ = {st.x_normal:.4f} m; on back to {self.target:.4f} m")
        far = self.x_low if self.target is None else self.target
        r, rd = ramp(self.x_start, far, cfg.retract_speed_m_per_s, RETRACT_ACCEL_S, tau)
        done = (
            self.target is not None
            and r == self.target
            and off
            and abs(st.x_normal - self.target) <= 0.1 * cfg.retract_clearance_m
            and abs(st.v_normal) <= 0.1 * cfg.retract_speed_m_per_s
        )
        return Setpoint(
            r, rd, self.x_tangential, 0.0, done=done, force_limit=cfg.retract_max_force_n, feed_forward=False
        )
