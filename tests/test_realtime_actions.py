"""Exploration actions as reference generators, driven with scripted robot states (no CAN).

The closed-loop behaviour of the same actions on the emulator (sliding speed and force, the
surface search, the tap's events in a real trial) is in ``test_realtime_trial.py``.
"""

from __future__ import annotations

import itertools
import math

import pytest

from hman_driver.cia402 import DriveState, statusword_for
from hman_driver.config.schema import IndentationConfig, TapConfig
from hman_driver.robot import RobotState
from realtime.actions import ActionError, Context, Setpoint, Tap, indentation_reference, min_jerk
from realtime.actions.tap import MAX_IMPACT_S, SETTLE_S

DT = 1e-3
SURFACE = 0.03
ENABLED = statusword_for(DriveState.OPERATION_ENABLED)


def state(t: float, x: float, f: float = 0.0, v: float = 0.0) -> RobotState:
    return RobotState(
        cycle=round(t / DT),
        t=t,
        x_normal=x,
        x_tangential=0.0,
        v_normal=v,
        v_tangential=0.0,
        force_normal=f,
        force_tangential=0.0,
        wrench=None,
        q=(0.0, 0.0),
        torque=(0.0, 0.0),
        statusword=(ENABLED, ENABLED),
        drives_fresh=True,
        force_fresh=True,
        receive_time=0.0,
    )


# ------------------------------------------------------------------------- indentation


def test_force_sine_frequency_rises_with_the_probe_stiffness() -> None:
    """ω = 8·√(κ_probe/κ_ref) between the paper's 8 rad/s and the cap; 0 = always the paper's ω."""
    from hman_driver.config.schema import IndentationConfig
    from realtime.actions.indentation import force_frequency, indentation_force

    cfg = IndentationConfig(force_frequency_kappa_n_per_m=2000.0, max_force_angular_frequency_rad_per_s=80.0)
    assert force_frequency(cfg, None) == 8.0
    assert force_frequency(cfg, 1500.0) == 8.0
    assert force_frequency(cfg, 8000.0) == pytest.approx(16.0)
    assert force_frequency(cfg, 1.0e6) == 80.0
    assert force_frequency(IndentationConfig(force_frequency_kappa_n_per_m=0.0), 1.0e5) == 8.0  # 0 = off
    w = force_frequency(cfg, 32000.0)
    assert w == pytest.approx(32.0)
    for tau in (0.0, 0.3, 1.7):
        assert indentation_force(cfg, tau, w) == pytest.approx(4.5 - 3.5 * math.cos(w * tau))
    assert indentation_force(cfg, 0.3) == pytest.approx(4.5 - 3.5 * math.cos(8.0 * 0.3))


def test_indentation_reference_is_the_papers_sine_and_its_derivative() -> None:
    cfg = IndentationConfig()  # the paper's A = offset = 0.01 m, ω = 8 rad/s
    assert (cfg.amplitude_m, cfg.offset_m, cfg.angular_frequency_rad_per_s) == (0.01, 0.01, 8.0)
    h = 1e-6
    for tau in [0.0, 0.05, 0.1963, 0.3927, 1.0, 7.3, 19.99]:
        r, rd = indentation_reference(cfg, SURFACE, tau)
        assert r == pytest.approx(SURFACE + 0.01 + 0.01 * math.sin(8.0 * tau), abs=1e-15)
        assert rd == pytest.approx(0.08 * math.cos(8.0 * tau), abs=1e-15)
        r1, _ = indentation_reference(cfg, SURFACE, tau + h)
        r0, _ = indentation_reference(cfg, SURFACE, tau - h)
        assert rd == pytest.approx((r1 - r0) / (2 * h), abs=1e-8)
    # relative to the surface, between 0 and 2 cm deep
    assert indentation_reference(cfg, SURFACE, math.pi / 16)[0] == pytest.approx(SURFACE + 0.02)
    assert indentation_reference(cfg, SURFACE, 3 * math.pi / 16)[0] == pytest.approx(SURFACE)
    assert indentation_reference(cfg, 0.05, 0.0)[0] == pytest.approx(0.06)


def test_min_jerk_endpoints_and_derivative() -> None:
    assert min_jerk(1.0, 2.0, 0.5, 0.0) == (1.0, 0.0)
    assert min_jerk(1.0, 2.0, 0.5, 0.5) == (2.0, 0.0)
    assert min_jerk(1.0, 2.0, 0.5, 9.0) == (2.0, 0.0)
    assert min_jerk(1.0, 2.0, 0.5, 0.25) == (pytest.approx(1.5), pytest.approx(1.875 * 2.0))
    h = 1e-7
    for tau in (0.05, 0.2, 0.45):
        x1, _ = min_jerk(1.0, 2.0, 0.5, tau + h)
        x0, _ = min_jerk(1.0, 2.0, 0.5, tau - h)
        assert min_jerk(1.0, 2.0, 0.5, tau)[1] == pytest.approx((x1 - x0) / (2 * h), rel=1e-6)


# ------------------------------------------------------------------------- tap


