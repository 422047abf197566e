"""Masters in this process against ``hman sim`` (free space) in another, over vcan0.

* canopen's own ``BaseNode402`` (a CANopen master no one here wrote): NMT, SDO, the PDO set
  read back by SDO, the CiA 402 state machine to OPERATION ENABLED in cyclic synchronous torque.
* the stack's ``HMan``: its kernel filters admit exactly the ids it uses (a flood of foreign
  ids from another process never reaches Python, while an unfiltered socket sees it all), and
  error frames reach it and are counted.

One ``hman sim`` serves the whole module (its start-up is the expensive part under TCG); the
canopen test runs first and leaves the drive as it found it, and ``HMan.setup`` configures the
drives from scratch anyway. Waits are on frames, lines and events, with generous bounds.
"""

from __future__ import annotations

import secrets
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import canopen
import pytest
from vcan_harness import CHANNEL
from vcan_stack import (
    CAN_EFF_FLAG,
    CAN_ERR_FLAG,
    CAN_ERR_MASK,
    CAN_FRAME,
    CAN_RTR_FLAG,
    START_BOUND,
    STOP_BOUND,
    Child,
    kernel_error_mask,
    kernel_filters,
    raw_socket,
    sim_summary,
    start_sim,
    write_config,
)

pytestmark = pytest.mark.vcan

BOUND = 30.0  # one wait for the other process (SDO round trip, a state change, a frame)
CYCLE_BOUND = 10.0  # one lockstep cycle's frames
DEVICE_TYPE = 0x00020192  # CiA 402 servo drive
MODE_CST = 10


@dataclass
class Sim:
    child: Child
    config: Path
    workdir: Path


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Sim]:
    """``hman sim`` in free space for this module; stopped (SIGINT) and checked at the end."""
    work = tmp_path_factory.mktemp("master")
    cfg = write_config(work)
    child = start_sim(work, cfg, CHANNEL, None)
    try:
        yield Sim(child, cfg, work)
        assert child.stop() == 0, child.output()
        s = sim_summary(child)
        assert s["errors"] == 0, child.output()
    finally:
        child.kill()


# ------------------------------------------------------------------ canopen's BaseNode402
def _wait_nmt(node: canopen.BaseNode402, state: str) -> None:
    """Heartbeats until the node reports ``state`` (each wait is for the next heartbeat)."""
    deadline = time.monotonic() + BOUND
    while (got := node.nmt.wait_for_heartbeat(BOUND)) != state:
        assert time.monotonic() < deadline, f"node {node.id} heartbeat says {got}, awaited {state}"


