"""The action sequencer: which action runs, its start, and each action's time window."""

from __future__ import annotations

from collections.abc import Sequence

from hman_driver.robot import RobotState

from .base import Action, Context, Setpoint


class Sequencer:
    """Runs ``actions`` one after the other: :meth:`setpoint` every cycle (it begins an action on
    its first cycle), :meth:`advance` when the setpoint says done. ``index`` is the running
    action's position (the record's ``action`` column); ``windows`` maps each started action's
    name to [t start, t end]."""

    __slots__ = ("_started", "actions", "index", "windows")

    def __init__(self, actions: Sequence[Action]) -> None:
        if not actions:
            raise ValueError("a trial needs at least one action")
        self.actions = list(actions)
        self.index = 0
        self._started = False
        self.windows: dict[str, list[float]] = {}

    @property
    def current(self) -> Action:
        return self.actions[self.index]

    def setpoint(self, t: float, st: RobotState, ctx: Context) -> Setpoint:
        """This cycle's setpoint of the running action (begun here on its first cycle)."""
        action = self.actions[self.index]
        if not self._started:
            action.begin(t, st, ctx)
            self.windows[action.name] = [t, t]
            self._started = True
        return action.step(t, st, ctx)

    def advance(self, t: float) -> Action | None:
        """The running action ended at ``t``: the next one (begun on its first cycle), or None
        when the sequence is through (``index`` then stays on the last)."""
        self.windows[self.actions[self.index].name][1] = t
        if self.index + 1 >= len(self.actions):
            return None
        self.index += 1
        self._started = False
        return self.actions[self.index]

    def divert(self, action: Action, t: float) -> None:
        """The running action is cut short at ``t`` and ``action`` runs instead, as the last
        one (its ``index`` is past the trial's sequence: a stop's reaction, not an action of it)."""
        w = self.windows.get(self.current.name)
        if w is not None:
            w[1] = t
        self.actions.append(action)
        self.index = len(self.actions) - 1
        self._started = False

    def close(self, t_last: float | None) -> dict[str, tuple[float, float]]:
        """The windows once the trial stopped at ``t_last`` (the last recorded cycle's time, None
        if none was): an action cut short ends there."""
        w = self.windows.get(self.current.name)
        if t_last is not None and w is not None and w[1] == w[0]:
            w[1] = t_last
        return {k: (v[0], v[1]) for k, v in self.windows.items()}
