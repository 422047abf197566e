"""The force sensor's client, the emulated board and the set-up through the robot: replies
written by hand, the emulator answering hand-written requests, faults reaching the supervisor,
and the config refusing a base that collides with a CANopen COB-ID."""

from __future__ import annotations

import time
from collections.abc import Sequence

import can
import numpy as np
import pytest

from hman_driver.codecs import netft as ft
from hman_driver.config import ConfigError, load_config
from hman_driver.netft import NetFtClient, SensorSetupError
from hman_driver.robot import Command, HMan
from hman_driver.transport import master_receive_ids
from realtime.trial import Trial
from sim_backend import inline_emulator
from sim_backend.nodes.netft import EmulatedNetFt, emulated_calibration, emulated_compliance

CFG = load_config()
FS = CFG.force_sensor

# Replies written by hand (big-endian): firmware 3.7 build 1; echo of slot 0; each matrix row r
# has (r + 1) × 1e6 on its own gauge (float32 of 1e6 = 0x49742400, 2e6 = 0x49f42400,
# 3e6 = 0x4a371b00, 4e6 = 0x4a742400, 5e6 = 0x4a989680, 6e6 = 0x4ab71b00) and 0 elsewhere;
# counts 1e6 / 1e6; units N, N·m; serial "ABC12345".
_DIAG = ["49742400", "49f42400", "4a371b00", "4a742400", "4a989680", "4ab71b00"]
FW_37 = bytes.fromhex("03070001")


def _row_frames(r: int) -> dict[int, bytes]:
    cells = ["00000000"] * 6
    cells[r] = _DIAG[r]
    return {op: bytes.fromhex(cells[2 * k] + cells[2 * k + 1]) for k, op in enumerate(ft.MATRIX_ROW_OPCODES)}


class FakeBoard:
    """An ``exchange`` answering from hand-written replies; records the requests."""

    def __init__(self, firmware: bytes = FW_37, echo: int | None = None, silent: Sequence[int] = ()) -> None:
        self.firmware, self.echo, self.silent = firmware, echo, set(silent)
        self.requests: list[tuple[int, bytes]] = []

    def __call__(self, opcode: int, data: bytes, replies: Sequence[int]) -> dict[int, bytes]:
        self.requests.append((opcode, data))
        if opcode in self.silent:
            raise TimeoutError
        if opcode == ft.OP_SET_CALIBRATION:
            return {opcode: bytes([data[0] if self.echo is None else self.echo])}
        answers = {
            ft.OP_FIRMWARE: {ft.OP_FIRMWARE: self.firmware},
            ft.OP_COUNTS_PER_UNIT: {ft.OP_COUNTS_PER_UNIT: bytes.fromhex("000f4240000f4240")},
            ft.OP_UNIT_CODES: {ft.OP_UNIT_CODES: b"\x02\x03"},
            ft.OP_SERIAL: {ft.OP_SERIAL: b"ABC12345"},
        }
        if opcode == ft.OP_MATRIX_ROW:
            return _row_frames(data[0])
        return answers[opcode]


def test_setup_sequence_and_calibration_from_hand_written_replies() -> None:
    client = NetFtClient(FS)
    board = FakeBoard()
    info = client.setup(board)
    assert (info.serial, str(info.firmware), info.calibration_slot) == ("ABC12345", "3.7 build 1", 0)
    assert (info.counts_per_force, info.counts_per_torque, info.force_unit, info.torque_unit) == (
        1_000_000,
        1_000_000,
        "N",
        "N·m",
    )
    assert [op for op, _ in board.requests] == [0xF, 0x6, 0x2, 0x2, 0x2, 0x2, 0x2, 0x2, 0x7, 0x8, 0x5]
    assert [d for op, d in board.requests if op == 0x2] == [bytes([r]) for r in range(6)]
    assert board.requests[1] == (0x6, b"\x00")  # the configured slot
    assert client.calibration is not None
    np.testing.assert_array_equal(client.calibration.si, np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]))
    # one cycle: hand-written replies on 0x680 (status 0, sg0 = 10, sg2 = 30, sg4 = 50) and 0x681
    client.set_bias(np.array([1.0, 0, 0, 0, 0, 0]))
    client.begin()
    assert client.feed(0x680, bytes.fromhex("0000 000a 001e 0032")) is None
    w = client.feed(0x681, bytes.fromhex("0014 0028 003c"))  # sg1 = 20, sg3 = 40, sg5 = 60
    assert w is not None and client.fault == ""
    assert (w.fx, w.fy, w.fz, w.tx, w.ty, w.tz) == (9.0, 40.0, 90.0, 160.0, 250.0, 360.0)