def test_canopen_basenode402_enables_the_emulated_drive(sim: Sim) -> None:
    """NMT, SDO and the 402 state machine from canopen's BaseNode402, across processes."""
    from hman_driver.config import load_config, resolve

    cfg = load_config(sim.config)
    eds = str(resolve(sim.config, cfg.drives.eds_file))
    network = canopen.Network()
    network.connect(interface="socketcan", channel=CHANNEL)
    try:
        node = canopen.BaseNode402(1, eds)
        node.sdo.RESPONSE_TIMEOUT = BOUND / 3
        # canopen's waits are tuned for a real bus; the drive here is Python in another
        # process, 10-40x slower under TCG. Bounds, not deadlines: each loop ends on the event.
        node.TIMEOUT_SWITCH_OP_MODE = node.TIMEOUT_SWITCH_STATE_SINGLE = BOUND
        node.TIMEOUT_SWITCH_STATE_FINAL = node.TIMEOUT_CHECK_TPDO = BOUND
        network.add_node(node)

        # NMT: reset the node (application and communication objects to the EDS defaults),
        # the boot-up message, then heartbeats once 0x1017 is written.
        node.nmt.state = "RESET"
        node.nmt.wait_for_bootup(BOUND)
        assert node.sdo[0x1000].raw == DEVICE_TYPE
        assert node.sdo[0x1018][2].raw == 0x402  # product code from the EDS
        assert node.sdo[0x6502].raw & (1 << (MODE_CST - 1))  # CST among the supported modes
        node.sdo[0x1017].raw = 20  # heartbeat producer, ms
        _wait_nmt(node, "PRE-OPERATIONAL")

        # The PDO set, read back by SDO (node.tpdo.read() / node.rpdo.read()): the EDS defaults
        # after the reset.
        node.tpdo.read()
        node.rpdo.read()
        assert [v.index for v in node.tpdo[1]] == [0x6041]
        assert [v.index for v in node.tpdo[2]] == [0x6041, 0x6061]
        assert [v.index for v in node.rpdo[1]] == [0x6040]
        assert [v.index for v in node.rpdo[2]] == [0x6040, 0x6060]
        assert node.tpdo[1].enabled and node.tpdo[1].trans_type == 255
        assert node.tpdo[2].enabled and node.tpdo[2].trans_type == 255 and node.tpdo[2].event_timer == 0
        # canopen takes any TPDO it has received twice for periodic and then waits for the next
        # one when it reads a value from it (BaseNode402.op_mode reads 0x6061 from TPDO2). An
        # on-change TPDO without an event timer never comes again once the mode has settled,
        # on a real drive as here, so give TPDO2 an event timer (10 ms) with canopen's own PDO
        # writer, as an application would.
        node.tpdo[2].event_timer = 10
        node.tpdo[2].save()
        # What BaseNode402 does with it: reads the PDO set again (SDO) and keeps pointers to
        # the control/status words and the mode objects.
        node.setup_402_state_machine()
        assert node.tpdo[2].event_timer == 10
        assert 0x6040 in node.rpdo_pointers and 0x6060 in node.rpdo_pointers
        assert 0x6041 in node.tpdo_pointers and 0x6061 in node.tpdo_pointers

        node.nmt.state = "OPERATIONAL"
        _wait_nmt(node, "OPERATIONAL")
        # The emulated drive sends its TPDOs (event-driven ones too) at SYNC, in lockstep.
        enabled = threading.Event()

        def on_tpdo(pdo: Any) -> None:
            if pdo[0x6041].raw & 0x6F == 0x27:  # OPERATION ENABLED
                enabled.set()

        node.tpdo[1].add_callback(on_tpdo)
        network.sync.start(0.01)
        try:
            node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"  # by RPDO2 (0x6040 + 0x6060)
            assert node.op_mode == "CYCLIC SYNCHRONOUS TORQUE"  # from TPDO2 (0x6061)
            assert node.sdo[0x6061].raw == MODE_CST
            node.state = "OPERATION ENABLED"  # controlword by RPDO1
            assert node.state == "OPERATION ENABLED"
            assert node.sdo[0x6041].raw & 0x6F == 0x27
            assert enabled.wait(BOUND), "no TPDO1 with the statusword of OPERATION ENABLED"
            node.state = "SWITCH ON DISABLED"
            assert node.sdo[0x6041].raw & 0x4F == 0x40
        finally:
            network.sync.stop()
        node.nmt.state = "PRE-OPERATIONAL"
        _wait_nmt(node, "PRE-OPERATIONAL")
    finally:
        network.disconnect()


# ------------------------------------------------------------------ HMan: filters, error frames
@pytest.fixture(scope="module")
def robot(sim: Sim) -> Iterator[Any]:
    """The stack's HMan on socketcan vcan0, set up (drives enabled, sensor biased), cyclic."""
    from hman_driver.robot import HMan

    r = HMan(config_path=sim.config, interface="socketcan", channel=CHANNEL)
    try:
        r.setup()
        yield r
    finally:
        r.shutdown()


def resume(robot: Any) -> None:
    """Back to cycling after the robot sat idle (e.g. while a child process started): drop
    what queued up meanwhile (heartbeats, 100 frames/s, overflow a socket's default receive
    buffer within seconds, and then a cycle's own frames could be the ones dropped), then one
    complete cycle."""
    robot.begin_cyclic()  # drains the socket without handling the frames
    assert cycle(robot), _stats(robot)


def cycle(robot: Any) -> bool:
    """One lockstep cycle with zero force; True if every frame of it arrived."""
    from hman_driver.robot import Command

    robot.sync()
    st = robot.read(time.perf_counter() + CYCLE_BOUND)
    robot.write(Command())
    return bool(st.drives_fresh and st.force_fresh)


def _stats(robot: Any) -> str:
    s = robot.stats
    return (
        f"rx {s.frames_rx}, missed drive cycles {s.missed_drive_cycles}, missed force cycles "
        f"{s.missed_force_cycles}, bad lengths {dict(s.bad_length)}, events {robot.events[-3:]}"
    )


