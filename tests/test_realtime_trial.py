"""Whole-stack trials in process: emulator + driver on a virtual bus, the loop flat out (lockstep).

Every run is a pure function of (config, seed, object, trial index), so the numbers asserted
here are reproducible; the tolerances are set from the spread measured over other object
samples (trial indices) of the same objects, with margin (see each test).

The emulated surface sits 8 mm from home (``plant.surface_distance_m``) instead of 30 mm so the
surface search costs 0.8 s of robot time, not 3 s.
"""

from __future__ import annotations

import contextlib
import uuid
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from hman_driver.config import load_config
from hman_driver.robot import HMan
from hman_driver.transport import open_bus
from realtime.actions.indentation import force_frequency
from realtime.record import COLUMNS, ROWS_PER_BLOCK, Rows, Series, to_array
from realtime.trial import Trial, TrialResult
from sim_backend import Emulator
from sim_backend.physics import SurfaceParams

# The emulator runs in its own thread on python-can's virtual bus, so both heartbeat watches are
# on the wall clock: on a loaded machine a starved heartbeat thread tripped the 100 ms timeouts
# (EMCY 0x8130, "heartbeat lost") in trials that test estimation, not heartbeats. The reaction at
# the configured timeout is tested in lockstep (tests/test_faults.py); here, as in the vcan
# config, 2 s.
_HEARTBEAT = {"heartbeat_timeout_s": 2.0, "master_heartbeat_timeout_ms": 2000}
NEAR = {"plant": {"surface_distance_m": 0.008}, "drives": _HEARTBEAT}
SHORT = {**NEAR, "actions": {"indentation": {"duration_s": 4.0}, "sliding": {"duration_s": 1.5}}}


def run(
    obj: str | None, actions: list[str], overrides: dict[str, Any] = NEAR, trial: int = 0
) -> tuple[TrialResult, Trial, SurfaceParams | None]:
    cfg = load_config(overrides=overrides)
    ch = f"rt-{uuid.uuid4().hex[:8]}"
    bus = open_bus(cfg.can, None, interface="virtual", channel=ch)
    try:
        with Emulator(bus, cfg, obj, trial=trial) as emu, HMan(cfg, interface="virtual", channel=ch) as robot:
            robot.setup()
            tr = Trial(robot, cfg, actions, pace="flat-out")
            return tr.run(), tr, emu.surface
    finally:
        bus.shutdown()


def phase_times(result: TrialResult, action: str) -> dict[str, float]:
    return {what: t for t, a, what in result.events if a == action}


def between(result: TrialResult, t0: float, t1: float) -> np.ndarray:
    t = result.series["t"]
    return (t >= t0) & (t < t1)


# ---------------------------------------------------------------------------- surface search


@pytest.mark.parametrize("obj", ["steel", "solid_box_of_paper", "wool_hat", "sponge"])
def test_surface_search_finds_the_emulated_surface(obj: str) -> None:
    """The search puts the surface where the force reaches its 0.3 N threshold (on the line
    through its two probe points): 0.3/κ beyond the undeformed surface x0 of a Kelvin–Voigt
    object, ~1.5 µm on steel, 0.7 mm on the sponge; the probe's κ error moves it (measured over
    the library: within 0 … 1.5 × 0.3/κ + 30 µm)."""
    result, trial, surface = run(obj, [])
    assert result.completed, result.reason
    assert surface is not None and trial.ctx.surface_x is not None
    beyond = trial.ctx.surface_x - surface.x0_m
    assert -2e-5 <= beyond <= 1.5 * 0.3 / surface.stiffness_n_per_m + 3e-5
    assert next(w for _, a, w in result.events if a == "surface_search") == "approach"


def test_surface_search_in_free_space_stops_the_trial() -> None:
    overrides = {**NEAR, "actions": {"surface_search": {"max_travel_m": 0.01}}}
    result, trial, _ = run(None, ["tap"], overrides)
    assert not result.completed
    assert result.reason.startswith("ActionError: surface search: no contact")
    assert trial.ctx.surface_x is None
    # it travelled its max_travel (at 0.01 m/s) and nothing else ran
    assert result.series["t"][-1] == pytest.approx(1.0, abs=0.05)
    assert "tap" not in result.action_windows
    assert abs(result.series["u_n"][-1]) < 15.0


# ---------------------------------------------------------------------------- tap


