"""Random frames on every CAN id the master listens to (hypothesis): ``HMan.read()`` never raises,
and a frame that is malformed (wrong length for its id, remote, 29-bit) changes nothing and is
counted. Written against the public API (frames on the bus, ``sync``/``read``, ``stats``), not
the dispatch table behind it. The force sensor is set up (from replies written by hand from the
manual), so a well-formed gauge pair would change the state: a malformed one must not.

Lengths are from the standards, not from the code: a CiA 402 TPDO carries its mapped objects
(0x6064 INTEGER32 + 0x6077 INTEGER16 = 6 bytes; 0x6041 UNSIGNED16 = 2), a heartbeat 1 byte, EMCY
and SDO 8 bytes (CiA 301); the force sensor's replies have the lengths of the ATI 9610-05-1030
opcode table (../shared/docs/ati-netcanoem.md): gauges 8 + 6, matrix rows 8, serial 8, calibration
echo 1, counts per unit 8, unit codes 2, diagnostic ADC 2, set base and set rate 0, firmware 4.
"""

from __future__ import annotations

import itertools
import math
import struct
import time
from collections.abc import Iterator

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hman_driver.config import load_config
from hman_driver.robot import HMan
from hman_driver.transport import master_receive_ids

CFG = load_config()
NODES = [n.node_id for n in CFG.drives.nodes]
LISTENED = master_receive_ids(CFG)
# Expected payload lengths per id: the drives (CiA 301 / CiA 402, default mapping), then the sensor.
LENGTHS: dict[int, set[int]] = {}
for _n in NODES:
    LENGTHS |= {0x180 + _n: {6}, 0x280 + _n: {2}, 0x700 + _n: {1}, 0x080 + _n: {8}, 0x580 + _n: {8}}
SENSOR_IDS = [i for i in LISTENED if i not in LENGTHS]
# reply opcode → data length, from the manual's table (reset 0xC has no reply; 0xA, 0xB are unused)
SENSOR_REPLY_LENGTHS = {0x0: 8, 0x1: 6, 0x2: 8, 0x3: 8, 0x4: 8, 0x5: 8, 0x6: 1, 0x7: 8, 0x8: 2, 0x9: 2,
                        0xD: 0, 0xE: 0, 0xF: 4}
for _op, _n in SENSOR_REPLY_LENGTHS.items():
    LENGTHS.setdefault(CFG.force_sensor.base_id << 4 | _op, {_n})
OTHER_IDS = [0x000, 0x001, 0x07F, 0x100, 0x1FF, 0x600 + NODES[0], 0x7E5, 0x7FF]

_channels = itertools.count()


BASE = CFG.force_sensor.base_id


def sensor_frame(opcode: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=BASE << 4 | opcode, data=data, is_extended_id=False)


def sensor_setup_replies() -> list[can.Message]:
    """The board's answers to the master's set-up, in the order it asks (ATI 9610-05-1030, all
    big-endian): firmware 3.8 build 0 (0xF: major, minor, build u16), the slot echoed (0x6), the
    six matrix rows (0x2/0x3/0x4: two float32 each) of an identity matrix, 1000 counts per N and
    per N·m (0x7: two u32), units N and N·m (0x8: codes 2, 3), serial "FT-TEST1" (0x5)."""
    out = [sensor_frame(0xF, bytes([3, 8, 0, 0])), sensor_frame(0x6, bytes([CFG.force_sensor.calibration_slot]))]
    for row in range(6):
        coeffs = [1.0 if col == row else 0.0 for col in range(6)]
        for k, op in enumerate((0x2, 0x3, 0x4)):
            out.append(sensor_frame(op, struct.pack(">ff", coeffs[2 * k], coeffs[2 * k + 1])))
    out.append(sensor_frame(0x7, struct.pack(">II", 1000, 1000)))
    out.append(sensor_frame(0x8, bytes([2, 3])))
    out.append(sensor_frame(0x5, b"FT-TEST1"))
    return out


