"""The driver against the emulator in one process: set-up over CANopen, the cyclic path, sign
conventions end to end, and bad input on the bus."""

from __future__ import annotations

import time
import uuid

import can
import pytest

from hman_driver.cia402 import DriveState
from hman_driver.config import load_config
from hman_driver.robot import Command, HMan
from hman_driver.transport import exact_filters, master_receive_ids
from sim_backend import Emulator, inline_emulator
from sim_backend.physics import SurfaceParams

CFG = load_config()


ZERO = Command()


def cycle(robot: HMan, cmd: Command = ZERO, timeout: float = 0.5):  # type: ignore[no-untyped-def]
    robot.sync()
    st = robot.read(time.perf_counter() + timeout)
    robot.write(cmd)
    return st


@pytest.fixture
def threaded():  # type: ignore[no-untyped-def]
    """Emulator thread on python-can's virtual bus, master on its own bus instance."""
    channel = f"it-{uuid.uuid4().hex[:8]}"
    emu_bus = can.Bus(interface="virtual", channel=channel)
    surface = SurfaceParams(0.004, 800.0, 5.0, 0.5, 0.5, "test")
    emu = Emulator(emu_bus, CFG, surface, seed=3).start()
    robot = HMan(CFG, interface="virtual", channel=channel)
    yield robot, emu, channel
    robot.shutdown()
    emu.stop()
    emu_bus.shutdown()


def test_setup_enables_both_drives_and_cycles_complete(threaded) -> None:  # type: ignore[no-untyped-def]
    robot, emu, _ = threaded
    robot.setup()
    assert [d.state for d in emu.drives] == [DriveState.OPERATION_ENABLED] * 2
    sts = [cycle(robot) for _ in range(50)]
    assert all(s.drives_fresh and s.force_fresh for s in sts)
    assert robot.drive_states() == [DriveState.OPERATION_ENABLED] * 2
    assert robot.lost_drives() == []
    # biased at rest, out of contact: the force reads ~0 (the emulated gauges have an offset)
    assert abs(sts[-1].force_normal) < 0.1
    assert robot.netft.stats.gaps == 0


def test_normal_command_moves_finger_into_the_object_and_force_is_positive(threaded) -> None:  # type: ignore[no-untyped-def]
    """+u⊥ pushes along +⊥ (into the object); pressing gives f⊥ > 0 (docs/conventions.md)."""
    robot, emu, _ = threaded
    robot.setup()
    st = cycle(robot)
    for _ in range(400):
        st = cycle(robot, Command(2.0, 0.0))
    truth = emu.plant.state
    assert st.x_normal > 0.004  # reached the surface at x0 = 4 mm
    assert truth.in_contact and truth.f_normal > 1.0
    assert st.force_normal == pytest.approx(truth.f_normal, abs=0.1)
    assert st.x_normal == pytest.approx(truth.x_normal, abs=1e-5)
    assert abs(st.x_tangential) < 1e-3


def test_tangential_command_moves_along_plus_tangential(threaded) -> None:  # type: ignore[no-untyped-def]
    robot, emu, _ = threaded
    robot.setup()
    for _ in range(100):
        st = cycle(robot, Command(0.0, 1.0))
    assert st.x_tangential > 1e-3 and emu.plant.state.x_tangential > 1e-3
    assert abs(st.x_normal) < 5e-4


def test_applied_command_reports_quantisation() -> None:
    bus, _emu = inline_emulator(CFG)
    with HMan(CFG, bus=bus) as robot:
        robot.setup()
        robot.sync()
        robot.read(time.perf_counter() + 0.1)
        applied = robot.write(Command(1.23456, -0.5))
        step = CFG.drives.rated_torque_nm / 1000 / CFG.kinematics.pulley_radius_m
        assert applied.u_normal == pytest.approx(1.23456, abs=step)
        assert applied.u_tangential == pytest.approx(-0.5, abs=step)
        assert applied != Command(1.23456, -0.5)


