"""Lockstep: the same trial paced at the real rate and run flat out gives the same numbers."""

from __future__ import annotations

import os

import numpy as np

from hman_driver.config import load_config
from hman_driver.config.schema import ScenarioTrajectory
from hman_driver.robot import HMan
from realtime.actions.trajectory import Trajectory
from realtime.record import INDEX
from realtime.trial import Trial
from sim_backend import inline_emulator
from sim_backend.physics import SurfaceParams

TIMING = {"wall", "lateness", "compute"}


def run(pace: str) -> np.ndarray:
    cfg = load_config(overrides={"loop": {"realtime_priority": 0, "lock_memory": False}})
    surface = SurfaceParams(-0.001, 1000.0, 10.0, 0.5, 0.5, "paper stiff")

    bus, _ = inline_emulator(cfg, surface, seed=5, bilateral=True)
    with HMan(cfg, bus=bus) as robot:
        robot.setup(bias=False, zero=False)
        result = Trial(
            robot, cfg, [Trajectory(ScenarioTrajectory(), 0.4)], pace=pace, search_surface=False
        ).run()
    bus.shutdown()
    assert result.completed, result.reason
    return result.series.data


def test_realtime_and_flat_out_give_the_same_series() -> None:
    affinity = os.sched_getaffinity(0)
    a, b = run("flat-out"), run("realtime")
    # the real-time run pinned the loop to one CPU (loop.cpu) and gave it back afterwards
    assert os.sched_getaffinity(0) == affinity
    assert a.shape == b.shape and a.shape[0] > 350
    cols = [i for name, i in INDEX.items() if name not in TIMING]
    np.testing.assert_array_equal(a[:, cols], b[:, cols])
    # and the estimator actually moved: the comparison is not between two idle runs
    assert abs(a[-1, INDEX["kappa"]]) > 100.0
