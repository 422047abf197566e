"""The campaign bench's stage timers: exclusive time per stage, nested stages subtracted."""

from __future__ import annotations

from realtime.bench.campaign import StageTimer


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_nested_stages_are_subtracted_from_their_caller() -> None:
    clock = FakeClock()
    timer = StageTimer(clock)

    def physics() -> None:
        clock.now += 3.0

    timed_physics = timer.wrap("physics", physics)

    def bus() -> str:
        clock.now += 1.0
        timed_physics()
        clock.now += 2.0
        timed_physics()
        return "frame"

    timed_bus = timer.wrap("bus", bus)
    assert timed_bus() == "frame"
    assert timer.seconds == {"physics": 6.0, "bus": 3.0}
    assert timer.calls == {"physics": 2, "bus": 1}


def test_installed_wrappers_are_removed_afterwards() -> None:
    from estimation.dekf import DualEKF

    original = DualEKF.__dict__["step"]
    with StageTimer().installed():
        assert DualEKF.__dict__["step"] is not original
    assert DualEKF.__dict__["step"] is original