def test_inline_and_threaded_emulators_give_the_same_frames() -> None:
    """Lockstep: the physics only advances on SYNC, so the transport does not change the data."""
    surface = SurfaceParams(0.002, 500.0, 3.0, 0.4, 0.4, "t")

    def run(robot: HMan) -> list[tuple[float, float, float]]:
        robot.setup()
        out = []
        for k in range(300):
            st = cycle(robot, Command(1.0 if k < 200 else -1.0, 0.3))
            out.append((st.x_normal, st.x_tangential, st.force_normal))
        return out

    bus, _ = inline_emulator(CFG, surface, seed=11)
    with HMan(CFG, bus=bus) as robot:
        a = run(robot)
    channel = f"eq-{uuid.uuid4().hex[:8]}"
    emu_bus = can.Bus(interface="virtual", channel=channel)
    with Emulator(emu_bus, CFG, surface, seed=11), HMan(CFG, interface="virtual", channel=channel) as robot:
        b = run(robot)
    emu_bus.shutdown()
    assert a == b


def test_foreign_ids_are_counted_and_wrong_lengths_reported(threaded) -> None:  # type: ignore[no-untyped-def]
    robot, emu, channel = threaded
    robot.setup()
    intruder = can.Bus(interface="virtual", channel=channel)
    try:
        # an id nobody uses, a known TPDO id with a short payload, a garbage force frame
        intruder.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
        intruder.send(can.Message(arbitration_id=0x181, data=b"\x01", is_extended_id=False))
        intruder.send(can.Message(arbitration_id=0x685, data=b"\x00" * 3, is_extended_id=False))
        for _ in range(20):
            st = cycle(robot)
    finally:
        intruder.shutdown()
    assert st.drives_fresh and st.force_fresh  # nothing crashed, the cycle goes on
    assert robot.stats.bad_length.get(0x181) == 1
    assert robot.stats.bad_length.get(0x685) == 1
    # the virtual bus has no kernel filter; the master's software filter drops 0x123
    assert robot.stats.unknown_id == 0
    assert emu.stats.unknown_id >= 1  # the emulator saw it and ignored it


def test_master_filters_are_exactly_the_ids_it_uses() -> None:
    ids = master_receive_ids(CFG)
    assert {0x181, 0x182, 0x281, 0x282, 0x581, 0x582, 0x701, 0x702, 0x081, 0x082, 0x685, 0x686} <= set(ids)
    assert 0x080 not in ids and 0x201 not in ids  # its own SYNC and RPDOs are not received
    assert all(f["can_mask"] == 0x7FF | 0x40000000 and not f["extended"] for f in exact_filters(ids))


def test_no_emulator_gives_a_timeout_naming_the_node() -> None:
    channel = f"none-{uuid.uuid4().hex[:8]}"
    cfg = load_config(overrides={"drives": {"sdo_timeout_s": 0.05}})
    with HMan(cfg, interface="virtual", channel=channel) as robot, pytest.raises(TimeoutError) as e:
        robot.setup()
    assert "node 1" in str(e.value) or "node 2" in str(e.value)


def test_drive_fault_reaches_the_master_as_emcy_and_state(threaded) -> None:  # type: ignore[no-untyped-def]
    robot, emu, _ = threaded
    robot.setup()
    cycle(robot)
    emu.inject_drive_fault(2, 0x2310)
    for _ in range(30):
        st = cycle(robot)
    assert any(kind == "emcy" and "2310" in text for _, kind, text in robot.events)
    assert robot.drive_states()[1] is DriveState.FAULT
    assert st.statusword[1] & 0x08


