"""HMan's cyclic decode and encode against frames written by hand from CiA 301/402 and the ATI
manual (docs: /work/shared/docs/ati-netcanoem.md), not frames the stack produced.

CiA 301 7.2.2: a PDO's mapped objects packed little-endian in mapping order. CiA 402: 0x6064
position actual (INTEGER32, increments), 0x6077 torque actual and 0x6071 target torque
(INTEGER16, ‰ of the rated torque), 0x6041 statusword (UNSIGNED16). ATI NETCANOEM: identifiers
``base << 4 | opcode``, big-endian data; the gauge read's replies are opcode 0 = status, sg0, sg2,
sg4 and opcode 1 = sg1, sg3, sg5 (INT16 each)."""

from __future__ import annotations

import collections
import math

import can
import pytest

from hman_driver.codecs.netft import Calibration
from hman_driver.config import load_config
from hman_driver.robot import Command, HMan

INC = 40000  # config/hman.yaml: encoder_increments_per_rev
RATED = 0.2  # config/hman.yaml: rated_torque_nm (N·m at 1000 ‰)


class Stub(can.BusABC):
    """A bus that records what is sent and hands back the frames queued by the test."""

    def __init__(self) -> None:
        self.sent: list[tuple[int, bytes]] = []
        self.rx: collections.deque[can.Message] = collections.deque()
        super().__init__(channel="stub")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append((msg.arbitration_id, bytes(msg.data)))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.rx.popleft() if self.rx else None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


def _robot(cfg=None) -> tuple[HMan, Stub]:  # type: ignore[no-untyped-def]
    bus = Stub()
    robot = HMan(cfg or load_config(), bus)
    robot._rated = [RATED, RATED]  # what setup() reads from the drives (rated_torque_nm here)
    # sensor at base 0x68; a diagonal calibration: 1 count = 1 N / 1 N·m (counts per unit 1)
    robot.netft.calibration = Calibration([[1.0 if i == j else 0.0 for j in range(6)] for i in range(6)], 1, 1)
    robot._cyclic = True
    return robot, bus


def _frame(cid: int, hex_data: str) -> can.Message:
    return can.Message(arbitration_id=cid, data=bytes.fromhex(hex_data), is_extended_id=False)


def _cycle(robot: HMan, bus: Stub, frames: list[can.Message]):  # type: ignore[no-untyped-def]
    robot.sync()
    bus.rx.extend(frames)
    return robot.read(0.0)


def test_tpdos_and_gauges_from_hand_written_frames() -> None:
    robot, bus = _robot()
    st = _cycle(
        robot,
        bus,
        [
            _frame(0x181, "10 27 00 00  06 ff"),  # node 1: position 10000 (0x2710), torque -250 ‰ (0xFF06)
            _frame(0x182, "f0 d8 ff ff  f4 01"),  # node 2: position -10000, torque +500 ‰
            _frame(0x281, "37 06"),  # node 1 statusword 0x0637 (event TPDO2)
            _frame(0x680, "0000 0064 ff38 0003"),  # status 0, sg0 = 100, sg2 = -200, sg4 = 3
            _frame(0x681, "000a 0001 fffe"),  # sg1 = 10, sg3 = 1, sg5 = -2
        ],
    )
    assert st.drives_fresh and st.force_fresh
    assert st.q == (10000 * 2 * math.pi / INC, -10000 * 2 * math.pi / INC)  # a quarter turn each way
    assert st.torque == (-250 * RATED / 1000, 500 * RATED / 1000)
    assert st.statusword == (0x0637, 0)
    w = st.wrench
    assert w is not None and (w.fx, w.fy, w.fz, w.tx, w.ty, w.tz) == (100.0, 10.0, -200.0, 1.0, 3.0, -2.0)
    # normal_axis +z, tangential_axis +x (config/hman.yaml)
    assert (st.force_normal, st.force_tangential) == (-200.0, 100.0)
    # r = 0.015 m, ⊥ = +x = (r/2)(q1 + q2) = 0, ∥ = +y = (r/2)(q1 − q2) = r·π/2
    assert st.x_normal == 0.0 and st.x_tangential == pytest.approx(0.015 * math.pi / 2, rel=1e-12)


def test_gauge_second_half_without_its_first_is_no_sample() -> None:
    robot, bus = _robot()
    st = _cycle(robot, bus, [_frame(0x181, "00000000 0000"), _frame(0x182, "00000000 0000"), _frame(0x681, "000a 0001 fffe")])
    assert st.drives_fresh and not st.force_fresh and st.wrench is None


def test_an_object_in_two_tpdos_takes_the_latest_frame() -> None:
    """TPDO2 carrying the statusword and the position again (its objects are not next to each
    other in the master's slots): each value still lands where it belongs."""
    pdos = [
        {"direction": "rx", "number": 1, "transmission": "sync", "objects": [0x6071]},
        {"direction": "rx", "number": 2, "transmission": "event", "objects": [0x6040]},
        {"direction": "tx", "number": 1, "transmission": "sync", "objects": [0x6064, 0x6077]},
        {"direction": "tx", "number": 2, "transmission": "event", "objects": [0x6041, 0x6064]},
    ]
    robot, bus = _robot(load_config(overrides={"drives": {"pdos": pdos}}))
    st = _cycle(
        robot,
        bus,
        [
            _frame(0x181, "10 27 00 00  00 00"),  # position 10000
            _frame(0x182, "00 00 00 00  00 00"),
            _frame(0x281, "27 06  20 4e 00 00"),  # statusword 0x0627, position 20000
            _frame(0x680, "0000 0000 0000 0000"),
            _frame(0x681, "0000 0000 0000"),
        ],
    )
    assert st.statusword == (0x0627, 0)
    assert st.q[0] == 20000 * 2 * math.pi / INC
    assert st.torque == (0.0, 0.0)


def test_rpdos_carry_the_command_as_per_mille() -> None:
    robot, bus = _robot()
    robot.sync()
    bus.sent.clear()
    # 10 N along ⊥ = +x: τ1 = τ2 = (r/2)·10 = 0.075 N·m = 375 ‰ of 0.2 N·m = 0x0177
    applied = robot.write(Command(10.0, 0.0))
    assert bus.sent == [(0x201, bytes.fromhex("77 01")), (0x202, bytes.fromhex("77 01"))]
    assert applied.u_normal == pytest.approx(10.0, rel=1e-12) and applied.u_tangential == 0.0
    # beyond drives.max_torque_permille (3000 ‰ = 0x0BB8): clipped, and the applied force says so
    applied = robot.write(Command(-1000.0, 0.0))
    assert bus.sent[-2:] == [(0x201, bytes.fromhex("48 f4")), (0x202, bytes.fromhex("48 f4"))]  # -3000
    assert applied.u_normal == pytest.approx(-3000 * RATED / 1000 / 0.0075, rel=1e-12)


def test_the_frame_hook_sees_every_frame_each_way() -> None:
    robot, bus = _robot()
    seen: list[tuple[int, bytes, bool]] = []
    robot.frame_hook = lambda t, cid, data, rx: seen.append((cid, bytes(data), rx))
    _cycle(robot, bus, [_frame(0x181, "10 27 00 00  06 ff")])
    robot.write(Command())
    assert seen == [
        (0x080, b"", False),
        (0x680, b"", False),
        (0x181, bytes.fromhex("10 27 00 00 06 ff"), True),
        (0x201, b"\x00\x00", False),
        (0x202, b"\x00\x00", False),
    ]
