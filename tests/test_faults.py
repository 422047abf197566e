"""Fault injection (sim_backend.faults) and the fault matrix: every kind injected into a real
``hman run`` trial (built-in emulator, recorder, supervisor, shutdown), then the emulated drives,
the recording and the exit code checked."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hman_driver.cia402 import DriveState
from hman_driver.config import load_config
from hman_driver.config.reactions import STOPPING
from realtime import fault_matrix
from realtime.supervisor import REACTIONS
from sim_backend.faults import KINDS, TRIAL_KINDS, FaultSpecError, parse_fault


def test_a_spec_gives_kind_arguments_and_time() -> None:
    f = parse_fault("drop-tpdo:p=0.5,burst=3@1.25")
    assert (f.name, f.args, f.at_s) == ("drop-tpdo", {"p": 0.5, "burst": 3}, 1.25)
    assert parse_fault("drive-fault").args == {"node": None, "code": 0x2310}
    assert parse_fault("drive-fault:node=2,code=0x8130").args == {"node": 2, "code": 0x8130}
    assert parse_fault("delay-tpdo:5").args == {"cycles": 5}  # one argument: the name may be left out
    assert parse_fault("master-hang").at_s == 0.0


@pytest.mark.parametrize(
    ("spec", "says"),
    [
        ("nope", "unknown kind 'nope'; known: drop-tpdo"),
        ("drop-tpdo:q=1", "drop-tpdo has no argument 'q' (arguments: p, burst)"),
        ("drop-tpdo:p=2", "drop-tpdo p='2': expected a probability in [0, 1]"),
        ("drop-tpdo:p=x", "drop-tpdo p='x': expected a number"),
        ("drive-fault:code=0x10", "drive-fault code='0x10': expected an EMCY error code 0x1000..0xFFFF"),
        ("bus-off@-1", "@-1: expected finite seconds >= 0"),
        ("bus-off@nan", "@nan: expected finite seconds >= 0"),
        ("bus-off@soon", "@soon: expected seconds after the trial starts"),
    ],
)
def test_a_bad_spec_is_one_line_naming_what_is_wrong(spec: str, says: str) -> None:
    with pytest.raises(FaultSpecError) as exc:
        parse_fault(spec)
    assert str(exc.value).startswith(f"--fault {spec!r}: {says}")
    assert "\n" not in str(exc.value)


def test_the_cli_refuses_a_bad_fault_without_a_traceback() -> None:
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            "from realtime.cli import main; raise SystemExit(main())",
            "run",
            "--fault",
            "drop-tpdo:p=7",
            "--no-record",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert "--fault: drop-tpdo p='7': expected a probability in [0, 1]" in r.stderr


def test_the_matrix_covers_every_kind() -> None:
    kinds = {s.partition(":")[0] for s in fault_matrix.MATRIX_FAULTS}
    assert kinds == set(TRIAL_KINDS)  # those: test_deploy_preflight


#: kinds after which the faulted drive no longer takes its RPDOs (NMT PRE-OPERATIONAL, or deaf to
#: them): the loop's zero-torque RPDO cannot reach it and it keeps its last torque until the
#: shutdown's SDO quick stop and disable (checked below, after the shutdown)
PDO_DEAF = {"leave-operational", "ignore-torque"}
CFG = load_config()
MATRIX_ROWS = [(spec, None) for spec in fault_matrix.MATRIX_FAULTS] + list(fault_matrix.RETRACT_ROWS.items())


@pytest.mark.parametrize(("spec", "reactions"), MATRIX_ROWS)
def test_every_fault_ends_safe_with_nothing_lost(spec: str, reactions: dict[str, str] | None, tmp_path: Path) -> None:
    row, emu, rec = fault_matrix.run_fault(spec, workdir=tmp_path, reactions=reactions)
    kind = spec.partition(":")[0]
    assert rec is not None and row.samples_lost == 0, row
    # the moment the trial returned, before the shutdown: zero torque applied by every drive
    # (the zero RPDO and the SYNC that applies it), whatever the drive's state
    at_stop = emu.faults.at_stop
    assert at_stop is not None
    for i, torque in enumerate(at_stop.torque_nm):
        if kind in PDO_DEAF and i == 0:  # the faulted drive (the first) hears no RPDO: see PDO_DEAF
            continue
        assert torque == 0.0, (spec, at_stop)
    for d in emu.drives:  # after the shutdown: every drive powerless
        assert d.state in (DriveState.SWITCH_ON_DISABLED, DriveState.FAULT), (spec, d.node_id, d.state)
        assert d.torque_command_nm == 0.0
        assert d.nmt_state == "PRE-OPERATIONAL"
    assert row.detected, row
    assert KINDS[kind].caught_by(row.condition), row
    expected = (reactions or {}).get(row.condition, REACTIONS[row.condition])
    assert row.reaction == expected, row  # the reaction actually used: a retract came through
    if row.reaction in STOPPING:
        assert row.safe_cycles is not None and row.safe_cycles <= fault_matrix.SAFE_WITHIN_CYCLES, row
        assert row.exit_code == 1, row
        assert rec.status is not None and rec.status["status"] == "aborted"
        # the stop is an event of the recording, and its final status says the same
        assert rec.status["reason"].startswith(("SafetyStop: ", "ActionError: "))
        assert any(e["source"] == "supervisor" and e["what"] == rec.status["reason"] for e in rec.events)
    else:  # a warning, recorded; the trial goes on to its end
        assert row.exit_code == 0, row
        assert any(e["what"].startswith(f"warning ({row.condition})") for e in rec.events)
    if row.reaction == "retract":  # its outcome is recorded, and it ended off the object
        assert row.retract_cycles is not None and row.retract_cycles > 0
        assert any(e["source"] == "supervisor" and e["what"].startswith("retract done: ") for e in rec.events)
        # off the object as far as the sensor tells (the collapsed surface still touches at 0.1 N)
        assert at_stop.f_normal < 0.3, at_stop  # actions.surface_search.force_threshold_n


@pytest.mark.parametrize(
    ("spec", "timeout_ms", "period_ms"),
    [
        # the master's watch of a drive (drives.heartbeat_timeout_s) against that drive's heartbeat
        # period (heartbeat_producer_ms); node 2 too: it is polled after node 1 in each cycle
        ("drive-heartbeat", CFG.drives.heartbeat_timeout_s * 1e3, CFG.drives.heartbeat_producer_ms),
        ("drive-heartbeat:node=2", CFG.drives.heartbeat_timeout_s * 1e3, CFG.drives.heartbeat_producer_ms),
        # the drives' own watch of the master (0x1016) against the master's heartbeat period
        ("master-hang", CFG.drives.master_heartbeat_timeout_ms, CFG.drives.master_heartbeat_ms),
    ],
)
def test_the_heartbeat_rows_react_at_their_configured_timeout_in_sim_time(
    spec: str, timeout_ms: float, period_ms: float, tmp_path: Path
) -> None:
    """In cycles of the emulator's time (1 ms each at loop.rate_hz = 1000; a flat-out run puts
    both sides' heartbeats on it), from the last heartbeat heard to the reaction: at least the
    configured timeout and at most one heartbeat period and one cycle more. A watch reacting
    19 times late (1900 cycles) or early (before 100) fails; so would one left on the wall clock,
    which flat out runs behind the cycles."""
    row, _emu, _rec = fault_matrix.run_fault(spec, workdir=tmp_path)
    cycle_ms = 1e3 / CFG.loop.rate_hz
    timeout, period = round(timeout_ms / cycle_ms), round(period_ms / cycle_ms)
    assert row.detected and row.timeout_cycles == timeout, row
    assert row.waited_cycles is not None and timeout <= row.waited_cycles <= timeout + period + 1, row
    # from the injection the last heartbeat may be up to one period old already
    assert row.detect_cycles is not None and timeout - period <= row.detect_cycles <= timeout + 2, row
    assert f"{timeout_ms:g} ms = {timeout} cycles" in row.note


# ------------------------------------------------------------------ the retract reaction
#: the sponge 8 mm from home, a 3 N force limit (the indentation presses up to 8 N) that retracts
RETRACT_ON_FORCE = {
    "plant": {"surface_distance_m": 0.008},
    "actions": {"indentation": {"duration_s": 2.0}},
    "safety": {"max_normal_force_n": 3.0, "reactions": {"force_normal": "retract"}},
}


def retract_trial(monkeypatch: pytest.MonkeyPatch | None = None, second_fault_after: int | None = None):  # type: ignore[no-untyped-def]
    """A force-limit trip with reaction retract on the inline emulator, flat out. Returns the
    trial, its result, the emulator, what the emulated robot was when ``Trial.run`` returned
    (before any shutdown: (state, applied torque) per drive, x⊥ and f⊥ of the plant) and the
    drives' states after the shutdown. ``second_fault_after``: that many retract cycles in,
    drive 1 faults (EMCY 0x2310 and FAULT, as an over-current would)."""
    from hman_driver.config import load_config
    from hman_driver.robot import HMan
    from realtime import trial as trial_mod
    from sim_backend import inline_emulator

    cfg = load_config(overrides=RETRACT_ON_FORCE)
    bus, emu = inline_emulator(cfg, "sponge", seed=0)
    if second_fault_after is not None and monkeypatch is not None:
        class FaultingRetract(trial_mod.Retract):
            steps = 0

            def step(self, t, st, ctx):  # type: ignore[no-untyped-def]
                FaultingRetract.steps += 1
                if FaultingRetract.steps == second_fault_after:
                    emu.inject_drive_fault(cfg.drives.nodes[0].node_id)
                return super().step(t, st, ctx)

        monkeypatch.setattr(trial_mod, "Retract", FaultingRetract)
    robot = HMan(cfg, bus=bus)
    try:
        robot.setup()
        robot.clock = emu.lockstep()  # as hman run flat out: heartbeats on the emulator's time, not the load's
        tr = trial_mod.Trial(robot, cfg, ["indentation"], pace="flat-out")
        result = tr.run()
        at_return = (
            [(d.state, d.torque_command_nm) for d in emu.drives],
            emu.plant.x_normal,
            emu.plant.f_normal,
        )
    finally:
        robot.shutdown()
        bus.shutdown()
    emu.poll()  # the drives finish their quick stop
    return tr, result, emu, at_return, [d.state for d in emu.drives], cfg


def test_a_force_limit_trip_with_retract_ends_off_the_surface_before_the_drives_are_disabled() -> None:
    tr, result, emu, (drives, x_plant, f_plant), after, cfg = retract_trial()
    s = cfg.safety
    assert tr.fault == "force_normal" and tr.reaction == "retract", (tr.fault, tr.reaction, result.reason)
    assert result.status == "aborted" and result.reason.startswith("SafetyStop: normal force")
    r = tr.retract
    assert r is not None and r.x_start > 0.008  # it tripped pressing into the sponge (surface at 8 mm)
    # when the trial returned: off the surface (the plant's own contact force and surface), a
    # clearance from it, moved back at least the clearance; the drives still enabled (the
    # retract needed them) but with zero torque applied
    assert f_plant == 0.0, f_plant
    assert x_plant <= emu.surface.x0_m - 0.8 * s.retract_clearance_m, (x_plant, emu.surface.x0_m)
    assert x_plant <= r.x_start - s.retract_clearance_m, (x_plant, r.x_start)
    for state, torque in drives:
        assert state is DriveState.OPERATION_ENABLED
        assert torque == 0.0
    # the retract's cycles: force-limited command, no push beyond where it started
    series = result.series
    sel = series["action"] == len(tr.names)  # the retract's rows: past the trial's sequence
    assert sel.sum() > 10
    assert np.abs(series["u_n"][sel]).max() <= s.retract_max_force_n + 1e-9
    assert series["f_n"][sel].max() <= 1.05 * s.max_normal_force_n  # a little momentum, no push
    assert (series["t"][sel][-1] - series["t"][sel][0]) < s.retract_timeout_s
    # the record: the stop, the retract's phases, its outcome
    supervisor = [w for _, src, w in result.events if src == "supervisor"]
    assert supervisor[0] == result.reason
    assert supervisor[-1].startswith("retract done: x⊥ ")
    assert any(a == "retract" and w.startswith("contact lost at x⊥ = ") for _, a, w in result.events)
    for state in after:  # then the shutdown's quick stop and disable voltage
        assert state is DriveState.SWITCH_ON_DISABLED


def test_a_retract_interrupted_by_a_second_fault_quick_stops(monkeypatch: pytest.MonkeyPatch) -> None:
    tr, result, _emu, (drives, _x, _f), after, _cfg = retract_trial(monkeypatch, second_fault_after=20)
    assert tr.fault == "force_normal" and tr.reaction == "retract→quick_stop", (tr.reaction, result.reason)
    assert result.reason.startswith("SafetyStop: normal force")
    assert "; the retract failed: SafetyStop: " in result.reason and "EMCY" in result.reason
    series = result.series
    n_retract = int((series["action"] == len(tr.names)).sum())
    assert 20 <= n_retract <= 20 + 3  # stopped within the supervisor's few cycles of the fault
    for _state, torque in drives:  # the stop leaves zero torque applied, also on the faulted drive
        assert torque == 0.0
    assert after[0] is DriveState.FAULT and after[1] is DriveState.SWITCH_ON_DISABLED


def test_retract_is_refused_for_a_condition_that_needs_the_drives_or_the_sensor(tmp_path: Path) -> None:
    from hman_driver.config import ConfigError, load_config

    for condition in ("heartbeat_lost", "missed_cycles", "emcy", "bus_off", "sensor_fault"):
        with pytest.raises(ConfigError) as exc:
            load_config(overrides={"safety": {"reactions": {condition: "retract"}}})
        assert exc.value.key == f"safety.reactions.{condition}"
        assert "expected one of quick_stop (a retract needs working drives and force sensor" in str(exc.value)
    with pytest.raises(ConfigError) as exc:
        load_config(overrides={"safety": {"reactions": {"force_limit": "retract"}}})
    assert exc.value.key == "safety.reactions.force_limit" and "force_normal" in str(exc.value)
    with pytest.raises(ConfigError) as exc:  # 5 mm at 2 mm/s takes 2.5 s + the ramp
        load_config(
            overrides={"safety": {"reactions": {"workspace": "retract"}, "retract_speed_m_per_s": 0.002}}
        )
    assert exc.value.key == "safety.retract_timeout_s" and "= 2.52 s" in str(exc.value)
    cfg = load_config(overrides={"safety": {"reactions": {"workspace": "retract", "estimator": "retract"}}})
    assert cfg.safety.reaction("workspace") == "retract" and cfg.safety.reaction("speed") == "quick_stop"


def test_hman_run_says_where_the_retract_went(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The CLI: exit 1 with the reason naming the stop, then one line with the retract's outcome."""
    import yaml

    from realtime.cli import main

    overlay = tmp_path / "retract.yaml"
    overlay.write_text(yaml.safe_dump(RETRACT_ON_FORCE))
    argv = ["run", "--object", "sponge", "--actions", "indentation", "--pace", "flat-out", "--no-record"]
    assert main([*argv, "--config-overlay", str(overlay)]) == 1
    out = capsys.readouterr().out
    assert "trial aborted: SafetyStop: normal force " in out
    assert "then retracted: x⊥ 0.0" in out