def test_shutdown_leaves_drives_without_torque(threaded) -> None:  # type: ignore[no-untyped-def]
    robot, emu, _ = threaded
    robot.setup()
    for _ in range(10):
        cycle(robot, Command(3.0, 0.0))
    robot.shutdown()
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and any(d.state is DriveState.OPERATION_ENABLED for d in emu.drives):
        emu.poll()  # let quick-stop reactions finish (the emulator thread also polls)
    assert all(d.state is not DriveState.OPERATION_ENABLED for d in emu.drives)
    assert all(d.torque_command_nm == 0.0 for d in emu.drives)
    robot.shutdown()  # idempotent


def test_remote_and_extended_frames_with_stack_ids_are_not_taken_for_ours(threaded) -> None:  # type: ignore[no-untyped-def]
    """A remote frame and 29-bit frames whose low 11 bits are a TPDO id or SYNC: the master
    does not decode them as a TPDO (its state stays the drive's), the emulator does not step
    on an extended 0x080."""
    robot, emu, channel = threaded
    robot.setup()
    before = cycle(robot)
    syncs, unknown_robot, unknown_emu = emu.stats.syncs, robot.stats.unknown_id, emu.stats.unknown_id
    intruder = can.Bus(interface="virtual", channel=channel)
    try:
        garbage = b"\x7f" * 8  # a huge position, were it decoded as TPDO1
        intruder.send(can.Message(arbitration_id=0x181, is_remote_frame=True, dlc=8, is_extended_id=False))
        intruder.send(can.Message(arbitration_id=0x181, data=garbage, is_extended_id=True))
        intruder.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=True))
        after = cycle(robot)
    finally:
        intruder.shutdown()
    assert after.drives_fresh and after.force_fresh
    assert abs(after.x_normal - before.x_normal) < 1e-3
    assert emu.stats.syncs == syncs + 1  # the master's SYNC only
    assert emu.stats.unknown_id >= unknown_emu + 2  # both 29-bit frames
    # python-can's software filter (virtual bus) drops 29-bit frames but passes remote ones
    assert robot.stats.unknown_id == unknown_robot + 1


def test_resume_supervision_handles_what_queued_while_idle(threaded) -> None:  # type: ignore[no-untyped-def]
    """Frames queued while nobody read the bus in the cyclic phase (a burst of heartbeats and
    one EMCY) are handled, not dropped, by resume_supervision: the EMCY is reported and the
    next cycle is complete."""
    robot, _emu, channel = threaded
    robot.setup()
    assert cycle(robot).drives_fresh
    intruder = can.Bus(interface="virtual", channel=channel)
    try:
        for _ in range(500):
            intruder.send(can.Message(arbitration_id=0x701, data=b"\x05", is_extended_id=False))
        intruder.send(
            can.Message(arbitration_id=0x081, data=bytes.fromhex("1023010000000000"), is_extended_id=False)
        )
    finally:
        intruder.shutdown()
    emcy_before = sum(1 for _, kind, _ in robot.events if kind == "emcy")
    handled = robot.resume_supervision()
    assert handled >= 501
    assert sum(1 for _, kind, _ in robot.events if kind == "emcy") == emcy_before + 1
    st = cycle(robot)
    assert st.drives_fresh and st.force_fresh


def test_setup_failing_part_way_leaves_no_drive_enabled(threaded) -> None:  # type: ignore[no-untyped-def]
    """Node 2 faults at switch-on while node 1 is already OPERATION ENABLED: set-up raises
    naming node 2, and shutdown (no cyclic phase yet) still stops and disables node 1 by SDO."""
    from hman_driver.drive import DriveFaultError

    robot, emu, _ = threaded
    d2 = emu.drives[1]
    original = d2._sdo_setters[0x6040]

    def faulting(cw: int) -> None:  # a power stage that trips at switch-on
        original(cw)
        if d2.state is DriveState.SWITCHED_ON:
            d2.inject_fault(0x3210)

    d2._sdo_setters[0x6040] = faulting
    with pytest.raises(DriveFaultError, match=r"node 2"):
        robot.setup()
    assert emu.drives[0].state is DriveState.OPERATION_ENABLED  # what shutdown must undo
    robot.shutdown()
    assert emu.drives[0].state is DriveState.SWITCH_ON_DISABLED
    assert d2.state in (DriveState.FAULT_REACTION_ACTIVE, DriveState.FAULT)  # power stage off


