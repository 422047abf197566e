"""Hold the home pose for a while: the one action of a dry run (``hman run --dry-run``).

Without torque the finger cannot search a surface, so a dry run does not run the exploration
actions; the loop runs at its rate with this reference, the controller computes what it would
command (recorded), the supervisor watches and the sensor is read."""

from __future__ import annotations

from hman_driver.robot import RobotState

from .base import Action, Context, Setpoint


class Hold(Action):
    name = "hold"

    def __init__(self, duration_s: float) -> None:
        if not duration_s > 0.0:
            raise ValueError(f"Hold: duration_s must be > 0 s, got {duration_s}")
        self.duration = duration_s

    def begin(self, t: float, st: RobotState, ctx: Context) -> None:
        super().begin(t, st, ctx)
        self._phase(t, ctx, "hold")

    def step(self, t: float, st: RobotState, ctx: Context) -> Setpoint:
        """The home pose (x⊥ = x∥ = 0: the encoders were zeroed there) until ``duration_s``."""
        return Setpoint(0.0, 0.0, 0.0, 0.0, done=t - self.t0 >= self.duration)
