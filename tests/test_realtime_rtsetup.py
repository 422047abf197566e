"""The loop's soft-real-time measures are undone by release(): nothing leaks into the process
(or into the processes it starts later, which inherit the CPU affinity)."""

from __future__ import annotations

import gc
import os

import pytest

from realtime import rtsetup


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs to see a pin")
def test_release_gives_back_the_cpu_affinity_and_the_gc() -> None:
    before = os.sched_getaffinity(0)
    target = max(before)
    rep = rtsetup.apply(priority=0, cpu=target, lock_memory=False)
    try:
        assert f"pinned to CPU {target} of {os.cpu_count()}" in rep.applied
        assert os.sched_getaffinity(0) == {target}
        assert rep.previous_affinity == before
        assert not gc.isenabled()
    finally:
        rtsetup.release(rep)
    assert os.sched_getaffinity(0) == before
    assert gc.isenabled()
    assert rep.previous_policy is None  # priority 0: the policy was never touched


def test_release_restores_the_previous_scheduling_policy() -> None:
    policy = os.sched_getscheduler(0)
    rep = rtsetup.apply(priority=10, cpu=None, lock_memory=False)
    try:
        if rep.previous_policy is None:  # not allowed here (no CAP_SYS_NICE): reported, not raised
            assert any("SCHED_FIFO 10" in r for r in rep.refused)
        else:
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
            assert rep.previous_policy[0] == policy
    finally:
        rtsetup.release(rep)
    assert os.sched_getscheduler(0) == policy
