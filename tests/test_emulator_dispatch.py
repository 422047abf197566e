"""The emulator's hot path: its dispatch table follows the drives' PDO and heartbeat-consumer
configuration, a poll at the same instant as the last one does only what became due since, and
the frames it sends are real ``can.Message`` objects. Frames written by hand from CiA 301 (SDO
expedited download 0x23/0x2B → response 0x60 on 0x580 + node, NMT 0x000, heartbeat 0x700 +
node); the ids and mapping are the emulated drive's EDS defaults (config/drive.eds)."""

from __future__ import annotations

import copy

import can
import pytest

from hman_driver.cia402 import DriveState
from hman_driver.config import load_config
from sim_backend import inline_emulator
from sim_backend.emulator import DataFrame


def _frame(can_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)


@pytest.fixture()
def emu():  # type: ignore[no-untyped-def]
    bus, emu = inline_emulator(load_config(), None)
    emu.sent = bus._rx  # what the emulator queued for the master (no filters: everything)
    yield emu
    bus.shutdown()


def _sdo_ok(emu, request: bytes) -> None:  # type: ignore[no-untyped-def]
    emu.sent.clear()
    emu.handle(_frame(0x601, request))
    replies = [bytes(m.data) for m in emu.sent if m.arbitration_id == 0x581]
    assert replies == [b"\x60" + request[1:4] + b"\0\0\0\0"]  # download response, not an abort


def test_an_rpdo_moved_by_sdo_is_routed_to_its_new_id_only(emu) -> None:  # type: ignore[no-untyped-def]
    drive, stats = emu.drives[0], emu.stats
    emu.handle(_frame(0x201, b"\x06\x00"))  # RPDO1 (controlword) of node 1: builds the table
    assert stats.unknown_id == 0
    _sdo_ok(emu, bytes.fromhex("23 00 14 01 01 02 00 80"))  # 0x1400:01 = 0x80000201: invalid first
    _sdo_ok(emu, bytes.fromhex("23 00 14 01 21 02 00 00"))  # then valid on 0x221
    emu.handle(_frame(0x201, b"\x06\x00"))
    assert stats.unknown_id == 1  # nobody takes the old id any more
    emu.handle(_frame(0x000, b"\x01\x01"))  # NMT start node 1: RPDOs are applied in OPERATIONAL
    emu.handle(_frame(0x221, b"\x06\x00"))
    assert (stats.unknown_id, drive.rpdo_received) == (1, 1)


def test_a_consumed_heartbeat_configured_by_sdo_is_taken(emu) -> None:  # type: ignore[no-untyped-def]
    stats = emu.stats
    emu.handle(_frame(0x705, b"\x05"))  # node 5's heartbeat: no drive watches it yet
    assert stats.unknown_id == 1
    _sdo_ok(emu, bytes.fromhex("23 16 10 01 64 00 05 00"))  # 0x1016:01 = node 5, 100 ms
    emu.handle(_frame(0x705, b"\x05"))
    assert stats.unknown_id == 1


def _heartbeats(emu) -> list[int]:  # type: ignore[no-untyped-def]
    out = [m.arbitration_id for m in emu.sent if 0x701 <= m.arbitration_id <= 0x77F]
    emu.sent.clear()
    return out


def test_a_second_poll_at_the_same_instant_does_only_what_became_due(emu) -> None:  # type: ignore[no-untyped-def]
    emu.sent.clear()
    _sdo_ok(emu, bytes.fromhex("2B 17 10 00 14 00 00 00"))  # node 1: 0x1017 = 20 ms, restarts it
    emu.sent.clear()
    emu.poll(100.0)
    assert _heartbeats(emu) == [0x701]  # due at its first poll (node 2's EDS has no heartbeat)
    emu.poll(100.0)
    assert _heartbeats(emu) == []
    _sdo_ok(emu, bytes.fromhex("2B 17 10 00 14 00 00 00"))  # a restarted producer sends at once
    emu.sent.clear()
    emu.poll(100.0)
    assert _heartbeats(emu) == [0x701]
    emu.inject_drive_fault(2)  # FAULT REACTION ACTIVE; FAULT at the next poll, even this instant
    emu.poll(100.0)
    assert emu.drives[1].state is DriveState.FAULT
    assert _heartbeats(emu) == []
    emu.poll(100.02)
    assert _heartbeats(emu) == [0x701]


def test_sent_frames_are_can_messages_with_the_masters_attributes() -> None:
    f = DataFrame(0x680, b"\x01\x02\x03")
    assert isinstance(f, can.Message)
    assert (f.arbitration_id, bytes(f.data), len(f.data), f.dlc) == (0x680, b"\x01\x02\x03", 3, 3)
    assert (f.is_extended_id, f.is_remote_frame, f.is_error_frame, f.is_fd, f.is_rx) == (False,) * 4 + (True,)
    assert f.channel is None
    assert bool(DataFrame(0x681, b""))  # python-can's Notifier drops a falsy frame
    c = copy.deepcopy(f)  # python-can's virtual bus copies, then sets channel on the copy
    c.channel = "vcan0"
    assert type(c) is can.Message and c.equals(f, timestamp_delta=None, check_channel=False)
