"""HMan against the threaded emulator: shutdown sends zero torque and the SYNC that applies it
before it disables, and a drive leaving NMT OPERATIONAL stops the trial with a reason naming it. Frames are written by hand from
CiA 301 / 402 (SYNC 0x080 without data, RPDO1 0x200 + node, RPDO2 0x300 + node, NMT 0x000)."""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable

import can
import pytest
from test_integration_inprocess import cycle

from hman_driver.cia402 import DriveState
from hman_driver.config import load_config
from hman_driver.robot import Command, HMan
from realtime.supervisor import SafetyStop, Supervisor
from sim_backend import Emulator
from sim_backend.physics import SurfaceParams

CFG = load_config()


@pytest.fixture
def rig():  # type: ignore[no-untyped-def]
    channel = f"safe-{uuid.uuid4().hex[:8]}"
    emu_bus = can.Bus(interface="virtual", channel=channel)
    tap = can.Bus(interface="virtual", channel=channel)  # a third end: sees what the master sends
    emu = Emulator(emu_bus, CFG, SurfaceParams(0.004, 800.0, 5.0, 0.5, 0.5, "test"), seed=3).start()
    robot = HMan(CFG, interface="virtual", channel=channel)
    yield robot, emu, tap
    robot.shutdown()
    emu.stop()
    emu_bus.shutdown()
    tap.shutdown()


def drain(bus: can.BusABC) -> list[tuple[int, bytes]]:
    out = []
    while (m := bus.recv(timeout=0)) is not None:
        out.append((m.arbitration_id, bytes(m.data)))
    return out


def test_shutdown_sends_zero_torque_then_sync_then_quick_stop(rig) -> None:  # type: ignore[no-untyped-def]
    robot, emu, tap = rig
    robot.setup()
    for _ in range(20):
        cycle(robot, Command(1.0, 0.0))
    assert emu.drives[0].torque_command_nm != 0.0
    drain(tap)
    robot.shutdown()
    frames = [f for f in drain(tap) if f[0] in (0x080, 0x201, 0x202, 0x301, 0x302)]
    zero1 = frames.index((0x201, b"\x00\x00"))
    zero2 = frames.index((0x202, b"\x00\x00"))
    sync = frames.index((0x080, b""), max(zero1, zero2))
    quick_stop = frames.index((0x301, b"\x02\x00"))  # controlword 0x0002: quick stop
    assert zero1 < sync < quick_stop and zero2 < sync
    assert frames.index((0x301, b"\x00\x00")) > quick_stop  # then disable voltage


def test_drive_leaving_operational_stops_the_trial_naming_it(rig) -> None:  # type: ignore[no-untyped-def]
    robot = rig[0]
    robot.setup()
    sup = Supervisor(CFG.safety, robot.node_ids)
    deadline = time.monotonic() + 5.0  # bounds a broken run only; heartbeats come every 20 ms
    st = cycle(robot, timeout=0.01)
    while st.nmt_state != (5, 5) and time.monotonic() < deadline:  # both heartbeats seen
        sup.check(st, robot.lost_drives())
        st = cycle(robot, timeout=0.01)
    assert st.nmt_state == (5, 5)
    robot.bus.send(can.Message(arbitration_id=0x000, data=b"\x80\x02", is_extended_id=False))  # node 2 → pre-op
    deadline = time.monotonic() + 5.0
    with pytest.raises(SafetyStop) as stop:
        while time.monotonic() < deadline:  # its next heartbeat (every 20 ms) reports 0x7F
            sup.check(cycle(robot, timeout=0.01), robot.lost_drives())
    assert str(stop.value) == "node 2 left NMT OPERATIONAL: its heartbeat reports PRE-OPERATIONAL (0x7F)"


