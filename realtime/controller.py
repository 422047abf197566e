"""The interaction controller of the paper: u = ι + φ, saturated per axis at ±M.

* ι = f̂: feed-forward of the estimated contact force (the paper's ι = −F̂ with F = −f the force on
  the robot; docs/conventions.md).
* φ = −KP e − KD ė with e = x̂ − r.
* ũ = sat_M(u) on each axis; a flag per axis says when the saturation was active.

:meth:`InteractionController.for_setpoint` applies an action's setpoint: the law above, or
along ⊥ no force (free flight) or force mode u⊥ = sat_M(f_cmd − c ẋ̂⊥) (no position feedback, no ι).
"""

from __future__ import annotations

from typing import NamedTuple

from hman_driver.config.schema import ControllerConfig

from .actions.base import Setpoint


class ControlOutput(NamedTuple):
    """One cycle's control law, per axis: the saturated command, ι, φ, whether sat_M acted.
    (A named tuple: one is built every cycle, a frozen dataclass cost three times as much.)"""

    u_normal: float
    u_tangential: float
    iota_normal: float
    iota_tangential: float
    phi_normal: float
    phi_tangential: float
    saturated_normal: bool
    saturated_tangential: bool


def saturate(s: float, m: float) -> float:
    """sat_M(s): s if |s| ≤ M, else ±M."""
    return m if s > m else -m if s < -m else s


class InteractionController:
    __slots__ = ("feed_forward", "kd", "kp", "m")

    def __init__(self, cfg: ControllerConfig) -> None:
        self.kp = cfg.kp_n_per_m
        self.kd = cfg.kd_ns_per_m
        self.m = cfg.saturation_n
        self.feed_forward = cfg.feed_forward

    def __call__(
        self,
        x: tuple[float, float],
        xd: tuple[float, float],
        r: tuple[float, float],
        rd: tuple[float, float],
        f_hat: tuple[float, float],
        feed_forward: bool = True,
    ) -> ControlOutput:
        """x, xd: estimated position/velocity (⊥, ∥); r, rd: reference; f_hat: estimated contact
        force. ``feed_forward=False`` drops ι (e.g. while the estimator is unhealthy)."""
        return self._law(x, xd, r[0], r[1], rd[0], rd[1], f_hat, feed_forward)

    def _law(
        self,
        x: tuple[float, float],
        xd: tuple[float, float],
        r_n: float,
        r_t: float,
        rd_n: float,
        rd_t: float,
        f_hat: tuple[float, float],
        feed_forward: bool,
    ) -> ControlOutput:
        """The law with the reference as scalars (the loop's setpoint gives them: no tuples)."""
        kp, kd = self.kp, self.kd
        i_n, i_t = f_hat if self.feed_forward and feed_forward else (0.0, 0.0)
        p_n = -kp[0] * (x[0] - r_n) - kd[0] * (xd[0] - rd_n)
        p_t = -kp[1] * (x[1] - r_t) - kd[1] * (xd[1] - rd_t)
        un, ut = i_n + p_n, i_t + p_t
        m = self.m
        sn, st = saturate(un, m[0]), saturate(ut, m[1])
        return ControlOutput(sn, st, i_n, i_t, p_n, p_t, sn != un, st != ut)

    def for_setpoint(
        self,
        x: tuple[float, float],
        xd: tuple[float, float],
        sp: Setpoint,
        f_hat: tuple[float, float],
        feed_forward: bool = True,
    ) -> tuple[ControlOutput, float]:
        """The control law for an action's setpoint: (the interaction law's output, u⊥ to send).

        u⊥ is the law's unless the setpoint asks for free flight (0) or force mode
        (``sp.force_normal`` − c ẋ̂⊥, c = ``sp.force_damping`` or KD⊥, saturated at M⊥); u∥ is
        always the law's ``out.u_tangential``; ``sp.force_limit`` saturates both lower than M,
        ``sp.feed_forward`` False drops ι."""
        out = self._law(
            x, xd, sp.r_normal, sp.r_tangential, sp.rd_normal, sp.rd_tangential, f_hat, feed_forward and sp.feed_forward
        )
        if sp.force_limit is not None:
            out = limited(out, sp.force_limit)
        if sp.free_normal:
            return out, 0.0
        if sp.force_normal is not None:
            c = self.kd[0] if sp.force_damping is None else sp.force_damping
            return out, saturate(sp.force_normal - c * xd[0], self.m[0])
        return out, out.u_normal


def limited(out: ControlOutput, limit: float) -> ControlOutput:
    """``out`` with both axes saturated at ±``limit`` (a setpoint's ``force_limit``)."""
    un, ut = saturate(out.u_normal, limit), saturate(out.u_tangential, limit)
    return ControlOutput(
        un,
        ut,
        out.iota_normal,
        out.iota_tangential,
        out.phi_normal,
        out.phi_tangential,
        out.saturated_normal or un != out.u_normal,
        out.saturated_tangential or ut != out.u_tangential,
    )
