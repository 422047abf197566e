"""``hman bench soak``: trials back to back on one emulator, each fault injected and cleared.

The CI version (25 s, the whole file ~30 s) runs in lockstep, flat out (``pace="flat-out"``), while the 10-minute bench
is paced at 1 kHz. Paced, a loaded 2-CPU machine without SCHED_FIFO cannot keep the loop's rate
(measured at load 7.5: 11633 deadlines skipped in 11541 cycles, a 4.3 s trial took 12.5 s of
wall time), so how many trials ran and whether one overran its bound would depend on the
machine's load. In lockstep a trial gives the same cycles as paced (test_pace_equivalence.py)
at whatever speed the machine allows: the test is about detecting, clearing and losing nothing.
The timing summary is printed, not asserted.
"""

from __future__ import annotations

import gc
import itertools
import random
import signal
import threading
from pathlib import Path

import can
import pytest

from hman_driver.config import load_config
from realtime import fault_matrix
from realtime.bench import soak
from realtime.cli import main
from sim_backend import inline_emulator
from sim_backend.faults import KINDS, TRIAL_KINDS, install, parse_fault

#: the CI budget of this file is 30 s of wall time: the soak 25 s, the other tests ~6 s
CI_DURATION_S = 25.0
#: the deck of this seed: leave-operational, no fault, bus-off, drive-reboot, master-hang,
#: error-frame, freeze-sensor, ignore-torque, drive-fault, garbage, … — the trial without a fault
#: comes second (it must complete after a drive was taken out of OPERATIONAL), so even a machine
#: so loaded that only two trials fit in 30 s runs it; an idle one runs about ten
CI_SEED = 1964
MAX_FD_GROWTH = 2  # after the first trial (imports, the first recorder process) nothing should grow
MAX_THREAD_GROWTH = 1


def test_a_short_soak_detects_clears_and_loses_nothing(tmp_path: Path) -> None:
    lines: list[str] = []
    result = soak.run_soak(CI_DURATION_S, seed=CI_SEED, out=tmp_path, pace="flat-out", say=lines.append)
    s = soak.summary(result)
    print("\n".join(lines))
    print(soak.table(s))  # the timing is printed, not asserted
    trials = result.trials
    assert trials and trials[0].kind == "leave-operational", lines  # the seed's deck, as above
    if len(trials) >= 2:
        assert trials[1].kind == "" and trials[1].status == "completed" and trials[1].exit_code == 0, lines
    for t in trials:
        assert t.failure == "", t
        assert t.samples_lost == 0, t
        if not t.kind:
            continue
        assert t.detected, t
        assert KINDS[t.kind].caught_by(t.condition), t
        if t.reaction == "quick_stop":
            assert t.safe_cycles is not None and t.safe_cycles <= 3, t
            assert t.exit_code == 1, t
    # every trial was recorded, and the read-back that counted the lost samples found them all
    assert len(list(tmp_path.glob("soak-*.mcap"))) == len(trials)
    first, end = result.resources["first"], result.resources["end"]
    assert end["fds"] - first["fds"] <= MAX_FD_GROWTH, result.resources
    assert end["threads"] - first["threads"] <= MAX_THREAD_GROWTH, result.resources
    # every recorder process was waited for (a process another test left behind is not ours)
    assert end["children"] <= result.resources["start"]["children"], result.resources
    # bounded: no trial starts unless it fits, none runs past its bound
    assert result.wall_s <= CI_DURATION_S + soak.TRIAL_BOUND_S
    assert s["failures"] == 0 and s["no_fault"]["completed"] == s["no_fault"]["trials"]


