"""Exploration actions (tap, indentation, sliding) and the surface search that precedes them."""

from __future__ import annotations

from hman_driver.config.schema import HManConfig

from .base import Action, ActionError, Context, Setpoint, min_jerk
from .hold import Hold
from .home import Home
from .indentation import Indentation, indentation_reference
from .search import SurfaceSearch
from .sliding import Sliding
from .tap import Tap

ACTION_NAMES = ("tap", "indentation", "sliding")


def build(name: str, cfg: HManConfig) -> Action:
    """The action called ``name`` with its config entry."""
    a = cfg.actions
    if name == "tap":
        return Tap(a.tap, a.surface_search.force_threshold_n)
    if name == "indentation":
        return Indentation(a.indentation)
    if name == "sliding":
        return Sliding(a.sliding, cfg.period_s)
    raise ValueError(f"unknown action {name!r}; known: {', '.join(ACTION_NAMES)}")


__all__ = [
    "ACTION_NAMES",
    "Action",
    "ActionError",
    "Context",
    "Hold",
    "Home",
    "Indentation",
    "Setpoint",
    "Sliding",
    "SurfaceSearch",
    "Tap",
    "build",
    "indentation_reference",
    "min_jerk",
]