def test_hman_kernel_filters_are_exactly_the_ids_it_uses(robot: Any) -> None:
    """Read back from the kernel: CAN_RAW_FILTER on HMan's socket holds one exact 11-bit
    filter per id of transport.master_receive_ids (remote and 29-bit frames excluded), and CAN_RAW_ERR_FILTER asks for every
    error class (python-can sets it unless ignore_rx_error_frames=True)."""
    from hman_driver.transport import master_receive_ids

    want = master_receive_ids(robot.cfg)
    got = kernel_filters(robot.bus.socket)
    assert sorted(got) == sorted((i, 0x7FF | CAN_RTR_FLAG | CAN_EFF_FLAG) for i in want)
    assert kernel_error_mask(robot.bus.socket) == CAN_ERR_MASK


FLOOD_CHILD = r"""
import random, sys
import can
(channel, token, total, burst, seed, sync_id, timeout, std, low) = sys.argv[1:]
token, total, burst, seed = bytes.fromhex(token), int(total), int(burst), int(seed)
std = [int(x, 16) for x in std.split(",")]
low = [int(x, 16) for x in low.split(",")]
rng = random.Random(seed)
sync = [{"can_id": int(sync_id, 16), "can_mask": 0x7FF, "extended": False}]
with can.Bus(interface="socketcan", channel=channel, can_filters=sync) as bus:
    print("READY", flush=True)
    sent = remote = 0
    while sent < total:  # a burst after each SYNC: foreign frames amid every cycle's traffic
        if bus.recv(float(timeout)) is None:
            print("TIMEOUT", sent, flush=True)
            sys.exit(1)
        for _ in range(min(burst, total - sent)):
            if rng.random() < 0.5:  # a standard id no node of the stack uses
                arb, ext = rng.choice(std), False
            else:  # extended, with the low 11 bits of an id the stack does use
                arb, ext = (rng.randrange(1, 1 << 18) << 11) | rng.choice(low), True
            data = token + sent.to_bytes(2, "little") + rng.randbytes(rng.randrange(3))
            bus.send(can.Message(arbitration_id=arb, is_extended_id=ext, data=data))
            sent += 1
        # and a remote (RTR) frame with an id the stack does receive: no data, so untagged
        bus.send(can.Message(arbitration_id=rng.choice(low), is_extended_id=False, is_remote_frame=True,
                                dlc=rng.randrange(9)))
        remote += 1
    bus.send(can.Message(arbitration_id=std[0], is_extended_id=False, data=token + b"\xff\xff"))
    print("REMOTE", remote, flush=True)
    print("DONE", sent, flush=True)
"""


def _stack_ids(cfg: Any) -> set[int]:
    """Every 11-bit id either side of the stack uses (or a CANopen service could answer)."""
    from hman_driver.codecs.netft import sensor_ids

    nodes = {n.node_id for n in cfg.drives.nodes}
    ids = {i for i in range(0x800) if i & 0x7F in nodes}  # all COB-IDs of the nodes
    ids |= {0x000, cfg.can.sync_cob_id, 0x7E4, 0x7E5}  # NMT, SYNC, LSS
    ids |= set(sensor_ids(cfg.force_sensor.base_id))  # the ATI board's 16 ids
    return ids


class RawCounter(threading.Thread):
    """Counts our tagged frames on an unfiltered raw socket until the sentinel arrives."""

    def __init__(self, sock: Any, token: bytes) -> None:
        super().__init__(name="raw-counter", daemon=True)
        self.sock, self.token = sock, token
        self.indices: Counter[int] = Counter()
        self.remote: Counter[int] = Counter()  # remote frames by 11-bit id
        self.ids: set[tuple[int, bool]] = set()
        self.done = threading.Event()

    def run(self) -> None:
        import select

        while select.select([self.sock], [], [], BOUND)[0]:
            can_id, _dlc, data = CAN_FRAME.unpack(self.sock.recv(CAN_FRAME.size))
            if can_id & CAN_RTR_FLAG and not can_id & CAN_EFF_FLAG:
                self.remote[can_id & 0x7FF] += 1  # only the flood child sends remote frames
                continue
            if data[:4] != self.token or can_id & CAN_ERR_FLAG:
                continue
            index = int.from_bytes(data[4:6], "little")
            if index == 0xFFFF:
                self.done.set()
                return
            ext = bool(can_id & CAN_EFF_FLAG)
            self.indices[index] += 1
            self.ids.add((can_id & (0x1FFFFFFF if ext else 0x7FF), ext))