def gauges(sg: tuple[int, int, int, int, int, int], status: int = 0) -> list[can.Message]:
    """A read-gauges reply: opcode 0x0 = status, sg0, sg2, sg4; opcode 0x1 = sg1, sg3, sg5 (int16)."""
    return [
        sensor_frame(0x0, struct.pack(">Hhhh", status, sg[0], sg[2], sg[4])),
        sensor_frame(0x1, struct.pack(">hhh", sg[1], sg[3], sg[5])),
    ]


@pytest.fixture(scope="module")
def robot() -> Iterator[tuple[HMan, can.BusABC]]:
    """The master on a virtual bus and a bus to send frames from. The drives are not set up
    (nothing answers), the force sensor is: its set-up replies are queued before it asks
    (the virtual bus delivers on send), so the master has a calibration and a well-formed
    gauge pair becomes a wrench (``test_a_well_formed_gauge_pair_does_act``)."""
    channel = f"bad-frames-{next(_channels)}"
    bus = can.Bus(interface="virtual", channel=channel)
    sender = can.Bus(interface="virtual", channel=channel)
    r = HMan(CFG, bus=bus)
    try:
        for f in sensor_setup_replies():
            sender.send(f)
        r.setup_force_sensor()
        assert r.netft.calibration is not None
        while bus.recv(timeout=0) is not None:  # nothing left over for the first test
            pass
        yield r, sender
    finally:
        sender.shutdown()
        bus.shutdown()


def wrong_length(can_id: int) -> st.SearchStrategy[int]:
    good = LENGTHS.get(can_id, set())
    return st.sampled_from([n for n in range(9) if n not in good])


@st.composite
def malformed(draw: st.DrawFn) -> can.Message:
    """A frame the master must not act on: a wrong length on a listened id, a remote or 29-bit
    frame of a listened id, or an id nobody uses."""
    kind = draw(st.sampled_from(["length", "remote", "extended", "other"]))
    can_id = draw(st.sampled_from(LISTENED if kind != "other" else OTHER_IDS))
    n = draw(wrong_length(can_id)) if kind == "length" else draw(st.integers(0, 8))
    return can.Message(
        arbitration_id=can_id,
        data=draw(st.binary(min_size=n, max_size=n)),
        is_remote_frame=kind == "remote",
        is_extended_id=kind == "extended",
        dlc=n,
    )


@st.composite
def anything(draw: st.DrawFn) -> can.Message:
    """Any frame: a listened or foreign id, any length (the right one too), any flags."""
    can_id = draw(st.sampled_from(LISTENED + OTHER_IDS))
    n = draw(st.integers(0, 8))
    return can.Message(
        arbitration_id=can_id,
        data=draw(st.binary(min_size=n, max_size=n)),
        is_remote_frame=draw(st.booleans()),
        is_extended_id=draw(st.booleans()),
        dlc=n,
    )


def cycle(r: HMan, sender: can.BusABC, frames: list[can.Message]):  # type: ignore[no-untyped-def]
    """One cycle with ``frames`` on the bus; the virtual bus delivers on send, so a deadline of
    now still reads every one of them (read() drains the queue without waiting)."""
    r.sync()
    for f in frames:
        sender.send(f)
    return r.read(time.perf_counter())


def observable(state) -> tuple:  # type: ignore[no-untyped-def]
    """What a frame could change: positions, torques, statuswords, force, freshness."""
    return (state.q, state.torque, state.statusword, state.wrench, state.force_normal, state.drives_fresh)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frames=st.lists(malformed(), min_size=1, max_size=12))
