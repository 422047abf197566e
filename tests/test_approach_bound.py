"""The indentation's entry into the surface is bounded in travel and time
(``actions.indentation.max_entry_travel_m``, ``max_entry_s``): a surface that gives way under it
ends the action with the supervisor's ``action`` condition instead of a creep to the workspace
limit (on the code before the bound: 25 s later, stopped by ``workspace``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hman_driver.config import load_config
from hman_driver.robot import RobotState
from realtime import fault_matrix
from realtime.actions import ActionError, Context
from realtime.actions.indentation import Indentation

CFG = load_config()
IND = CFG.actions.indentation


def state(x_normal: float, force_normal: float) -> RobotState:
    return RobotState(
        0, 0.0, x_normal, 0.0, 0.0, 0.0, force_normal, 0.0, None, (0.0, 0.0), (0.0, 0.0), (0x0637, 0x0637), True, True, 0.0
    )


def entering(kappa_probe: float) -> tuple[Indentation, Context]:
    """An indentation begun at the surface (x⊥ = 10 mm): in its entry from the first step."""
    ctx = Context(surface_x=0.010, kappa_probe=kappa_probe)
    ind = Indentation(IND)
    ind.begin(0.0, state(0.010, 0.0), ctx)
    assert ind.phase == "enter"
    return ind, ctx


def test_a_force_mode_entry_without_force_ends_after_max_entry_s() -> None:
    ind, ctx = entering(kappa_probe=5000.0)  # stiff: force mode
    assert ind.force_mode
    ind.step(IND.max_entry_s - 0.001, state(0.010, 0.0), ctx)  # still within the bound
    with pytest.raises(ActionError, match=r"max_entry_s = 2\.0 s"):
        ind.step(IND.max_entry_s + 0.001, state(0.010, 0.0), ctx)


def test_a_force_mode_entry_beyond_the_surface_ends() -> None:
    ind, ctx = entering(kappa_probe=5000.0)
    ind.step(0.1, state(0.010 + 0.0049, 0.1), ctx)  # 4.9 mm in: allowed
    with pytest.raises(ActionError, match=r"5\.1 mm beyond its end point x⊥ = 0\.01000 m .*max_entry_travel_m"):
        ind.step(0.2, state(0.010 + 0.0051, 0.1), ctx)


def test_a_position_mode_entry_is_bounded_beyond_its_own_end_point() -> None:
    ind, ctx = entering(kappa_probe=100.0)  # soft: the paper's position sine, entry to surface + offset
    assert not ind.force_mode
    end = 0.010 + IND.offset_m
    ind.step(0.1, state(end + 0.0049, 1.0), ctx)
    with pytest.raises(ActionError, match="beyond its end point"):
        ind.step(0.2, state(end + 0.0051, 1.0), ctx)


def test_a_surface_giving_way_in_the_entry_stops_the_trial_on_the_action_condition(tmp_path: Path) -> None:
    """A real ``hman run`` trial (the fault matrix's: sponge 8 mm from home, flat out, recorded),
    the surface giving way 2.0 s in: in the entry, which runs from 1.70 to ~2.2 s (force mode,
    κ_probe 433 N/m). Injected at 1.9, 2.0 and 2.1 s the entry stopped 5.0 mm beyond the surface."""
    row, _, rec = fault_matrix.run_fault("surface-gives-way:factor=0.01", workdir=tmp_path, at_s=2.0)
    assert row.condition == "action" and row.exit_code == 1, row
    assert rec is not None and rec.status["status"] == "aborted"
    assert "actions.indentation.max_entry_travel_m" in rec.status["reason"]
    assert row.detected and row.samples_lost == 0, row
    # detected while the finger crept: well before the 25 s it took to reach the workspace limit
    assert row.detect_cycles is not None and row.detect_cycles < 1000, row
    assert row.safe_cycles is not None and row.safe_cycles <= fault_matrix.SAFE_WITHIN_CYCLES, row