def test_foreign_ids_flood_never_reaches_hman(robot: Any, sim: Sim) -> None:
    """Thousands of frames with random foreign ids from another process, interleaved with
    the cycles, plus remote (RTR) frames with ids the stack receives: HMan's socket never
    delivers one (stats.unknown_id, which counts remote and 29-bit frames too, stays 0; every
    frame its frame_hook sees has a stack id) and its cycles stay complete, while an
    unfiltered raw socket counts every one of them."""
    from hman_driver.transport import master_receive_ids

    total, burst = 2000, 20
    token = secrets.token_bytes(4)
    stack = _stack_ids(robot.cfg)
    std = [i for i in range(0x800) if i not in stack]
    low = sorted(set(master_receive_ids(robot.cfg)) | {robot.cfg.can.sync_cob_id, 0x000})
    sock = raw_socket(CHANNEL)
    counter = RawCounter(sock, token)
    counter.start()
    seen: Counter[int] = Counter()
    robot.frame_hook = lambda ts, cid, data, rx: seen.update((cid,)) if rx else None
    before_unknown, before_bad = robot.stats.unknown_id, dict(robot.stats.bad_length)
    flood = Child(
        "flood",
        [sys.executable, "-c", FLOOD_CHILD, CHANNEL, token.hex(), str(total), str(burst), "5",
         f"{robot.cfg.can.sync_cob_id:x}", str(BOUND), ",".join(f"{i:x}" for i in std),
         ",".join(f"{i:x}" for i in low)],
        sim.workdir,
    )  # fmt: skip
    try:
        flood.wait_line(lambda s: s == "READY", START_BOUND, "READY")
        resume(robot)  # the first SYNC the child sees; its first burst follows it
        missed: list[tuple[int, str]] = []
        cycles = 0
        while not any(line.startswith("DONE") for line in flood.lines):
            if not cycle(robot):
                missed.append((cycles, _stats(robot)))
            cycles += 1
            flood.poll_output()
            if flood.eof and not any(line.startswith("DONE") for line in flood.lines):
                pytest.fail(f"flood child stopped early:\n{flood.output()}")
            assert cycles <= 10 * total // burst, f"flood child stuck:\n{flood.output()}"
        # The sentinel went out before DONE, so before the next SYNC: once these cycles are in,
        # anything of the flood that could reach HMan's socket would have been read.
        after = [cycle(robot) for _ in range(3)]
        assert flood.finish(STOP_BOUND) == 0, flood.output()
    finally:
        robot.frame_hook = None
        flood.kill()
    assert counter.done.wait(BOUND), (
        f"raw socket saw {sum(counter.indices.values())} of {total} and no sentinel"
    )
    counter.join(BOUND)
    sock.close()

    assert f"DONE {total}" in flood.lines
    assert sorted(counter.indices) == list(range(total)) and set(counter.indices.values()) == {1}
    assert any(ext for _, ext in counter.ids) and any(not ext for _, ext in counter.ids)
    remote = next(int(line.split()[1]) for line in flood.lines if line.startswith("REMOTE"))
    assert remote > 0 and sum(counter.remote.values()) == remote and set(counter.remote) <= set(low)
    assert robot.stats.unknown_id == before_unknown == 0
    assert dict(robot.stats.bad_length) == before_bad
    assert set(seen) <= set(master_receive_ids(robot.cfg)), sorted(map(hex, set(seen)))
    assert not missed and all(after), (
        f"{len(missed)} of {cycles} cycles incomplete during the flood: {missed}"
    )


def test_error_frame_on_the_bus_is_counted_by_hman(robot: Any) -> None:
    """An error frame written on vcan0 from a raw socket (CAN_ERR_FLAG | CAN_ERR_CRTL, RX
    warning) passes HMan's kernel filters (CAN_RAW_ERR_FILTER), is counted in
    stats.error_frames and logged as an event; only the one we sent."""
    token = secrets.token_bytes(4)
    sock = raw_socket(CHANNEL)
    try:
        before = robot.stats.error_frames
        events = len(robot.events)
        data = bytes([0, 0x04, 0, 0]) + token  # data[1] CAN_ERR_CRTL_RX_WARNING; our tag after
        resume(robot)
        sock.send(CAN_FRAME.pack(CAN_ERR_FLAG | 0x004, 8, data))
        # Sent before the next SYNC: it is read in the next cycle, ahead of that cycle's TPDOs.
        assert cycle(robot) and cycle(robot)
    finally:
        sock.close()
    assert robot.stats.error_frames == before + 1
    new = [e for e in robot.events[events:] if e[1] == "error_frame"]
    assert len(new) == 1 and token.hex() in new[0][2], robot.events[events:]
