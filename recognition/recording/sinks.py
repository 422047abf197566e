"""Event sinks: what the recorder watches on the robot and on the trial, each cycle.

Explicit and separate from the hand-off buffer: :class:`RobotSink` takes the robot's frames
(``HMan.frame_hook``), its per-cycle freshness flags and its driver events (EMCY, error frames);
:class:`TrialSink` takes the trial's events, its context (surface found, probe κ) and each tap's
restitution estimate the cycle it appears. They are duck-typed (this package may not import
``realtime`` or need a real robot): a robot has ``frame_hook``, ``stats.missed_drive_cycles``,
``stats.missed_force_cycles`` and ``events``; a trial has ``ctx`` (``events``, ``surface_x``,
``kappa_probe``) and ``restitution`` (``.result``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Any, Union

from . import wire
from .handoff import HandoffBuffer

if TYPE_CHECKING:
    from .inline import InlineBuffer

#: what the sinks feed: the pipe's hand-off buffer, or the in-process one (same interface)
Buffer = Union[HandoffBuffer, "InlineBuffer"]


def _events(buf: Buffer, source: int, events: list[tuple[float, str, str]], start: int) -> int:
    """Pack ``events[start:]`` (rare: allocation is fine here); the new count."""
    for t, action, what in events[start:]:
        buf.event(source, t, action, what)
    return len(events)


class RobotSink:
    """The robot's frames, freshness flags and driver events → the buffer."""

    def __init__(self, robot: Any, buf: Buffer) -> None:
        self.robot = robot
        self.buf = buf
        self.stats = robot.stats
        self.md, self.mf = self.stats.missed_drive_cycles, self.stats.missed_force_cycles
        self.events: list[tuple[float, str, str]] = robot.events
        self.n_events = len(self.events)
        robot.frame_hook = buf.frame  # ``HMan.frame_hook``: straight into the buffer (8 a cycle)

    def flags(self) -> int:
        """This cycle's wire flags: drives fresh (bit 0), force fresh (bit 1)."""
        st = self.stats
        md, mf = st.missed_drive_cycles, st.missed_force_cycles
        flags = (md == self.md) | ((mf == self.mf) << 1)
        self.md, self.mf = md, mf
        return flags

    def poll(self) -> None:
        if len(self.events) != self.n_events:
            self.n_events = _events(self.buf, wire.SRC_DRIVER, self.events, self.n_events)

    def detach(self) -> None:
        if getattr(self.robot, "frame_hook", None) == self.buf.frame:
            self.robot.frame_hook = None


class TrialSink:
    """The trial's events, context changes and taps → the buffer."""

    def __init__(self, buf: Buffer, events: list[tuple[float, str, str]], ctx: Any = None, rest: Any = None):
        self.buf = buf
        self.events = events
        self.n_events = len(events)
        self.ctx = ctx
        self.surface_x: float | None = None
        self.kappa_probe: float | None = None
        self.rest = rest  # the restitution estimator: its ``result`` changes when a tap is measured
        self.rest_seen: Any = None
        self.taps = 0

    def poll(self) -> None:
        """After each cycle record (cheap when nothing changed: a few comparisons)."""
        ctx = self.ctx
        if ctx is not None and (ctx.surface_x != self.surface_x or ctx.kappa_probe != self.kappa_probe):
            self._context(ctx)
        if len(self.events) != self.n_events:
            self.n_events = _events(self.buf, wire.SRC_TRIAL, self.events, self.n_events)
        rest = self.rest
        if rest is not None and rest.result is not self.rest_seen:
            self._tap(rest.result)

    def _context(self, ctx: Any) -> None:
        """The trial context the estimator depends on changed (surface found, probe κ)."""
        self.surface_x, self.kappa_probe = ctx.surface_x, ctx.kappa_probe
        sx = math.nan if self.surface_x is None else float(self.surface_x)
        kp = math.nan if self.kappa_probe is None else float(self.kappa_probe)
        self.buf.context(sx, kp)

    def _tap(self, result: Any) -> None:
        """A tap's restitution estimate, the cycle it is measured, so a SIGKILL or a second Ctrl-C
        after the tap keeps it, and every tap of a trial is recorded."""
        self.rest_seen = result
        if result is None:  # reset for the next tap
            return
        self.buf.message({"op": "restitution", "tap": self.taps, **dataclasses.asdict(result), "ok": result.ok})
        self.taps += 1
