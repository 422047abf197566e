"""Fault injection (sim_backend.faults) and the fault matrix: every kind injected into a real
``hman run`` trial (built-in emulator, recorder, supervisor, shutdown), then the emulated drives,
the recording and the exit code checked."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hman_driver.cia402 import DriveState
from realtime import fault_matrix
from sim_backend.faults import KINDS, FaultSpecError, parse_fault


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
    assert kinds == {k for k, v in KINDS.items() if not v.preflight_only}  # those: test_deploy_preflight


#: the kinds the supervisor cannot see yet (none)
NOT_DETECTED: set[str] = set()


@pytest.mark.parametrize("spec", fault_matrix.MATRIX_FAULTS)
def test_every_fault_ends_safe_with_nothing_lost(spec: str, tmp_path: Path) -> None:
    row, emu, rec = fault_matrix.run_fault(spec, workdir=tmp_path)
    kind = spec.partition(":")[0]
    assert rec is not None and row.samples_lost == 0, row
    for d in emu.drives:  # whatever happened, the run ended with every drive powerless
        assert d.state in (DriveState.SWITCH_ON_DISABLED, DriveState.FAULT), (spec, d.node_id, d.state)
        assert d.torque_command_nm == 0.0
        assert d.nmt_state == "PRE-OPERATIONAL"
    if kind in NOT_DETECTED:
        assert not row.detected, row
        return
    assert row.detected, row
    assert row.condition == KINDS[kind].condition, row
    if row.reaction == "quick_stop":
        assert row.safe_cycles is not None and row.safe_cycles <= fault_matrix.SAFE_WITHIN_CYCLES, row
        assert row.exit_code == 1, row
        assert rec.status is not None and rec.status["status"] == "aborted"
        # the stop is an event of the recording, and its final status says the same
        assert rec.status["reason"].startswith(("SafetyStop: ", "ActionError: "))
        assert any(e["source"] == "supervisor" and e["what"] == rec.status["reason"] for e in rec.events)
    else:  # a warning, recorded; the trial goes on to its end
        assert row.exit_code == 0, row
        assert any(e["what"].startswith(f"warning ({row.condition})") for e in rec.events)


def test_the_drives_stop_at_their_configured_master_heartbeat_timeout(tmp_path: Path) -> None:
    """master-hang inside a real trial: from the last master heartbeat a drive heard to its
    heartbeat-consumer timeout (quick stop, EMCY 0x8130) is drives.master_heartbeat_timeout_ms,
    measured on the drives' own clock — not a multiple of it: at least the timeout, at most one
    master heartbeat period (the phase of the last one) plus one cycle more."""
    from hman_driver.config import load_config

    d = load_config().drives
    row, emu, _ = fault_matrix.run_fault("master-hang", workdir=tmp_path)
    inj = emu.faults
    assert inj.last_master_hb is not None and inj.consumer_trip is not None
    waited = inj.consumer_trip[0] - inj.last_master_hb[0]
    timeout = d.master_heartbeat_timeout_ms * 1e-3
    period = 1.0 / load_config().loop.rate_hz
    assert timeout <= waited <= timeout + d.master_heartbeat_ms * 1e-3 + period, waited
    assert row.detected and row.condition == "emcy" and row.safe_cycles == 0