def test_each_drive_gets_its_own_torque_scaling() -> None:
    """Per-node explicit references 0.2 and 0.4 N·m at 1000 ‰: u⊥ = 1 N is τ = (r/2)(1, 1) =
    (0.0075, 0.0075) N·m (docs/conventions.md, r = 0.015 m), i.e. 37.5 → 38 ‰ and 18.75 → 19 ‰."""
    import dataclasses

    from hman_driver.config import DriveNodeConfig

    nodes = (
        DriveNodeConfig("motor1", 1, torque_reference="explicit", rated_torque_nm=0.2),
        DriveNodeConfig("motor2", 2, torque_reference="explicit", rated_torque_nm=0.4),
    )
    cfg = dataclasses.replace(CFG, drives=dataclasses.replace(CFG.drives, nodes=nodes))
    channel = f"scale-{uuid.uuid4().hex[:8]}"
    tap = can.Bus(interface="virtual", channel=channel)
    robot = HMan(cfg, interface="virtual", channel=channel)
    try:
        applied = robot.write(Command(1.0, 0.0))
        frames = dict(drain(tap))
        assert frames[0x201] == (38).to_bytes(2, "little") and frames[0x202] == (19).to_bytes(2, "little")
        # what the drives apply after quantisation, back in the finger frame: 38 ‰ of 0.2 and
        # 19 ‰ of 0.4 are 7.6 and 7.6 mN·m, i.e. u⊥ = 2·0.0076/0.015 = 1.01333 N, u∥ = 0
        assert applied.u_normal == pytest.approx(1.013333, abs=1e-5) and applied.u_tangential == pytest.approx(0.0)
    finally:
        robot.shutdown()
        tap.shutdown()


def pressing(robot: HMan, tap: can.BusABC) -> Callable[[int, int], None]:
    """Set up, press for 5 cycles, forget what the tap saw so far; the real send_controlword
    (for a test to wrap)."""
    robot.setup()
    for _ in range(5):
        cycle(robot, Command(1.0, 0.0))
    drain(tap)
    return robot.send_controlword


