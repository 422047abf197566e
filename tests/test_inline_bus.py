"""The inline bus filters frames when the emulator queues them: the master must receive exactly
what python-can's own software filter would let through (frames written by hand)."""

from __future__ import annotations

import can

from hman_driver.transport import exact_filters
from sim_backend.inline import InlineBus


def _frames() -> list[can.Message]:
    return [
        can.Message(arbitration_id=0x181, data=b"\x01\x02", is_extended_id=False),  # TPDO1 node 1: wanted
        can.Message(arbitration_id=0x182, data=b"\x03", is_extended_id=False),  # not in the filters
        can.Message(arbitration_id=0x181, data=b"\x04", is_extended_id=True),  # 29-bit, same low bits
        can.Message(arbitration_id=0x1B5, data=bytes(8), is_extended_id=False),  # TPDO1 of node 0x35: wanted
        can.Message(arbitration_id=0x701, data=b"\x05", is_extended_id=False),  # heartbeat node 1: wanted
    ]


def _received(bus: InlineBus) -> list[tuple[int, bool, bytes]]:
    for m in _frames():
        bus.emulator_end.send(m)
    out = []
    while (m := bus.recv(0.0)) is not None:
        out.append((m.arbitration_id, m.is_extended_id, bytes(m.data)))
    return out


def test_exact_filters_pass_only_their_standard_ids_in_order() -> None:
    bus = InlineBus()
    bus.set_filters(exact_filters([0x181, 0x1B5, 0x701]))
    assert _received(bus) == [(0x181, False, b"\x01\x02"), (0x1B5, False, bytes(8)), (0x701, False, b"\x05")]


def test_other_filters_behave_as_python_can_software_filtering() -> None:
    # A mask filter (0x180..0x1FF, any id type) is not an exact list: python-can's own rule applies.
    bus = InlineBus()
    bus.set_filters([{"can_id": 0x180, "can_mask": 0x780}])
    assert _received(bus) == [
        (0x181, False, b"\x01\x02"),
        (0x182, False, b"\x03"),
        (0x181, True, b"\x04"),
        (0x1B5, False, bytes(8)),
    ]


def test_no_filters_pass_everything_and_new_filters_apply_to_queued_frames() -> None:
    bus = InlineBus()
    for m in _frames():
        bus.emulator_end.send(m)
    bus.set_filters(exact_filters([0x701]))  # set after the frames were queued
    assert bus.recv(0.0).arbitration_id == 0x701
    assert bus.recv(0.0) is None
    bus.set_filters(None)
    assert [(m[0], m[1]) for m in _received(bus)] == [
        (0x181, False),
        (0x182, False),
        (0x181, True),
        (0x1B5, False),
        (0x701, False),
    ]