def test_a_trial_past_its_bound_is_stopped_in_order_and_is_a_failure_row(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A 2.5 s bound on a trial that takes longer (a 60 s indentation: ~62 000 cycles, far more
    than any machine runs flat out in 2.5 s): the watchdog stops it as Ctrl-C does, the recording
    keeps every cycle, the row says why it failed, and the soak goes on to its end."""
    bound = 2.5
    real_args = fault_matrix.trial_args

    def long_trial(*args, **kwargs):  # type: ignore[no-untyped-def]
        a = real_args(*args, **kwargs)
        a.indentation_s = 60.0
        return a

    monkeypatch.setattr(fault_matrix, "trial_args", long_trial)
    monkeypatch.setattr(soak, "TRIAL_BOUND_S", bound)
    monkeypatch.setattr(soak, "FIRST_ESTIMATE_S", 0.01)
    monkeypatch.setattr(soak, "deck", lambda rng: itertools.repeat(None))  # trials without a fault
    # 2 s: time for the emulator's start on a loaded machine; after a trial of 2.5 s no other fits
    result = soak.run_soak(2.0, out=tmp_path, pace="flat-out")
    (t,) = result.trials
    assert not result.interrupted
    assert t.failure == f"neither completed nor stopped within its {bound:g} s bound", t
    assert bound <= t.wall_s <= bound + soak.GRACE_S, t
    assert t.samples_lost == 0, t
    if t.status != "error":  # stopped in the loop (on a very slow machine: still in its set-up)
        assert t.status == "aborted" and t.reason.startswith("interrupted"), t
        assert 0 < t.cycles < 60_000, t


def test_the_watchdog_interrupts_a_blocked_main_thread_and_is_quiet_otherwise() -> None:
    dog = soak.Watchdog(on_hang=lambda: None)
    never = threading.Event()
    with pytest.raises(KeyboardInterrupt), dog.bound(0.05):
        never.wait(5.0)  # a blocking wait: SIGINT to the main thread wakes it
    assert dog.fired
    with dog.bound(5.0):
        pass
    assert not dog.fired


def test_every_kind_and_argument_has_a_draw_the_parser_accepts() -> None:
    cfg = load_config()
    rng = random.Random(1)
    for kind in TRIAL_KINDS:
        lo, hi = soak.WINDOWS.get(kind, (0.1, soak.LAST_INJECTION_S))
        for _ in range(50):
            spec, at = soak.draw_fault(kind, rng, cfg)
            f = parse_fault(f"{spec}@{at}")  # raises on an argument out of its range
            assert f.name == kind and lo <= f.at_s <= hi
    burst = [parse_fault(soak.draw_fault("drop-tpdo", rng, cfg)[0]).args["burst"] for _ in range(200)]
    assert min(burst) >= 4 * (cfg.safety.max_missed_cycles + 1)  # long enough to be missed cycles


#: by hand from the ATI manual summary (docs: /work/shared/docs/ati-netcanoem.md): base 0x68 (the
#: config's force_sensor.base_id), opcode 0x0 "read strain-gauge data", no data; the reply is two
#: frames, 0x680 (status u16, sg0, sg2, sg4, big-endian int16) and 0x681 (sg1, sg3, sg5)
READ_GAUGES = can.Message(arbitration_id=0x680, data=b"", is_extended_id=False)
SYNC = can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)  # CiA 301 default COB-ID


def _cycle(bus) -> list[can.Message]:  # type: ignore[no-untyped-def]
    """One SYNC and one gauge request from the master's side; every frame that came back."""
    bus.send(SYNC)
    bus.send(READ_GAUGES)
    out = []
    while (msg := bus.recv(0.0)) is not None:
        out.append(msg)
    return out


def _gauges(frames: list[can.Message]) -> tuple[int, list[int]] | None:
    """(status, sg0…sg5) of the gauge reply among ``frames`` (None if it did not come)."""
    first = [bytes(m.data) for m in frames if m.arbitration_id == 0x680 and len(m.data) == 8]
    second = [bytes(m.data) for m in frames if m.arbitration_id == 0x681 and len(m.data) == 6]
    if not (first and second):
        return None
    a, b = first[-1], second[-1]
    g = [
        int.from_bytes(x[i : i + 2], "big", signed=True)
        for x, i in ((a, 2), (b, 0), (a, 4), (b, 2), (a, 6), (b, 4))
    ]
    return int.from_bytes(a[:2], "big"), g


def test_clearing_every_fault_leaves_a_healthy_emulator() -> None:
    cfg = load_config()
    assert cfg.force_sensor.base_id == 0x68 and cfg.can.sync_cob_id == 0x080  # what the frames above use
    bus, emu = inline_emulator(cfg, "sponge")
    bus.set_filters(None)  # every frame the emulator sends
    try:
        for node in (1, 2):  # CiA 301 expedited SDO download, 2 bytes: 0x1017:00 = 20 ms
            emu.handle(
                can.Message(
                    arbitration_id=0x600 + node, data=bytes.fromhex("2B17100014000000"), is_extended_id=False
                )
            )
        stiffness = emu.plant.surface.stiffness_n_per_m
        hb = [d.heartbeat_period_s for d in emu.drives]
        assert hb == [0.02, 0.02]
        inj = install(emu, [parse_fault(k) for k in TRIAL_KINDS])  # all of them at once, at 0 s
        inj.arm()
        emu.handle(SYNC)  # activates them
        with pytest.raises(can.CanOperationError):  # bus-off: the master's next send fails
            bus.send(SYNC)
        frames = _cycle(bus)
        assert _gauges(frames) is None  # drop-force: no reply
        assert any(m.is_error_frame for m in frames)  # error-frame p=1
        assert any(len(m.data) == 3 for m in frames)  # garbage p=1
        assert emu.plant.surface.stiffness_n_per_m < stiffness
        assert emu.drives[0].heartbeat_period_s == 0  # drive-heartbeat (the first drive)
        inj.clear()
        assert emu.faults is None and "send" not in vars(emu.bus)  # the injector is off the bus
        frames = _cycle(bus)
        reply = _gauges(frames)
        assert reply is not None, frames
        status, sg = reply
        assert status == 0 and max(abs(g) for g in sg) < 32767  # not flagged, not saturated
        assert _gauges(_cycle(bus)) != reply  # not frozen: the next sample has new noise
        assert not any(m.is_error_frame or len(m.data) == 3 for m in frames)
        assert emu.plant.surface.stiffness_n_per_m == stiffness
        assert [d.heartbeat_period_s for d in emu.drives] == hb
    finally:
        bus.shutdown()


def test_bench_soak_refuses_an_out_folder_with_an_earlier_soak(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "soak-0001-bus-off.mcap").write_bytes(b"")
    assert main(["bench", "soak", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "holds recordings of an earlier soak (soak-0001-bus-off.mcap" in err and err[-1] == "\n"
    assert "Traceback" not in err


def test_bench_soak_refuses_a_duration_no_trial_fits_in(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "soak", "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert err == f"hman bench: --duration 1: expected at least {soak.FIRST_ESTIMATE_S:g} s (one trial)\n", (
        err
    )


def test_ctrl_c_ends_the_soak_after_the_running_trial_stopped_in_order(tmp_path: Path) -> None:
    """The user's Ctrl-C (SIGINT to the main thread, 1 s in: in the first trial's set-up or loop)
    ends the soak: the interrupted trial is not counted as a result, nothing is left running."""
    # No cyclic GC until the first trial ends (its resume_gc turns it on): a SIGINT that lands in a finalizer (an earlier test's bus's __del__)
    # is swallowed as "Exception ignored" (seen in the full suite), and the trial's handler then
    # ignores the next one as "already stopping" -- a hazard of hman run's stop_signals, not of
    # the soak (the soak's own bound still ends such a trial).
    gc.collect()
    gc.disable()
    main_thread = threading.main_thread().ident
    timer = threading.Timer(1.0, signal.pthread_kill, (main_thread, signal.SIGINT))
    timer.start()
    try:
        result = soak.run_soak(60.0, seed=CI_SEED, out=tmp_path, pace="flat-out")
    finally:
        timer.cancel()
        gc.enable()
    assert result.interrupted and result.trials == []
    assert result.wall_s < 30.0  # not the 60 s asked
    # the recorder process was closed and waited for
    assert result.resources["end"]["children"] <= result.resources["start"]["children"]


def _trial(**kw: object) -> soak.SoakTrial:
    base = {"index": 1, "fault": "bus-off", "kind": "bus-off", "at_s": 1.0, "status": "aborted", "reason": ""}
    ok = {"condition": "bus_off", "detected": True, "detect_cycles": 0, "safe_cycles": 2}
    return soak.SoakTrial(**{**base, **ok, "reaction": "quick_stop", "exit_code": 1, **kw})  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("change", "why"),
    [
        ({}, ""),
        ({"detected": False, "exit_code": 0, "status": "completed"}, "not detected"),
        ({"safe_cycles": 4}, "safe 4 cycles after detection, goal 3"),
        ({"safe_cycles": None}, "safe None cycles after detection, goal 3"),
        ({"samples_lost": 7}, "7 recorded samples lost"),
        ({"exit_code": 3}, "exit code 3, expected 1"),
        ({"kind": "", "fault": "", "status": "completed", "exit_code": 0}, ""),
        (
            {"kind": "", "fault": "", "status": "aborted", "reason": "SafetyStop: x"},
            "a trial without a fault did not complete: SafetyStop: x",
        ),
        (
            {"kind": "garbage", "reaction": "warn", "safe_cycles": None, "exit_code": 0},
            "",
        ),  # a warning goes on
    ],
)
def test_a_trial_fails_for_what_the_soak_must_not_see(change: dict, why: str) -> None:
    assert soak.judge(_trial(**change)) == why


def test_a_soak_whose_trials_cannot_start_stops_after_three(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A bring-up that fails every time (the emulator did not come back) is a failure row each,
    and after MAX_FAILED_STARTS in a row the soak ends instead of spinning until its duration."""
    import realtime.cli.run_cmd

    def fails(*args: object, **kwargs: object) -> None:
        raise RuntimeError("node 1 stays in FAULT after a fault reset")

    monkeypatch.setattr(realtime.cli.run_cmd, "run_trial", fails)
    result = soak.run_soak(60.0, out=tmp_path, pace="flat-out")
    assert len(result.trials) == soak.MAX_FAILED_STARTS == 3
    assert all(
        t.failure == "did not run: RuntimeError: node 1 stays in FAULT after a fault reset"
        for t in result.trials
    )
    assert (
        result.gave_up
        == "3 trials in a row did not run (the last: RuntimeError: node 1 stays in FAULT after a fault reset)"
    )
    assert result.wall_s < 30.0
