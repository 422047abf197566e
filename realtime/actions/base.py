"""What an exploration action is: a reference generator with phases, driven once per cycle.

Positions are in the finger frame (docs/conventions.md) and, for the actions, relative to the
surface found by :class:`~realtime.actions.search.SurfaceSearch` (``ctx.surface_x``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hman_driver.robot import RobotState


class ActionError(RuntimeError):
    """An action cannot go on (no surface found, timeout, …); the trial stops safely."""


@dataclass(slots=True)
class Setpoint:
    r_normal: float
    rd_normal: float
    r_tangential: float
    rd_tangential: float
    free_normal: bool = False  # no control force along ⊥ (free flight during a tap's impact)
    done: bool = False
    # Force mode along ⊥: u⊥ = force_normal − c ẋ⊥ (no position feedback, no ι). On a stiff
    # object position control has no authority (KP·1 µm = 1 mN), a force command has.
    force_normal: float | None = None
    force_damping: float | None = None  # c of force mode; None = the controller's KD⊥
    force_limit: float | None = None  # |u| per axis at most this (N; None: the controller's M)
    feed_forward: bool = True  # False: no ι (a retract must not push into the object)


@dataclass
class Context:
    """What actions share within a trial."""

    surface_x: float | None = None  # x⊥ where the surface search found contact
    kappa_probe: float | None = None  # N/m, the search's first stiffness (scales the indentation)
    contact_force_n: float = 0.3  # f⊥ above this = contact (actions' own detection)
    f0_hat: float = 0.0  # the estimator's current F̂0, κ̂ (for force holding)
    kappa_hat: float = 0.0
    estimator_ok: bool = False
    events: list[tuple[float, str, str]] = field(default_factory=list)  # (t, action, what)

    def event(self, t: float, action: str, what: str) -> None:
        self.events.append((t, action, what))

    def surface(self) -> float:
        if self.surface_x is None:
            raise ActionError("no surface known: run the surface search first")
        return self.surface_x


def min_jerk(a: float, b: float, duration: float, tau: float) -> tuple[float, float]:
    """Minimum-jerk move from a to b: position and velocity at ``tau`` ∈ [0, duration]."""
    if duration <= 0 or tau >= duration:
        return b, 0.0
    if tau <= 0:
        return a, 0.0
    s = tau / duration
    shape = s * s * s * (10 - 15 * s + 6 * s * s)
    dshape = 30 * s * s * (1 - s) * (1 - s) / duration
    return a + (b - a) * shape, (b - a) * dshape


def move_time(distance: float, speed: float = 0.05, minimum: float = 0.2) -> float:
    """Duration of a min-jerk move whose mean speed is ``speed``."""
    return max(minimum, abs(distance) / speed)


class Action:
    """Base class: ``begin`` once, then ``step`` each cycle until ``Setpoint.done``."""

    name = "action"
    #: True while the action wants the trial's restitution side channel fed (a tap measuring)
    measuring = False

    def begin(self, t: float, st: RobotState, ctx: Context) -> None:
        self.t0 = t
        self.phase = "start"

    def step(self, t: float, st: RobotState, ctx: Context) -> Setpoint:  # pragma: no cover
        raise NotImplementedError

    def _phase(self, t: float, ctx: Context, phase: str) -> None:
        self.phase = phase
        self.t_phase = t
        ctx.event(t, self.name, phase)