def test_malformed_frames_change_nothing_and_are_counted(
    robot: tuple[HMan, can.BusABC], frames: list[can.Message]
) -> None:
    r, sender = robot
    before = observable(cycle(r, sender, []))
    events = len(r.events)
    bad0, unknown0, rx0 = sum(r.stats.bad_length.values()), r.stats.unknown_id, r.stats.frames_rx
    after = cycle(r, sender, frames)
    assert observable(after) == before
    assert len(r.events) == events  # no EMCY, no fault from a frame that is not one
    flagged = [f for f in frames if f.is_remote_frame or f.is_extended_id or f.arbitration_id in OTHER_IDS]
    sdo = {0x580 + n for n in NODES}
    # An SDO answer outside the set-up is ignored whatever its length (no request to answer).
    counted = [f for f in frames if f in flagged or f.arbitration_id not in sdo]
    unknown = r.stats.unknown_id - unknown0
    bad = sum(r.stats.bad_length.values()) - bad0
    assert r.stats.frames_rx - rx0 == len(frames)
    assert unknown >= len(flagged)
    # every other frame (a listened id, 11-bit, not remote) is counted too, as a bad length: each
    # listened id has a handler (the ATI board's replies by opcode, whatever was asked)
    assert unknown + bad == len(counted)
    assert bad >= sum(
        1 for f in frames if f not in flagged and f.arbitration_id in LENGTHS.keys() - sdo
    )


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frames=st.lists(anything(), max_size=16))
def test_any_frames_never_raise(robot: tuple[HMan, can.BusABC], frames: list[can.Message]) -> None:
    r, sender = robot
    rx0 = r.stats.frames_rx
    state = cycle(r, sender, frames)
    assert r.stats.frames_rx - rx0 == len(frames)
    assert len(state.q) == 2


def test_a_well_formed_tpdo_does_act(robot: tuple[HMan, can.BusABC]) -> None:
    """The harness can see a change: position actual 0x6064 = 40000 increments (one revolution
    at the default 40 000 increments/rev) in TPDO1 of node 1 moves q1 by 2π."""
    r, sender = robot
    zero = can.Message(arbitration_id=0x180 + NODES[0], data=bytes(6), is_extended_id=False)
    turn = can.Message(
        arbitration_id=0x180 + NODES[0], data=bytes.fromhex("409c00000000"), is_extended_id=False
    )
    before = cycle(r, sender, [zero])
    after = cycle(r, sender, [turn])
    assert after.q[0] - before.q[0] == pytest.approx(2 * math.pi, abs=1e-9)


def test_a_well_formed_gauge_pair_does_act(robot: tuple[HMan, can.BusABC]) -> None:
    """The harness can see a change on the sensor's ids: with the identity matrix and 1000 counts
    per N of the set-up, sg2 = 5000 counts is Fz = 5 N, which is f⊥ (force_sensor.normal_axis +z)."""
    r, sender = robot
    st0 = cycle(r, sender, gauges((0, 0, 0, 0, 0, 0)))
    st1 = cycle(r, sender, gauges((0, 0, 5000, 0, 0, 0)))
    assert st0.force_fresh and st1.force_fresh
    assert st1.force_normal - st0.force_normal == pytest.approx(5.0, abs=1e-9)


@pytest.mark.parametrize("which", [0, 1])
@pytest.mark.parametrize("length", [0, 5, 7])
def test_a_gauge_pair_with_one_malformed_frame_changes_nothing(
    robot: tuple[HMan, can.BusABC], which: int, length: int
) -> None:
    """The same 5 N pair with one of its frames at a wrong length (opcode 0x0 must be 8 bytes,
    0x1 6): no sample, the force held, the frame counted as a bad length."""
    r, sender = robot
    before = cycle(r, sender, gauges((0, 0, 0, 0, 0, 0)))
    pair = gauges((0, 0, 5000, 0, 0, 0))
    pair[which] = sensor_frame(which, bytes(pair[which].data[:length]).ljust(length, b"\x00"))
    bad0 = sum(r.stats.bad_length.values())
    after = cycle(r, sender, pair)
    assert not after.force_fresh and after.wrench is None
    assert after.force_normal == before.force_normal
    assert sum(r.stats.bad_length.values()) == bad0 + 1