def test_wrong_calibration_echo_is_a_clear_error() -> None:
    with pytest.raises(SensorSetupError, match=r"set active calibration 0 was echoed as 3.*calibration_slot"):
        NetFtClient(FS).setup(FakeBoard(echo=3))


def test_old_firmware_uses_the_manuals_counts_and_asks_no_unit_codes() -> None:
    board = FakeBoard(firmware=bytes.fromhex("03060000"))
    info = NetFtClient(FS).setup(board)
    assert (info.counts_per_force, info.counts_per_torque, info.units_from_sensor) == (
        1_000_000,
        1_000_000,
        False,
    )
    assert {op for op, _ in board.requests}.isdisjoint({0x7, 0x8})
    assert "assumed" in info.metadata()["force_sensor_units"]


def test_silent_sensor_names_the_step_and_the_ids() -> None:
    with pytest.raises(SensorSetupError, match=r"0x680-0x68F.*'read matrix row 0' \(opcode 0x2\)"):
        NetFtClient(FS).setup(FakeBoard(silent=[ft.OP_MATRIX_ROW]))


@pytest.mark.parametrize("bit", [1, 2, 3, 4, 5, 6, 7, 11, 12])
def test_each_critical_bit_is_a_fault(bit: int) -> None:
    client = NetFtClient(FS)
    client.setup(FakeBoard())
    client.begin()
    client.feed(0x680, (1 << bit | 0x8000).to_bytes(2, "big") + bytes(6))
    assert client.feed(0x681, bytes(6)) is not None
    assert ft.STATUS_BITS[bit][0] in client.fault


@pytest.mark.parametrize("raw", ["7fff", "8001", "8000"])  # +32767, -32767, -32768
def test_saturated_gauge_is_a_fault(raw: str) -> None:
    client = NetFtClient(FS)
    client.setup(FakeBoard())
    client.begin()
    client.feed(0x680, bytes.fromhex("0000 0000 0000 0000"))
    client.feed(0x681, bytes.fromhex(f"0000 {raw} 0000"))  # sg3
    assert "sg3 saturated" in client.fault
    client.begin()
    client.feed(0x680, bytes.fromhex("0001 0000 0000 0000"))  # watchdog reset only: not critical
    client.feed(0x681, bytes.fromhex("0000 7ffe 0000"))
    assert client.fault == ""


def test_second_gauge_frame_alone_is_no_sample_and_a_missed_reply_is_a_gap() -> None:
    client = NetFtClient(FS)
    client.setup(FakeBoard())
    client.begin()
    assert client.feed(0x681, bytes(6)) is None
    client.begin()
    assert client.stats.gaps == 1


# ------------------------------------------------------------------ the emulated board
class Wire:
    def __init__(self) -> None:
        self.frames: list[tuple[int, bytes]] = []

    def __call__(self, can_id: int, data: bytes) -> None:
        self.frames.append((can_id, bytes(data)))


def emulated(**kw) -> tuple[EmulatedNetFt, Wire]:  # type: ignore[no-untyped-def]
    wire = Wire()
    return EmulatedNetFt(FS, CFG.plant, np.random.default_rng(1), wire, **kw), wire