class ScriptedTap:
    """Drives a Tap with ideal tracking (x follows the reference while controlled) and free flight
    at the approach speed while it is free; the contact is scripted."""

    def __init__(self, cfg: TapConfig | None = None, x_start: float = SURFACE) -> None:
        self.cfg = cfg or TapConfig()
        self.tap = Tap(self.cfg, contact_force_n=0.3)
        self.ctx = Context(surface_x=SURFACE)
        self.t = 0.0
        self.x = x_start
        self.v = 0.0
        self.tap.begin(self.t, state(self.t, self.x), self.ctx)
        self.log: list[tuple[float, str, Setpoint]] = []

    def step(self, f: float = 0.0) -> Setpoint:
        phase = self.tap.phase  # the phase at the start of this cycle
        sp = self.tap.step(self.t, state(self.t, self.x, f, self.v), self.ctx)
        self.log.append((self.t, phase, sp))
        self.t += DT
        if sp.free_normal:
            if f > 0.0:
                self.v = 0.0  # the object stops the finger (the rebound is scripted by f)
            self.x += self.v * DT  # coasting
        else:
            self.v = (sp.r_normal - self.x) / DT
            self.x = sp.r_normal
        return sp

    def run_until(self, phase: str, limit: float = 5.0, f: float = 0.0) -> None:
        t_end = self.t + limit
        while self.tap.phase != phase:
            assert self.t < t_end, f"never reached {phase!r} (stuck in {self.tap.phase!r})"
            self.step(f)

    def phases(self) -> list[str]:
        return [what for _, action, what in self.ctx.events if action == "tap"]


def test_tap_phases_and_setpoints() -> None:
    s = ScriptedTap()
    cfg = s.cfg
    assert s.tap.phase == "back_off" and not s.tap.measuring
    s.run_until("approach")
    # back_off: a min-jerk move to start_distance before the surface, then SETTLE_S at rest
    assert s.t == pytest.approx(0.2 + SETTLE_S + DT, abs=1.5 * DT)
    assert s.x == pytest.approx(SURFACE - cfg.start_distance_m)
    assert all(not sp.free_normal for _, _, sp in s.log)
    assert s.tap.measuring  # the restitution window opens with the approach
    s.run_until("coast")
    # approach: a ramp at approach_speed, position-controlled
    ramp = [sp for _, ph, sp in s.log if ph == "approach"][:-1]  # the last one starts the coast
    assert len(ramp) > 100
    assert all(sp.rd_normal == cfg.approach_speed_m_per_s and not sp.free_normal for sp in ramp)
    dr = [(b.r_normal - a.r_normal) / DT for a, b in itertools.pairwise(ramp)]
    assert dr == pytest.approx([cfg.approach_speed_m_per_s] * len(dr))
    # coast: free from coast_distance before the surface
    assert s.x == pytest.approx(SURFACE - cfg.coast_distance_m, abs=2 * cfg.approach_speed_m_per_s * DT)
    s.step()
    assert s.log[-1][2].free_normal and s.v == pytest.approx(cfg.approach_speed_m_per_s)
    while s.x < SURFACE:  # free flight to the surface
        assert s.step().free_normal and s.tap.phase == "coast"
    # the contact: a force pulse, then the estimator's window stays open a while
    s.tap.measured = False
    for f in [0.5, 3.0, 5.0, 3.0, 0.5, 0.0, 0.0] + [0.0] * 100:
        sp = s.step(f)
        assert sp.free_normal and s.tap.phase == "impact"  # free however long the force is gone
    s.tap.measured = True  # the trial reports the estimate complete
    s.step()
    assert s.tap.phase == "retract"
    done = False
    for _ in range(2000):
        sp = s.step()
        assert not sp.free_normal
        if sp.done:
            done = True
            break
    assert done
    assert sp.r_normal == pytest.approx(SURFACE - cfg.retract_distance_m) and sp.rd_normal == 0.0
    assert s.phases() == ["back_off", "approach", "coast", "impact", "retract"]
    times = [t for t, a, _ in s.ctx.events if a == "tap"]
    assert times == sorted(times)
    assert s.tap.contact_t == pytest.approx(next(t for t, a, w in s.ctx.events if w == "impact"))


def test_tap_without_an_estimator_retracts_once_the_force_stayed_low_dwell_s() -> None:
    s = ScriptedTap(TapConfig(dwell_s=0.02))
    s.run_until("coast")
    while s.x < SURFACE:
        s.step()
    s.step(1.0)
    assert s.tap.phase == "impact" and s.tap.measured is None
    for _ in range(5):
        s.step(2.0)
    n = 0
    while s.tap.phase == "impact":
        s.step(0.1)  # below half the 0.3 N threshold
        n += 1
    assert n == pytest.approx(0.02 / DT + 1, abs=1)


def test_tap_retracts_after_max_impact_s_if_the_estimate_never_completes() -> None:
    s = ScriptedTap()
    s.run_until("coast")
    while s.tap.phase != "impact":
        s.step(1.0 if s.x >= SURFACE else 0.0)
    t_contact = s.t - DT
    s.tap.measured = False
    while s.tap.phase == "impact":
        s.step(2.0)
    assert s.t - DT - t_contact == pytest.approx(MAX_IMPACT_S, abs=1.5 * DT)