# The paper's Table IV objects: two hard, two soft (the PE-surfaced sponge has a ~240 ms contact
# whose force tail lasts > 100 ms below the release threshold).
@pytest.mark.parametrize("obj", ["steel", "acrylic", "wool_hat", "sponge_polyethylene_foam_surface"])
def test_tap_restitution_closed_loop(obj: str) -> None:
    """ψ within 2 % of the emulated object's e (bench/bench_restitution.py: worst 1.7 % over
    100 taps of the 20 objects, ≤ 1 % on these four); eq. (3) as printed is reported too."""
    result, _, surface = run(obj, ["tap"])
    assert result.completed, result.reason
    r = result.restitution
    assert surface is not None and r is not None and r.ok, r
    assert r.psi == pytest.approx(surface.restitution, rel=0.02)
    assert result.estimates["restitution"] == r.psi
    assert r.impulse_ratio is not None and r.impact_velocity == pytest.approx(0.05, rel=0.05)
    assert r.t_minus < r.contact_time < r.t0 < r.rebound_window[0] < r.rebound_window[1]


def test_tap_phases_events_and_free_flight_in_the_loop() -> None:
    result, _, surface = run("wool_hat", ["tap"])
    assert result.completed, result.reason
    ph = [w for _, a, w in result.events if a == "tap"]
    assert ph == ["back_off", "approach", "coast", "impact", "retract"]
    times = phase_times(result, "tap")
    s = result.series
    # from the coast to the retract the normal axis gets no motor force at all
    free = between(result, times["coast"] + 0.001, times["retract"])
    assert free.sum() > 50 and np.all(s["u_n"][free] == 0.0)
    # the approach is position-controlled at 0.05 m/s and the finger coasts into the surface
    coast = between(result, times["coast"], times["impact"])
    assert s["v_n"][coast].mean() == pytest.approx(0.05, rel=0.03)
    assert surface is not None and s["x_n"][coast][-1] >= surface.x0_m - 1e-4
    # the force crosses the contact threshold at the impact event, not before
    assert s["f_n"][between(result, times["approach"], times["impact"])].max() < 0.3
    # the retract ends retract_distance before the surface, at rest
    assert s["r_n"][-1] < surface.x0_m - 0.009
    assert abs(s["rd_n"][-1]) < 1e-9


@pytest.mark.parametrize("obj", ["steel", "wool_hat"])
def test_no_contact_model_in_free_space(obj: str) -> None:
    """Off the surface the DEKF must not see contact: sensor noise (σ = 0.02 N) crossing
    estimator.contact_force_n switched the contact model on with the object's θ while the finger
    was millimetres away, x̂/ẋ̂ jumped (ẋ̂⊥ = 0.19 m/s against −0.07 measured) and the
    controller saturated at ±15 N during the tap's back-off (the threshold was 2.5 σ)."""
    result, trial, _ = run(obj, ["tap"])
    assert result.completed, result.reason
    times = phase_times(result, "tap")
    s = result.series
    off = between(result, times["back_off"] + 0.05, times["impact"]) & (s["x_n"] < trial.ctx.surface_x - 5e-4)
    assert off.sum() > 300
    assert not s["contact"][off].any()
    assert np.abs(s["vh_n"][off] - s["v_n"][off]).max() < 0.01
    # (the approach's velocity step asks KD·0.05 m/s = 10 N for a cycle; nothing saturates)
    assert np.abs(s["u_n"][off]).max() < trial.cfg.controller.saturation_n[0] - 1.0


def test_a_second_tap_is_measured_too() -> None:
    result, _, surface = run("acrylic", ["tap", "tap"])
    assert result.completed, result.reason
    impacts = [t for t, a, w in result.events if a == "tap" and w == "impact"]
    retracts = [t for t, a, w in result.events if a == "tap" and w == "retract"]
    assert len(impacts) == len(retracts) == 2
    # the second tap too stays free until its own rebound has been measured
    assert retracts[1] - impacts[1] == pytest.approx(retracts[0] - impacts[0], abs=0.01)
    r = result.restitution  # the last tap's
    assert surface is not None and r is not None and r.contact_time == pytest.approx(impacts[1], abs=0.002)
    assert r.psi == pytest.approx(surface.restitution, rel=0.02)


# ---------------------------------------------------------------------------- full trials