def test_emulated_board_answers_hand_written_requests() -> None:
    board, wire = emulated()
    board.on_frame(0xF, b"", 0.0, 0.0)  # read firmware: 0x68F, no data
    assert wire.frames == [(0x68F, bytes.fromhex("03080000"))]
    wire.frames.clear()
    board.on_frame(0x6, b"\x02", 0.0, 0.0)  # set calibration 2: echo on 0x686
    board.on_frame(0x5, b"", 0.0, 0.0)
    board.on_frame(0x7, b"", 0.0, 0.0)
    board.on_frame(0x8, b"", 0.0, 0.0)
    board.on_frame(0x9, b"\x02", 0.0, 0.0)
    assert [(i, len(d)) for i, d in wire.frames] == [
        (0x686, 1),
        (0x685, 8),
        (0x687, 8),
        (0x688, 2),
        (0x689, 2),
    ]
    assert wire.frames[0][1] == b"\x02" and wire.frames[1][1] == b"EMULATED"
    assert wire.frames[2][1] == bytes.fromhex("000f4240000f4240") and wire.frames[3][1] == b"\x02\x04"
    wire.frames.clear()
    board.on_frame(0x2, b"\x04", 0.0, 0.0)  # row Ty: three 8-byte frames on 0x682, 0x683, 0x684
    assert [(i, len(d)) for i, d in wire.frames] == [(0x682, 8), (0x683, 8), (0x684, 8)]
    wire.frames.clear()
    board.on_frame(0x0, b"", 0.0, 0.0)  # read gauges: 8 bytes on 0x680, 6 on 0x681
    assert [(i, len(d)) for i, d in wire.frames] == [(0x680, 8), (0x681, 6)]
    wire.frames.clear()
    board.on_frame(0xC, b"", 0.0, 0.0)  # reset: no reply, slot back to 0
    assert wire.frames == [] and board.slot == 0
    assert not board.on_frame(0x2, b"\x07", 0.0, 0.0) and board.bad_requests == 1  # no row 7
    assert not board.on_frame(0x0, b"\x00\x00", 0.0, 0.0) and board.bad_requests == 2  # neither
    assert board.on_frame(0x0, bytes(8), 0.0, 0.0) and board.on_frame(0x3, bytes(8), 0.0, 0.0)  # replies
    assert wire.frames == [] and board.bad_requests == 2


def test_old_emulated_firmware_has_no_counts_or_units() -> None:
    board, wire = emulated(firmware=ft.Firmware(3, 6, 0))
    board.on_frame(0x7, b"", 0.0, 0.0)
    board.on_frame(0x8, b"", 0.0, 0.0)
    assert wire.frames == []


def test_emulated_calibration_is_cross_coupled_and_well_conditioned() -> None:
    cal = emulated_calibration()
    r = np.abs(cal.matrix) / np.abs(cal.matrix).max(axis=1, keepdims=True)
    assert (r > 1e-3).all()  # no structural zero: every gauge couples into every axis a little
    assert ((r > 0.3).sum(axis=1) >= 2).all()  # every axis is read from several gauges
    assert ((r > 0.005).sum(axis=1) >= 4).all()  # and has cross-coupling beyond them
    # conditioning of the gauges → (N, N·m ×100) map: forces and torques of the same magnitude
    assert np.linalg.cond(cal.si * np.array([1, 1, 1, 100, 100, 100])[:, None]) < 10
    # full scale of an SI-25-0.25 stays inside the gauge range
    sg = emulated_compliance() @ np.array([25, 25, 35, 0.25, 0.25, 0.25]) / 2
    assert np.abs(sg).max() < ft.GAUGE_LIMIT