def test_ctrl_c_during_shutdown_does_not_skip_the_remaining_steps(rig, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A KeyboardInterrupt raised inside one shutdown step (a Ctrl-C arriving then) is held until
    every later step ran: the other drive is still quick-stopped and both get NMT pre-operational
    (CiA 301: 0x000, data 80 nn); then the interrupt goes on to the caller."""
    robot, _emu, tap = rig
    real = pressing(robot, tap)
    calls: list[int] = []

    def interrupted_once(d: int, word: int) -> None:
        calls.append(d)
        if len(calls) == 1:
            raise KeyboardInterrupt
        real(d, word)

    monkeypatch.setattr(robot, "send_controlword", interrupted_once)
    with pytest.raises(KeyboardInterrupt):
        robot.shutdown()
    frames = drain(tap)
    assert (0x302, b"\x02\x00") in frames  # node 2's quick stop, after node 1's was interrupted
    assert (0x000, b"\x80\x01") in frames and (0x000, b"\x80\x02") in frames


def test_ctrl_c_while_shutdown_looks_for_live_drives_does_not_skip_the_sdo_check(rig, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A KeyboardInterrupt while shutdown() reads the queued heartbeats to find the drives that
    still answer (``_alive_drives``) is held too: every drive still gets the SDO check (here it
    finds node 2 still OPERATION ENABLED, its PDO quick stop lost) and both get NMT
    pre-operational (0x000, data 80 nn); then the interrupt goes on to the caller. On the old
    code the interrupt left the shutdown there: no SDO, no NMT."""
    robot, emu, tap = rig
    real = pressing(robot, tap)

    def node2_pdo_lost(d: int, word: int) -> None:  # node 2 hears none of the PDO stop
        if d == 0:
            real(d, word)

    def interrupted() -> list[int]:
        raise KeyboardInterrupt

    monkeypatch.setattr(robot, "send_controlword", node2_pdo_lost)
    monkeypatch.setattr(robot, "_alive_drives", interrupted)
    with pytest.raises(KeyboardInterrupt):
        robot.shutdown()
    frames = drain(tap)
    # SDO download of 0x6040:00 = 0x0002 (quick stop) to node 2: 0x602, 2B 40 60 00 02 00 00 00
    assert (0x602, bytes.fromhex("2b40600002000000")) in frames
    assert (0x000, b"\x80\x01") in frames and (0x000, b"\x80\x02") in frames
    assert emu.drives[1].state is not DriveState.OPERATION_ENABLED


# The controlword in the synchronous torque RPDO (RPDO1 = 0x6071 + 0x6040) and no event RPDO for
# it: in the cyclic phase the old send_controlword fell back to SDO with the notifier stopped, so
# the shutdown's quick stop and disable voltage each waited out the SDO timeout.
CONTROLWORD_IN_SYNC_RPDO = """
drives:
  pdos:
    - {direction: rx, number: 1, transmission: sync, objects: [0x6071, 0x6040]}
    - {direction: tx, number: 1, transmission: sync, objects: [0x6064, 0x6077]}
    - {direction: tx, number: 2, transmission: event, objects: [0x6041]}
"""


def test_a_controlword_without_an_event_rpdo_is_refused_by_the_config(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from hman_driver.config import ConfigError

    overlay = tmp_path / "cw.yaml"
    overlay.write_text(CONTROLWORD_IN_SYNC_RPDO)
    with pytest.raises(ConfigError) as exc:
        load_config(overlays=[overlay])
    assert exc.value.key == "drives.pdos"
    assert "controlword 0x6040 mapped in an RPDO with transmission: event" in str(exc.value)


def test_a_controlword_without_an_event_rpdo_is_refused_before_set_up() -> None:
    """A config built in code (not through the loader) is refused when HMan is built, naming the key."""
    import dataclasses

    from hman_driver.config.schema import PdoConfig
    from hman_driver.drive_errors import DriveConfigError

    pdos = (
        PdoConfig("rx", 1, (0x6071, 0x6040), "sync"),
        PdoConfig("tx", 1, (0x6064, 0x6077), "sync"),
        PdoConfig("tx", 2, (0x6041,), "event"),
    )
    # without the SDO read-back of 0x6071 (13.5 bits per cycle): with it this mapping's 4-byte
    # RPDO1 is 803 bits per cycle, above loop.max_bus_load, refused by the budget first
    safety = dataclasses.replace(CFG.safety, torque_readback_cycles=0)
    cfg = dataclasses.replace(CFG, drives=dataclasses.replace(CFG.drives, pdos=pdos), safety=safety)
    bus = can.Bus(interface="virtual", channel=f"cw-{uuid.uuid4().hex[:8]}")
    try:
        with pytest.raises(DriveConfigError, match=r"drives.pdos: expected the controlword 0x6040"):
            HMan(cfg, bus=bus)
    finally:
        bus.shutdown()


def test_the_shutdown_waits_for_a_read_back_answer_still_on_its_way(rig, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A 0x6071 read-back (CiA 301 expedited upload) sent in the trial's last cycle may be answered
    after the shutdown's drain: canopen's SDO client would take that answer as the one to its own
    first request (SdoCommunicationError). The shutdown reads on until it came (found in review)."""
    robot = rig[0]
    robot.setup()
    answer = can.Message(arbitration_id=0x581, data=bytes.fromhex("4B 71 60 00 2A 00 00 00"), is_extended_id=False)
    waits: list[float | None] = []
    on_its_way = [answer]

    def late(timeout: float | None = None) -> can.Message | None:
        """The bus as the shutdown sees it: empty when drained, the answer once it waits."""
        waits.append(timeout)
        return on_its_way.pop() if timeout and on_its_way else None

    monkeypatch.setattr(robot.bus, "recv", late)
    robot.send_sdo(0, bytes.fromhex("40 71 60 00 00 00 00 00"))
    alive = robot._alive_drives()
    assert robot.sdo_answers[0] == bytes(answer.data)
    assert alive == [0, 1]
    assert any(t is not None and 0 < t <= CFG.drives.sdo_timeout_s for t in waits)
