"""The estimator feed shared by Trial.run and hman replay: predict every period, update only with
fresh measurements; the action sequencer's windows."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimation.reference import ReferenceDEKF
from hman_driver.config import load_config
from realtime.actions.base import Action, Context, Setpoint
from realtime.actions.sequencer import Sequencer
from realtime.feed import EstimatorFeed, theta_prior

# no actuation delay: the command sent in the previous cycle is the one that acted
CFG = load_config(overrides={"estimator": {"bilateral": False}, "loop": {"actuation_delay_cycles": 0}})


def _contact_inputs(n: int, seed: int = 0) -> list[tuple[float, float, float, float]]:
    """(u⊥, x⊥, x∥, f⊥) of a finger pressed into a Kelvin–Voigt surface (κ 800 N/m, d 5 N·s/m,
    F0 0.5 N), oscillating 3 mm at 8 Hz: always in contact (f⊥ > 0.5 N)."""
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        t = i * CFG.period_s
        x = 0.004 + 0.003 * math.sin(2 * math.pi * 8.0 * t)
        v = 0.003 * 2 * math.pi * 8.0 * math.cos(2 * math.pi * 8.0 * t)
        f = 0.5 + 800.0 * x + 5.0 * v + 0.02 * float(rng.standard_normal())
        rows.append((f, x, 1e-4 * t, f))
    return rows


def _run(rows, force_fresh, stale_offset: float) -> list[tuple[float, float, float]]:
    """θ̂ after each cycle; a stale cycle gets the last fresh f⊥ + ``stale_offset``."""
    feed = EstimatorFeed(CFG)
    out = []
    f_last = rows[0][3]
    for (u, x, xt, f), fresh in zip(rows, force_fresh, strict=True):
        if fresh:
            f_last = f
        feed.measure(x, xt, f if fresh else f_last + stale_offset, True, fresh)
        feed.sent(u, 0.0)
        out.append(feed.dekf.theta)
    return out


def test_held_over_force_is_not_counted_as_a_new_sample() -> None:
    """Force samples dropped on 40 % of the cycles: θ̂ matches filterpy's predict every period /
    update only with the fresh samples, and does not depend on the value held over."""
    rows = _contact_inputs(1500)
    fresh = (np.random.default_rng(1).random(len(rows)) > 0.4).tolist()
    held = _run(rows, fresh, 0.0)
    other = _run(rows, fresh, 3.0)  # a different stale value (still in contact)
    assert held == other
    ref = ReferenceDEKF(EstimatorFeed(CFG).params)
    u_prev = (0.0, 0.0)
    f_last = rows[0][3]
    for (u, x, xt, f), fr in zip(rows, fresh, strict=True):
        f_last = f if fr else f_last
        ref.predict(u_prev[0], u_prev[1], f_last, f_last > CFG.estimator.contact_force_n)
        ref.update_position(x, xt)
        if fr:
            ref.update_force(f)
        u_prev = (u, 0.0)
    np.testing.assert_allclose(held[-1], ref.theta, rtol=1e-9)


def test_missing_positions_still_predict() -> None:
    """Drive TPDOs missing: the time update still runs every period (steps counts periods) and
    the covariance of x̂⊥ grows instead of standing still."""
    rows = _contact_inputs(300)
    feed = EstimatorFeed(CFG)
    for u, x, xt, f in rows[:200]:
        feed.measure(x, xt, f, True, True)
        feed.sent(u, 0.0)
    p_before = feed.dekf.p_xi_diag[0]
    for u, x, xt, f in rows[200:]:
        feed.measure(x, xt, f, False, False)
        feed.sent(u, 0.0)
    assert feed.dekf.steps == 300
    assert feed.dekf.p_xi_diag[0] > 10 * p_before


class _Once(Action):
    name = "once"

    def step(self, t: float, st, ctx: Context) -> Setpoint:  # type: ignore[no-untyped-def]
        return Setpoint(0.0, 0.0, 0.0, 0.0, done=t >= self.t0 + 0.002)


class _Twice(_Once):
    name = "twice"


def test_sequencer_begins_advances_and_closes_windows() -> None:
    seq = Sequencer([_Once(), _Twice()])
    ctx = Context()
    t = 0.0
    while True:
        sp = seq.setpoint(t, None, ctx)  # type: ignore[arg-type]
        if sp.done and seq.advance(t) is None:
            break
        t = round(t + 0.001, 6)
    assert seq.index == 1
    assert seq.close(t) == {"once": (0.0, 0.002), "twice": (0.003, 0.005)}
    cut = Sequencer([_Once()])
    cut.setpoint(0.0, None, Context())  # type: ignore[arg-type]
    assert cut.close(0.001) == {"once": (0.0, 0.001)}  # cut short: ends at the last cycle
    with pytest.raises(ValueError, match="at least one action"):
        Sequencer([])


def test_replay_is_bit_exact_with_dropped_force_samples(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The built-in emulator's sensor leaves every 4th gauge request in contact unanswered: the
    loop holds the force over (force_fresh 0 in the recording) and the replay, through the same
    feed, still reproduces θ̂ and μ̂ bit for bit."""
    import argparse

    import realtime.trial

    # a lost reply costs the cycle timeout: lockstep answers at once, so 10 ms is plenty
    monkeypatch.setattr(realtime.trial, "FLAT_OUT_TIMEOUT_S", 0.01)

    from realtime.cli.common import target
    from realtime.record import COLUMNS
    from realtime.replay import replay
    from realtime.trial import Trial
    from realtime.trial_meta import config_attachments, trial_metadata
    from recognition.recording import Recorder, load
    from sim_backend.nodes.netft import OP_READ_GAUGES

    path = tmp_path / "drops.mcap"
    cfg = load_config(
        overrides={"actions": {"indentation": {"duration_s": 1.0}}, "drives": {"heartbeat_timeout_s": 2.0}}
    )
    args = argparse.Namespace(interface=None, channel=None, object="sponge", seed=3, trial=1, config=None)
    with target(args, cfg) as tgt:
        sensor = tgt.emulator.netft
        on_frame, requests = sensor.on_frame, [0]

        def dropping(opcode: int, data: bytes, f_n: float, f_t: float) -> bool:
            if opcode == OP_READ_GAUGES and len(data) == 0 and tgt.emulator.plant.f_normal > 0.1:
                requests[0] += 1
                if requests[0] % 4 == 0:
                    return True  # the request is lost: no reply this cycle
            return on_frame(opcode, data, f_n, f_t)

        sensor.on_frame = dropping
        meta = trial_metadata(
            obj="sponge", trial=1, actions=["indentation"], seed=3, target=tgt.description, emulated=True,
            pace="flat-out", cfg=cfg, config_path=None,
        )  # fmt: skip
        rec = Recorder(
            path, columns=COLUMNS, metadata=meta, attachments=config_attachments(cfg, None, emulated=True),
            blocking=True,
        ).start()  # fmt: skip
        with rec, tgt.robot() as robot:
            robot.setup()
            trial = Trial(robot, cfg, ["indentation"], pace="flat-out", on_cycle=rec.on_cycle)
            rec.begin(robot, trial)
            result = trial.run()
            rec.detach()
            rec.finish(result)
    assert result.completed, result.reason
    loaded = load(path)
    stale = int((loaded["force_fresh"] == 0.0).sum())
    assert stale > 100  # a quarter of the contact cycles
    res = replay(loaded)
    assert res.incomplete == ""
    assert res.force_updates == len(loaded) - stale
    assert res.max_abs_diff == {"f0": 0.0, "kappa": 0.0, "d": 0.0, "mu": 0.0}


