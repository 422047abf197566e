"""``hman run --dry-run``: everything but torque.

The frames the master puts on the bus are captured at the built-in emulator's inline bus and
judged against byte patterns written from the standards, not from the codecs under test:

* CiA 301 predefined connection set: RPDO1 = 0x200 + node, RPDO2 = 0x300 + node, SDO client →
  server = 0x600 + node; an expedited SDO download of 2 bytes is command byte 0x2B, index
  little-endian, sub-index, data little-endian.
* config/hman.yaml maps RPDO1 = 0x6071 target torque (INT16, ‰) and RPDO2 = 0x6040 controlword.
* CiA 402 controlword: bit 3 is "enable operation"; 0x000F is the enable-operation command.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from hman_driver.cia402 import DriveState, statusword_for
from realtime.cli import main
from realtime.supervisor import SafetyStop, Supervisor
from recognition.recording import load
from sim_backend import inline
from tests.test_realtime_supervisor import CFG, NODES, state

NODE_IDS = (1, 2)
RPDO_TORQUE = {0x200 + n for n in NODE_IDS}
RPDO_CONTROLWORD = {0x300 + n for n in NODE_IDS}
SDO_RX = {0x600 + n for n in NODE_IDS}
ENABLE_OPERATION_BIT = 0x0008


@pytest.fixture
def bus_frames(monkeypatch: pytest.MonkeyPatch) -> list[tuple[int, bytes]]:
    """Every frame the master sends on the built-in emulator's bus: (CAN id, data)."""
    sent: list[tuple[int, bytes]] = []
    original = inline.InlineBus.send

    def capture(self, msg, timeout=None):  # type: ignore[no-untyped-def]
        sent.append((msg.arbitration_id, bytes(msg.data)))
        return original(self, msg, timeout)

    monkeypatch.setattr(inline.InlineBus, "send", capture)
    return sent


def controlwords(frames: list[tuple[int, bytes]]) -> list[int]:
    """Controlwords by RPDO2 and by expedited SDO download to 0x6040:00."""
    out = [int.from_bytes(d[:2], "little") for cid, d in frames if cid in RPDO_CONTROLWORD]
    out += [
        int.from_bytes(d[4:6], "little")
        for cid, d in frames
        if cid in SDO_RX and d[:4] == b"\x2b\x40\x60\x00"
    ]
    return out


def torques(frames: list[tuple[int, bytes]]) -> list[bytes]:
    """Target torques by RPDO1 and by expedited SDO download to 0x6071:00 (raw bytes)."""
    out = [d[:2] for cid, d in frames if cid in RPDO_TORQUE]
    out += [d[4:6] for cid, d in frames if cid in SDO_RX and d[:4] == b"\x2b\x71\x60\x00"]
    return out


def test_dry_run_sends_no_enable_and_no_torque(
    bus_frames: list[tuple[int, bytes]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "dry.mcap"
    rc = main(["run", "--dry-run", "--dry-run-s", "0.3", "--pace", "flat-out", "--record", str(path)])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "trial completed" in out
    rpdo1 = [d for cid, d in bus_frames if cid in RPDO_TORQUE]
    assert len(rpdo1) >= 2 * 300  # the loop ran: one torque RPDO per drive per cycle
    assert set(torques(bus_frames)) == {b"\x00\x00"}
    enables = [cw for cw in controlwords(bus_frames) if cw & ENABLE_OPERATION_BIT]
    assert enables == []
    rec = load(path)
    assert rec.trial["dry_run"] == "true"
    assert rec.trial["actions"] == "hold"


def test_a_normal_run_does_send_the_enable_operation_controlword(
    bus_frames: list[tuple[int, bytes]], capsys: pytest.CaptureFixture[str]
) -> None:
    """The detector above can fail: set-up without --dry-run sends 0x000F to each drive."""
    rc = main(["run", "--object", "steel", "--actions", "tap", "--pace", "flat-out", "--no-record"])
    assert rc == 0, capsys.readouterr().out
    assert 0x000F in controlwords(bus_frames)
    assert any(t != b"\x00\x00" for t in torques(bus_frames))


def test_the_dry_run_supervisor_stops_on_an_enabled_or_faulted_drive() -> None:
    sup = Supervisor(CFG, NODES, drives_enabled=False)
    disabled = statusword_for(DriveState.SWITCH_ON_DISABLED)
    sup.check(state(statusword=(disabled, disabled)), [])  # what a dry run's drives report
    for bad in (DriveState.OPERATION_ENABLED, DriveState.FAULT):
        with pytest.raises(SafetyStop, match=f"node 2 is {bad.value} during a dry run"):
            sup.check(state(statusword=(disabled, statusword_for(bad))), [])