# Tolerances for the shortened trials (indentation 4 s, sliding 1.5 s) — measured on trials
# 0…5 of each object, the errors were:
#   wool_hat            κ +1.2…+1.9 %   d −4.4…+3.3 %   μ −0.5…−0.2 %   ψ −0.1…+0.8 %
#   solid_box_of_paper  κ −0.0…+0.2 %   d −3.9…+11 %    μ −0.4…−0.1 %   ψ −0.2…+0.5 %
# (full length, 20 s + 2 s: κ, μ within 0.2 %, d within 1.5 % on the soft objects). The bounds
# are about twice the spread; d is the least excited parameter, most of all on the stiff object
# (its force-mode indentation moves it ~0.3 mm, the viscous force is a few % of the elastic).
TOLERANCES = {
    "wool_hat": {"stiffness": 0.05, "viscosity": 0.10, "friction": 0.02, "restitution": 0.02},
    "solid_box_of_paper": {"stiffness": 0.02, "viscosity": 0.25, "friction": 0.02, "restitution": 0.02},
}


@pytest.fixture(scope="module", params=list(TOLERANCES))
def full_trial(request: pytest.FixtureRequest) -> tuple[str, TrialResult, SurfaceParams, Trial]:
    result, trial, surface = run(request.param, ["tap", "indentation", "sliding"], SHORT)
    assert surface is not None
    return request.param, result, surface, trial


def test_full_trial_completes_with_estimates_near_the_truth(full_trial: tuple) -> None:
    obj, result, s, _ = full_trial
    assert result.completed, result.reason
    assert result.actions == ("surface_search", "tap", "indentation", "sliding")
    truth = {
        "stiffness": s.stiffness_n_per_m,
        "viscosity": s.viscosity_ns_per_m,
        "friction": s.friction,
        "restitution": s.restitution,
    }
    for name, tol in TOLERANCES[obj].items():
        assert result.estimates[name] == pytest.approx(truth[name], rel=tol), name
    assert result.timing.cycles == len(result.series)


def test_sliding_speed_and_normal_force(full_trial: tuple) -> None:
    """The paper's sliding: 0.04 m/s along ∥ while holding 4 N along ⊥."""
    _, result, s, _ = full_trial
    times = phase_times(result, "sliding")
    sl = between(result, times["slide"] + 0.2, times["lift"])  # after the start-up transient
    series = result.series
    assert sl.sum() > 1000
    assert series["rd_t"][sl] == pytest.approx(0.04)
    assert series["v_t"][sl].mean() == pytest.approx(0.04, rel=0.02)
    f = series["f_n"][sl]
    assert f.mean() == pytest.approx(4.0, abs=0.1)
    assert np.abs(f - 4.0).max() < 0.5
    # friction on the object along the sliding velocity: f∥ = μ f⊥
    assert (series["f_t"][sl] / f).mean() == pytest.approx(s.friction, rel=0.03)


def test_indentation_follows_its_reference(full_trial: tuple) -> None:
    _, result, _, trial = full_trial
    times = phase_times(result, "indentation")
    ind = between(result, times["indent"] + 0.5, result.action_windows["indentation"][1])
    series = result.series
    assert ind.sum() > 3000
    f = series["f_n"][ind]
    assert f.min() > 0.0  # stays in contact
    # the force oscillates at the sine's ω (the paper's 8 rad/s, raised with √κ_probe on a stiff
    # object's force sine): its spectrum peaks there
    ind_cfg = trial.cfg.actions.indentation
    omega = force_frequency(ind_cfg, trial.ctx.kappa_probe) if trial.actions[2].force_mode else 8.0
    if trial.ctx.kappa_probe > 5 * ind_cfg.force_frequency_kappa_n_per_m:
        assert omega > 16.0
    spec = np.abs(np.fft.rfft(f - f.mean()))
    freq = np.fft.rfftfreq(f.size, 1e-3) * 2 * np.pi
    assert freq[int(np.argmax(spec))] == pytest.approx(omega, rel=0.15)


# ---------------------------------------------------------------------------- position-mode indentation


def test_soft_indentation_tracks_the_papers_position_sine() -> None:
    """On the sponge (κ ≈ 400 N/m: 2 cm of indentation is 8 N) the indentation is the paper's
    x⊥r = surface + 0.01 + 0.01 sin(8τ); the finger tracks it within 1 mm."""
    # max_force_n high enough that the probe's κ does not switch it to the force sine
    overrides = {**NEAR, "actions": {"indentation": {"duration_s": 2.0, "max_force_n": 50.0}}}
    result, trial, _ = run("sponge", ["indentation"], overrides)
    assert result.completed, result.reason
    times = phase_times(result, "indentation")
    # (the cycle that starts the sine still returns the approach's end point, at rest)
    ind = between(result, times["indent"] + 0.0005, result.action_windows["indentation"][1])
    s = result.series
    tau = s["t"][ind] - times["indent"]
    surface = trial.ctx.surface_x
    assert s["r_n"][ind] == pytest.approx(surface + 0.01 + 0.01 * np.sin(8.0 * tau), abs=2e-6)
    assert s["rd_n"][ind] == pytest.approx(0.08 * np.cos(8.0 * tau), abs=1e-4)
    assert np.abs(s["x_n"][ind] - s["r_n"][ind]).max() < 1e-3