def test_emulated_noise_matches_the_plants_force_noise_and_overload_saturates() -> None:
    board, _ = emulated()
    bias = board.offset
    fz = np.array(
        [(board.calibration.si @ (np.array(board.gauges(0.0, 0.0)) - bias))[2] for _ in range(4000)]
    )
    # the plant's 0.02 N plus the int16 rounding (a fraction of 1e-3 N): within 10 %
    assert fz.std() == pytest.approx(CFG.plant.force_noise_std_n, rel=0.1)
    assert abs(fz.mean()) < 3 * CFG.plant.force_noise_std_n / np.sqrt(4000) + 1e-3
    sg = board.gauges(200.0, 0.0)  # 200 N on z, far beyond the range
    assert max(abs(g) for g in sg) == ft.GAUGE_LIMIT


def test_gauges_drawn_in_blocks_equal_the_per_sample_formula() -> None:
    """The board draws its noise in blocks and sums in plain Python; the reference here is the
    formula in numpy, one sample at a time from its own generator with the same seed:
    G·diag(σ)·z + f⊥ G[:, z] + f∥ G[:, x] + offset, rounded, clipped (FS: normal +z, tangential +x)."""
    board, _ = emulated()
    g = np.linalg.inv(emulated_calibration().si)
    sigma = np.array([CFG.plant.force_noise_std_n] * 3 + [CFG.plant.torque_noise_std_nm] * 3)
    offset = g @ np.array([*CFG.plant.sensor_bias_n, 0.0, 0.0, 0.0])
    rng = np.random.default_rng(1)
    forces = np.random.default_rng(2).uniform(-60.0, 60.0, (2500, 2))  # > 2 blocks, some saturate
    saturated = 0
    for fn, ftan in forces.tolist():
        sg = (g * sigma) @ rng.standard_normal(6)
        sg += fn * g[:, 2] + ftan * g[:, 0] + offset
        want = [min(ft.GAUGE_LIMIT, max(-ft.GAUGE_LIMIT, round(v))) for v in sg.tolist()]
        assert board.gauges(fn, ftan) == want
        saturated += ft.GAUGE_LIMIT in map(abs, want)
    assert saturated > 0  # the clipping was exercised


def test_a_new_offset_reaches_the_gauges() -> None:
    board, _ = emulated()
    before = board.gauges(0.0, 0.0)
    board.offset = board.offset + np.array([0, 0, 0, 1000.0, 0, 0])
    after = board.gauges(0.0, 0.0)
    assert 900 < after[3] - before[3] < 1100  # 1000 counts, plus two samples' noise


# ------------------------------------------------------------------ through the robot
@pytest.fixture
def robot_emu():  # type: ignore[no-untyped-def]
    bus, emu = inline_emulator(CFG)
    robot = HMan(CFG, bus=bus)
    yield robot, emu
    robot.shutdown()
    bus.shutdown()


def test_setup_against_the_emulator_reports_the_sensor(robot_emu) -> None:  # type: ignore[no-untyped-def]
    robot, _ = robot_emu
    robot.setup()
    info = robot.netft.info
    assert info is not None
    assert (info.serial, info.firmware, info.calibration_slot) == ("EMULATED", (3, 8, 0), 0)
    assert (info.force_unit, info.torque_unit, info.counts_per_force) == ("N", "N·mm", 1_000_000)
    robot.sync()
    st = robot.read(time.perf_counter() + 0.5)
    robot.write(Command())
    assert st.force_fresh and st.sensor_fault == "" and abs(st.force_normal) < 0.1  # biased at rest


def test_wrong_echo_stops_the_setup(robot_emu) -> None:  # type: ignore[no-untyped-def]
    robot, emu = robot_emu
    emu.netft.echo_override = 9
    with pytest.raises(SensorSetupError, match="echoed as 9"):
        robot.setup()


def _trial_with(robot: HMan, emu, at_cycle: int, inject) -> str:  # type: ignore[no-untyped-def]
    n = {"cycles": 0}

    def on_cycle(row: tuple[float, ...]) -> None:
        n["cycles"] += 1
        if n["cycles"] == at_cycle:
            inject(emu)

    robot.setup()
    result = Trial(robot, CFG, ["tap"], pace="flat-out", on_cycle=on_cycle).run()
    assert result.status == "aborted"
    return result.reason


