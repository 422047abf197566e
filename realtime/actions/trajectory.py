"""A prescribed reference, e.g. the paper's simulation trajectory r = [A sin ωt + c, v t]."""

from __future__ import annotations

import math

from hman_driver.config.schema import ScenarioTrajectory
from hman_driver.robot import RobotState

from .base import Action, Context, Setpoint


class Trajectory(Action):
    name = "trajectory"

    def __init__(self, cfg: ScenarioTrajectory, duration_s: float, turn_after_m: float | None = None) -> None:
        """``turn_after_m``: the tangential reference goes back and forth over [0, turn_after_m]
        at the same speed instead of running on (a long run, e.g. ``hman bench loop``, then
        stays in the workspace); None keeps the paper's r∥ = v t."""
        if turn_after_m is not None and not turn_after_m > 0.0:
            raise ValueError(f"Trajectory: turn_after_m must be > 0 m, got {turn_after_m}")
        self.cfg = cfg
        self.duration = duration_s
        self.turn = turn_after_m

    def reference(self, tau: float) -> tuple[float, float, float, float]:
        c = self.cfg
        a, w = c.normal_amplitude_m, c.normal_angular_frequency_rad_per_s
        v = c.tangential_speed_m_per_s
        rt, rdt = v * tau, v
        if self.turn is not None and v != 0.0:
            period = 2.0 * self.turn / abs(v)  # out and back
            phase = math.fmod(tau, period)
            if phase <= 0.5 * period:
                rt = v * phase
            else:
                rt, rdt = v * (period - phase), -v
        return c.normal_offset_m + a * math.sin(w * tau), a * w * math.cos(w * tau), rt, rdt

    def begin(self, t: float, st: RobotState, ctx: Context) -> None:
        super().begin(t, st, ctx)
        self._phase(t, ctx, "track")

    def step(self, t: float, st: RobotState, ctx: Context) -> Setpoint:
        tau = t - self.t0
        rn, rdn, rt, rdt = self.reference(tau)
        return Setpoint(rn, rdn, rt, rdt, done=tau >= self.duration)