# ---------------------------------------------------------------------------- determinism


def test_same_seed_and_config_give_identical_series() -> None:
    a, _, _ = run("acrylic", ["tap"])
    b, _, _ = run("acrylic", ["tap"])
    assert a.completed and b.completed
    assert len(a.series) == len(b.series)
    timing = {"wall", "lateness", "compute"}  # the host's clock, not the robot's
    for name in COLUMNS:
        if name not in timing:
            assert np.array_equal(a.series[name], b.series[name], equal_nan=True), name
    assert a.events == b.events and a.estimates == b.estimates
    # … and another object sample (trial index) gives a different run
    c, _, _ = run("acrylic", ["tap"], trial=1)
    assert not np.array_equal(a.series["f_n"][: len(c.series)], c.series["f_n"][: len(a.series)])


@contextlib.contextmanager
def inline_robot(obj: str = "sponge") -> Iterator[tuple[HMan, Any, Any]]:
    """(robot set up, emulator, config) on the inline emulator, in this thread; shut down after."""
    from sim_backend import inline_emulator

    cfg = load_config(overrides=NEAR)
    bus, emu = inline_emulator(cfg, obj)
    try:
        robot = HMan(cfg, bus=bus)
        try:
            robot.setup()
            yield robot, emu, cfg
        finally:
            robot.shutdown()
    finally:
        bus.shutdown()


def test_a_trial_ends_with_zero_torque_applied_before_the_shutdown() -> None:
    """Trial.run leaves the drives applying zero torque, not merely commanded it: the zero RPDO
    is synchronous and acts at the next SYNC (CiA 301), so the release sends one. Checked on the
    emulated drives (inline, in this thread) before HMan.shutdown() runs."""
    with inline_robot() as (robot, emu, cfg):
        applied: list[list[float]] = []
        tr = Trial(robot, cfg, ["indentation"], pace="flat-out",
                   on_cycle=lambda _row: applied.append([d.torque_command_nm for d in emu.drives]))
        res = tr.run(max_cycles=2500)  # pressing into the sponge: the drives apply torque
        assert res.status == "aborted"
        assert min(abs(t) for t in applied[-1]) > 1e-3  # N·m, in the last cycle
        assert [d.torque_command_nm for d in emu.drives] == [0.0, 0.0]


def test_a_stop_request_whose_interrupt_was_swallowed_still_stops_the_trial() -> None:
    """A Ctrl-C whose KeyboardInterrupt a finalizer swallowed (``Exception ignored in __del__``)
    left ``hman run``'s handler "already stopping" and the trial running, unstoppable: the trial
    now also ends on ``stop_requested()``, as Ctrl-C does, with zero torque applied."""
    with inline_robot() as (robot, emu, cfg):
        asked = iter([False] * 1999 + [True])  # the request comes in the 2000th cycle
        tr = Trial(robot, cfg, ["indentation"], pace="flat-out", stop_requested=lambda: next(asked))
        res = tr.run(max_cycles=5000)
        assert (res.status, res.reason) == ("aborted", "interrupted (Ctrl-C)")
        assert len(res.series) == 2000
        assert [d.torque_command_nm for d in emu.drives] == [0.0, 0.0]


def test_the_packed_record_holds_exactly_the_rows_the_loop_built() -> None:
    n, count = len(COLUMNS), 2 * ROWS_PER_BLOCK + 3  # three blocks, the last one partly filled
    built = [tuple(float(100 * i + j) for j in range(n)) for i in range(count)]
    built[1] = (-0.0, float("nan"), float("inf"), 1e-310, *built[1][4:])  # sign, NaN, inf, subnormal
    rows = Rows()
    assert rows.last is None and len(rows) == 0 and Series(rows).data.shape == (0, n)
    for r in built:
        rows.append(r)
    data = Series(rows).data
    assert len(rows) == count and rows.last is built[-1] and data.shape == (count, n)
    assert data.tobytes() == b"".join(np.array(r, dtype=np.float64).tobytes() for r in built)  # bit for bit
    assert np.array_equal(to_array(built), data, equal_nan=True)
    with pytest.raises(ValueError, match="expected"):
        to_array([built[0][:-1]])