@pytest.mark.parametrize("bit", [1, 2, 3, 4, 5, 6, 7, 11, 12])
def test_each_critical_status_bit_stops_a_trial(robot_emu, bit: int) -> None:  # type: ignore[no-untyped-def]
    robot, emu = robot_emu
    reason = _trial_with(robot, emu, 20, lambda e: e.raise_sensor_status(bit))
    name = ft.STATUS_BITS[bit][0]
    assert (
        reason
        == f"SafetyStop: force sensor fault: critical status {name} (status word 0x{1 << bit | 0x8000:04X})"
    )


def test_saturated_gauge_stops_a_trial(robot_emu) -> None:  # type: ignore[no-untyped-def]
    robot, emu = robot_emu

    def overload(e) -> None:  # type: ignore[no-untyped-def]
        e.netft.offset = e.netft.offset + np.array([0, 0, 0, 40000.0, 0, 0])  # sg3 beyond its range

    reason = _trial_with(robot, emu, 20, overload)
    assert reason.startswith("SafetyStop: force sensor fault: gauge sg3 saturated")


# ------------------------------------------------------------------ config
@pytest.mark.parametrize(
    ("base", "clash"),
    [
        (0x20, "0x201 (opcode 0x1) is also the RPDO1 of node 1"),
        (0x08, "0x080 (opcode 0x0) is also the SYNC"),
        (0x18, "0x181 (opcode 0x1) is also the TPDO1 of node 1"),
        (0x58, "0x581 (opcode 0x1) is also the SDO response of node 1"),
        (0x60, "0x601 (opcode 0x1) is also the SDO request to node 1"),
        (0x70, "0x701 (opcode 0x1) is also the heartbeat of node 1"),
        (0x77, "0x77F (opcode 0xF) is also the heartbeat of the master"),
        (0x00, "0x000 (opcode 0x0) is also the NMT"),
    ],
)
def test_colliding_base_is_refused_naming_both(base: int, clash: str) -> None:
    with pytest.raises(ConfigError) as e:
        load_config(overrides={"force_sensor": {"base_id": base}})
    assert e.value.key == "force_sensor.base_id" and e.value.value == base
    assert clash in str(e.value) and "e.g. 0x68" in str(e.value)


def test_default_base_is_free() -> None:
    assert CFG.force_sensor.base_id == 0x68
    assert load_config(overrides={"force_sensor": {"base_id": 0x69}}).force_sensor.base_id == 0x69


# ------------------------------------------------------------------ the dispatch table
def test_dispatch_table_and_kernel_filters_are_the_same_ids(robot_emu) -> None:  # type: ignore[no-untyped-def]
    robot, _ = robot_emu
    assert sorted(robot._dispatch) == master_receive_ids(CFG)
    # every reply opcode of the manual; 0xA, 0xB are unused and 0xC (reset) has no reply
    assert set(ft.sensor_ids(0x68)) - set(robot._dispatch) == {0x68A, 0x68B, 0x68C}


def test_malformed_sensor_frames_are_counted_not_fatal(robot_emu) -> None:  # type: ignore[no-untyped-def]
    robot, _ = robot_emu
    robot.setup()
    for cid, data in ((0x680, b"\x00\x01\x02"), (0x681, bytes(8)), (0x686, b""), (0x68F, bytes(2))):
        robot._handle(can.Message(arbitration_id=cid, data=data, is_extended_id=False), 0.0)
    assert robot.stats.bad_length == {0x680: 1, 0x681: 1, 0x686: 1, 0x68F: 1}
    robot.sync()  # and the next cycle is whole
    st = robot.read(time.perf_counter() + 0.5)
    assert st.force_fresh and st.drives_fresh