def test_tap_that_never_touches_raises() -> None:
    s = ScriptedTap()
    s.run_until("coast")
    with pytest.raises(ActionError, match="coasted"):
        for _ in range(2000):
            s.step()  # free space: no force ever


def test_tap_times_out_if_the_approach_stalls() -> None:
    s = ScriptedTap(TapConfig(timeout_s=0.3))
    s.run_until("approach")
    with pytest.raises(ActionError, match=r"no contact within 0\.3 s"):
        for _ in range(2000):
            # the finger does not move (blocked): never reaches the coast point
            s.tap.step(s.t, state(s.t, SURFACE - 0.01), s.ctx)
            s.t += DT


def test_tap_timeout_does_not_cut_a_long_impact() -> None:
    """The approach timeout (timeout_s after the back-off) must not fire during a long, free
    impact on a soft object or during the retract (it once used the retract's move time)."""
    s = ScriptedTap(TapConfig(timeout_s=0.4), x_start=SURFACE - 0.05)  # long back-off: 1 s
    s.run_until("coast")
    while s.tap.phase != "impact":
        s.step(1.0 if s.x >= SURFACE else 0.0)
    s.tap.measured = False
    for _ in range(800):  # 0.8 s free impact: beyond timeout_s from the approach
        s.step(0.5)
    s.tap.measured = True
    for _ in range(1000):
        if s.step().done:
            break
    assert s.phases()[-1] == "retract" and s.log[-1][2].done


# ------------------------------------------------------------------------- trajectory


def test_trajectory_turning_stays_on_its_stretch_and_is_continuous() -> None:
    from hman_driver.config.schema import ScenarioTrajectory
    from realtime.actions.trajectory import Trajectory

    v, turn = 0.01, 0.05
    plain = Trajectory(ScenarioTrajectory(tangential_speed_m_per_s=v), 60.0)
    back_forth = Trajectory(ScenarioTrajectory(tangential_speed_m_per_s=v), 60.0, turn_after_m=turn)
    taus = [k * DT for k in range(60_000)]
    ref = [back_forth.reference(t) for t in taus]
    rt = [r[2] for r in ref]
    assert min(rt) >= 0.0 and max(rt) == pytest.approx(turn, abs=v * DT)
    assert max(abs(b - a) for a, b in itertools.pairwise(rt)) <= v * DT * (1 + 1e-9)  # no jumps
    # speed ±v, and the position integrates it (forward on the way out, back on the way home)
    assert {round(r[3] / v) for r in ref} == {1, -1}
    assert all(r[3] > 0 for r, t in zip(ref, taus, strict=True) if math.fmod(t, 10.0) < 4.99)
    assert all(r[3] < 0 for r, t in zip(ref, taus, strict=True) if 5.01 < math.fmod(t, 10.0) < 9.99)
    # before the first turn, and in the normal direction always, it is the paper's trajectory
    assert ref[3000] == plain.reference(taus[3000])
    assert all(r[0] == plain.reference(t)[0] for r, t in zip(ref[::997], taus[::997], strict=True))
    with pytest.raises(ValueError, match="turn_after_m"):
        Trajectory(ScenarioTrajectory(), 1.0, turn_after_m=0.0)


# ------------------------------------------------------------------------- surface search


def test_probe_waits_for_the_creep_to_stop_not_for_one_zero_velocity_reading() -> None:
    """A viscous object creeping in at 1.5 mm/s under the probe force: the encoder-derived v⊥
    reads 0 and 2.36 mm/s on alternate cycles. The hold takes its point only once the position
    has stopped moving for a whole SETTLE_WINDOW_S, so κ_probe is not read off a creep."""
    from hman_driver.config.schema import SurfaceSearchConfig
    from realtime.actions.search import SETTLE_WINDOW_S, SurfaceSearch

    cfg = SurfaceSearchConfig()
    search, ctx = SurfaceSearch(cfg), Context()
    t, x = 0.0, SURFACE
    search.begin(t, state(t, x), ctx)
    t += DT
    search.step(t, state(t, x, f=cfg.force_threshold_n + 0.1), ctx)
    assert search.phase == "hold1" and ctx.surface_x == SURFACE
    creep_until = 1.0
    n = 0
    while search.phase == "hold1" and t < 3.5:
        n += 1
        t = (1 + n) * DT
        v = 0.0
        if t < creep_until:
            x += 1.5e-3 * DT
            v = 2.36e-3 if n % 2 else 0.0
        sp = search.step(t, state(t, x, f=cfg.probe_force_n, v=v), ctx)
        assert sp.force_normal == (cfg.probe_force_n if search.phase == "hold1" else 2 * cfg.probe_force_n)
    assert search.phase == "hold2"
    assert t >= creep_until + SETTLE_WINDOW_S
    ((x1, f1),) = search.points
    assert x1 == pytest.approx(x, abs=1e-12) and f1 == pytest.approx(cfg.probe_force_n)