def state(x: float, v: float = 0.0, f: float = 0.0):  # type: ignore[no-untyped-def]
    from hman_driver.robot import RobotState

    return RobotState(0, 0.0, x, 0.0, v, 0.0, f, 0.0, None, (0.0, 0.0), (0.0, 0.0), (0, 0), True, True, 0.0)


def test_a_retract_never_moves_forward_and_fails_on_a_rising_speed() -> None:
    """Pure: a stop already beyond the workspace's low end (x⊥ = −12 mm, limit −10 mm) holds its
    reference there; a speed 20 % above the larger of where it started and the limit fails it."""
    from realtime.actions.base import Context
    from realtime.actions.retract import Retract, RetractFailed

    s = CFG.safety
    ctx = Context(contact_force_n=0.3)
    r = Retract(s, "test")
    r.begin(0.0, state(-0.012), ctx)
    for k in range(1, 200):
        sp = r.step(k * 1e-3, state(-0.012), ctx)
        assert sp.r_normal <= -0.012 + 1e-12 and sp.force_limit == s.retract_max_force_n
        assert not sp.feed_forward
    r = Retract(s, "test")
    r.begin(0.0, state(0.02, v=0.1, f=5.0), ctx)
    r.step(1e-3, state(0.02, v=1.19 * s.max_speed_m_per_s, f=5.0), ctx)  # not yet 20 % above
    with pytest.raises(RetractFailed, match="speed"):
        r.step(2e-3, state(0.02, v=1.21 * s.max_speed_m_per_s, f=5.0), ctx)