def _emcy_codes(listener: can.BusABC, nodes: set[int], code: int, bound_s: float) -> set[int]:
    """Nodes that sent EMCY ``code`` before ``bound_s`` passed (returns once all did)."""
    seen: set[int] = set()
    deadline = time.monotonic() + bound_s
    while seen != nodes and (left := deadline - time.monotonic()) > 0:
        msg = listener.recv(left)
        node = None if msg is None else msg.arbitration_id - 0x080
        if node in nodes and len(msg.data) == 8 and int.from_bytes(msg.data[:2], "little") == code:
            seen.add(node)
    return seen


def test_drives_stop_when_the_master_heartbeat_stops(threaded) -> None:  # type: ignore[no-untyped-def]
    """The master sends its heartbeat (0x700 + drives.master_node_id, drives.master_heartbeat_ms)
    and each drive consumes it (0x1016): when it stops, as when the master's process dies, both
    drives quick-stop (0x6007 = 3) and say so with EMCY 0x8130; a new master then enables
    them again."""
    robot, emu, channel = threaded
    d = CFG.drives
    listener = can.Bus(
        interface="virtual",
        channel=channel,
        can_filters=[{"can_id": 0x700 + d.master_node_id, "can_mask": 0x7FF}]
        + [{"can_id": 0x080 + n.node_id, "can_mask": 0x7FF} for n in d.nodes],
    )
    try:
        robot.setup()
        assert cycle(robot).drives_fresh
        assert all(dr.state is DriveState.OPERATION_ENABLED for dr in emu.drives)
        beats = []
        while len(beats) < 3:
            msg = listener.recv(2.0)
            assert msg is not None, f"no master heartbeat on 0x{0x700 + d.master_node_id:03X}"
            if msg.arbitration_id == 0x700 + d.master_node_id:
                beats.append(msg)
        assert all(bytes(m.data) == b"\x05" for m in beats)  # NMT OPERATIONAL
        bound = 20 * d.master_heartbeat_timeout_ms * 1e-3
        assert _emcy_codes(listener, {1, 2}, 0x8130, 0.0) == set()  # nothing tripped so far

        robot._master_hb.stop()  # the master "dies": no heartbeat, no frames at all
        assert _emcy_codes(listener, {1, 2}, 0x8130, bound) == {1, 2}
        for dr in emu.drives:
            assert dr.state in (DriveState.QUICK_STOP_ACTIVE, DriveState.SWITCH_ON_DISABLED)
            assert dr.torque_command_nm == 0.0
            assert dr.consumer_timeouts == 1
    finally:
        listener.shutdown()
    robot.shutdown()
    with HMan(CFG, interface="virtual", channel=channel) as again:
        again.setup()
        assert cycle(again).drives_fresh
        assert all(dr.state is DriveState.OPERATION_ENABLED for dr in emu.drives)


def test_inline_bus_sends_the_master_heartbeat_from_the_callers_thread() -> None:
    """On the built-in emulator's bus the master heartbeat is no thread: it goes out when the
    bus is polled, before the drives judge it, so an idle spell never trips them."""
    bus, emu = inline_emulator(CFG, None, seed=1)
    with HMan(CFG, bus=bus) as robot:
        robot.setup(bias=False, zero=False)
        assert len(bus._periodic) == 1 and bus._periodic[0].period == CFG.drives.master_heartbeat_ms * 1e-3
        for dr in emu.drives:  # a long idle spell, then the loop comes back
            dr._consumer.age(10.0)
        assert cycle(robot).drives_fresh
        assert all(dr.state is DriveState.OPERATION_ENABLED and dr.consumer_timeouts == 0 for dr in emu.drives)
    assert bus._periodic == []  # shutdown stopped it
    bus.shutdown()