def test_an_indentation_reopens_theta_to_the_probe_prior_and_a_tap_does_not() -> None:
    """θ̂ is kept, P_θ goes back to F0 ±1 N, κ ± rebase_kappa_std·κ_probe, d ± 2√(κ_probe m⊥)
    (here κ_probe 800 N/m, m⊥ 1 kg: σ_κ 400 N/m, σ_d 56.6 N·s/m), with an event; off in the config,
    nothing changes."""
    rows = _contact_inputs(300)
    for enabled in (True, False):
        cfg = load_config(
            overrides={
                "estimator": {"bilateral": False, "reopen_theta_on_indentation": enabled},
                "loop": {"actuation_delay_cycles": 0},
                "plant": {"mass_normal_kg": 1.0},
            }
        )
        feed = EstimatorFeed(cfg)
        for u, x, xt, f in rows:
            feed.measure(x, xt, f, True, True)
            feed.sent(u, 0.0)
        ctx = Context(contact_force_n=0.3)
        ctx.kappa_probe = 800.0
        theta, before = feed.dekf.theta, feed.dekf.p_theta()
        feed.starting("tap", ctx, 1.0)
        assert feed.dekf.p_theta() == before
        feed.starting("indentation", ctx, 1.0)
        assert feed.dekf.theta == theta
        if enabled:
            assert feed.dekf.p_theta_diag == pytest.approx((1.0, 400.0**2, 4.0 * 800.0))
            assert feed.dekf.p_theta() == [list(r) for r in theta_prior(800.0, 1.0, cfg)]
            assert [e[1] for e in ctx.events] == ["estimator"]
        else:
            assert feed.dekf.p_theta() == before
            assert ctx.events == []


def test_theta_has_no_physical_range_before_the_rebase_and_has_it_after() -> None:
    """In the home frame (before the surface search's re-base) κ̂ < 0 is not a divergence: θ there
    is the paper's prior, not an object's; the re-based DEKF has the configured range."""
    from realtime.feed import rebase

    feed = EstimatorFeed(CFG)
    xi, pxi, pth = feed.dekf.xi, feed.dekf.p_xi(), feed.dekf.p_theta()
    feed.dekf.load_state(xi, pxi, (0.0, -37.5, 0.0), pth)  # as in a steel trial's search
    assert feed.divergence() is None
    ctx = Context(surface_x=0.03, kappa_probe=800.0, contact_force_n=0.3)
    feed.dekf = rebase(feed.dekf, feed.params, ctx, CFG)
    assert feed.divergence() is None
    feed.dekf.load_state(feed.dekf.xi, feed.dekf.p_xi(), (0.3, -1.0, 10.0), feed.dekf.p_theta())
    div = feed.divergence()
    assert div is not None and div.kind == "physical" and "κ̂ = -1" in div.reason


def _tangential(feed: EstimatorFeed, xs: list[float], u_t: float, f_n: float = 4.0) -> None:
    for x_t in xs:
        feed.measure(0.002, x_t, f_n, True, True)
        feed.sent(f_n, u_t)


def test_mu_is_learnt_only_while_the_finger_slides() -> None:
    """Pressed with 4 N and stuck, the encoder steps one count (1.2 µm) now and then: μ̂ and P_μμ
    stay exactly as they were (with the friction model always on, the steps move μ̂). Sliding at
    40 mm/s with u∥ = μ f⊥ (μ = 0.8, constant speed), μ̂ comes to 0.8."""
    step = 1.2e-6
    stuck = [step * (i // 50) for i in range(500)]
    always = load_config(overrides={"estimator": {"bilateral": False, "friction_sliding_speed_m_per_s": 0.0}})
    moved = EstimatorFeed(always)
    _tangential(moved, stuck, 0.3)
    assert abs(moved.dekf.mu - CFG.estimator.mu0) > 0.01
    feed = EstimatorFeed(CFG)
    _tangential(feed, stuck, 0.3)
    assert feed.dekf.mu == CFG.estimator.mu0
    # P_μμ only grew by its random walk (Q_μμ per period in contact): no measurement reached it
    assert feed.dekf.p_xi_diag[4] == pytest.approx(CFG.estimator.p_xi0[4] + 500 * CFG.estimator.q_xi[4], rel=1e-12)
    x0 = stuck[-1]
    _tangential(feed, [x0 + 0.04 * CFG.period_s * (i + 1) for i in range(3000)], 0.8 * 4.0)
    assert feed.dekf.mu == pytest.approx(0.8, rel=0.01)
