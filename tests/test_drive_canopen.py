"""The emulated drives on a virtual CAN bus, against three masters: raw frames, canopen's own
``RemoteNode`` / ``BaseNode402`` (a master no one here wrote) and the stack's ``Cia402Drive``.

The emulator side is run as the emulator core will run it: one bus, one ``canopen.Network``
without a notifier, one thread dispatching frames (SYNC → ``on_sync``, RPDOs → ``handle_frame``,
the rest → ``network.notify``) and calling ``poll`` between frames. Tests wait on frames or
conditions with timeouts, never by sleeping.
"""

from __future__ import annotations

import re
import struct
import threading
import time
import uuid
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import can
import canopen
import pytest
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from hman_driver.cia402 import DriveState, decode_state
from hman_driver.codecs.scaling import rad_to_increments, torque_to_permille
from hman_driver.config import DriveNodeConfig, DrivesConfig, resolve
from hman_driver.drive import (
    Cia402Drive,
    DriveConfigError,
    DriveFaultError,
    DriveSdoError,
    DriveTimeoutError,
)
from hman_driver.emcy import decode_emcy
from hman_driver.heartbeat import HeartbeatMonitor
from sim_backend.nodes import EmulatedDrive

S = DriveState
EDS = str(resolve(None, DrivesConfig().eds_file))
TIMEOUT = 3.0  # generous: only reached when something is broken


# ------------------------------------------------------------------ harness
class FrameLog(can.Listener):
    """Every frame the master side receives, by CAN id, to wait on with a timeout."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._frames: dict[int, list[can.Message]] = defaultdict(list)

    def on_message_received(self, msg: can.Message) -> None:
        with self._cond:
            self._frames[msg.arbitration_id].append(msg)
            self._cond.notify_all()

    def wait_for(
        self, can_id: int, pred: Callable[[list[can.Message]], bool], timeout: float = TIMEOUT
    ) -> list[can.Message]:
        with self._cond:
            if not self._cond.wait_for(lambda: pred(self._frames[can_id]), timeout):
                got = [m.data.hex() for m in self._frames[can_id]]
                raise AssertionError(f"frames 0x{can_id:03X} never matched within {timeout} s: {got}")
            return list(self._frames[can_id])

    def wait(self, can_id: int, n: int = 1, timeout: float = TIMEOUT) -> list[can.Message]:
        return self.wait_for(can_id, lambda frames: len(frames) >= n, timeout)

    def take(self, can_id: int, timeout: float = TIMEOUT) -> can.Message:
        """The oldest frame with ``can_id``, removed from the log."""
        self.wait(can_id, 1, timeout)
        with self._cond:
            return self._frames[can_id].pop(0)

    def count(self, can_id: int) -> int:
        with self._cond:
            return len(self._frames[can_id])

    def clear(self) -> None:
        with self._cond:
            self._frames.clear()


class Master:
    """The master side: a bus and a canopen Network with its notifier running."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.log = FrameLog()
        self.network = canopen.Network(self.bus)
        self.network.listeners.append(self.log)
        self.network.NOTIFIER_CYCLE = 0.02  # its receive timeout: bounds how long close() takes
        self.network.connect()

    def sync(self) -> None:
        self.network.sync.transmit()

    def close(self) -> None:
        self.network.disconnect()


class Emulator:
    """The emulator core's job in miniature: one bus, a Network without notifier, one thread."""

    def __init__(
        self,
        channel: str,
        drives_cfg: DrivesConfig,
        nodes: tuple[DriveNodeConfig, ...] | None = None,
        period_s: float = 0.001,
    ) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.network = canopen.Network(self.bus)
        nodes = nodes if nodes is not None else drives_cfg.nodes
        self.drives = [EmulatedDrive(self.network, n, drives_cfg, EDS) for n in nodes]
        self.polled = list(self.drives)  # drives whose poll() runs (drop one to silence it)
        self.period_s = period_s
        self.t = 0.0
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"emulator-{channel}", daemon=True)

    def start(self) -> Emulator:
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                msg = self.bus.recv(timeout=0.002)
                if msg is not None and not msg.is_error_frame and not msg.is_remote_frame:
                    self._dispatch(msg.arbitration_id, msg.data, msg.timestamp)
                now = time.monotonic()
                for d in self.polled:
                    d.poll(now)
        except BaseException as exc:  # surfaced by stop()
            self.error = exc

    def _dispatch(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if can_id == self.drives[0].sync_cob_id:
            self.t += self.period_s
            for d in self.drives:
                d.on_sync(self.t)
            return
        handled = False
        for d in self.drives:
            handled |= d.handle_frame(can_id, data, timestamp)
        if not handled:
            self.network.notify(can_id, data, timestamp)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(TIMEOUT)
        self.bus.shutdown()
        if self.error is not None:
            raise self.error


@pytest.fixture
def channel(request: pytest.FixtureRequest) -> str:
    return f"{re.sub(r'[^A-Za-z0-9_]', '_', request.node.name)}-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def cfg() -> DrivesConfig:
    return DrivesConfig()


@pytest.fixture
def master(channel):
    m = Master(channel)  # before the emulator: it must hear the boot-up messages
    yield m
    m.close()


@pytest.fixture
def emu(channel, master, cfg):
    e = Emulator(channel, cfg).start()
    yield e
    e.stop()


def remote(master: Master, node_id: int = 1, timeout: float = 0.5) -> canopen.RemoteNode:
    node = canopen.RemoteNode(node_id, EDS)
    node.sdo.RESPONSE_TIMEOUT = timeout
    master.network.add_node(node)
    return node


def wait_state(client: Cia402Drive, state: DriveState, timeout: float = TIMEOUT) -> None:
    """Poll the drive by SDO (each read is a round trip, not a sleep) until it reports ``state``."""
    deadline = time.monotonic() + timeout
    while (now := client.state) is not state:
        assert time.monotonic() < deadline, f"{client} still {now.value}, expected {state.value}"


def aborts(code: int):
    return pytest.raises(SdoAbortedError, match=f"0x{code:08X}")


# ------------------------------------------------------------------ NMT, heartbeat, SDO
def test_bootup_on_start_and_on_reset(master, emu):
    master.log.wait(0x701)
    master.log.wait(0x702)
    assert master.log.take(0x701).data == b"\x00"
    node = remote(master)
    node.sdo[0x1A00][0].raw  # noqa: B018  (SDO works in PRE-OPERATIONAL)
    node.nmt.state = "RESET"
    assert master.log.take(0x701).data == b"\x00"
    node.nmt.state = "RESET COMMUNICATION"
    assert master.log.take(0x701).data == b"\x00"
    assert master.log.count(0x702) == 1  # the other drive was not addressed
    master.network.nmt.send_command(0x81)  # broadcast reset node
    master.log.wait(0x702, 2)


def test_reset_node_restores_defaults(master, emu):
    node = remote(master)
    node.sdo[0x6060].raw = 10
    node.sdo[0x1800][1].raw = 0x80000181
    assert emu.drives[0].mode_display == 10
    node.nmt.state = "RESET"
    master.log.wait(0x701, 2)
    assert node.sdo[0x6060].raw == 0 and node.sdo[0x6061].raw == 0
    assert node.sdo[0x1800][1].raw == 0x181  # EDS default again, valid
    assert decode_state(node.sdo[0x6041].raw) is S.SWITCH_ON_DISABLED
    node.sdo[0x6060].raw = 10
    node.sdo[0x6040].raw = 0x06
    node.sdo[0x1800][1].raw = 0x80000181
    node.nmt.state = "RESET COMMUNICATION"  # communication objects only
    master.log.wait(0x701, 3)
    assert node.sdo[0x1800][1].raw == 0x181
    assert node.sdo[0x6061].raw == 10
    assert decode_state(node.sdo[0x6041].raw) is S.READY_TO_SWITCH_ON


def test_heartbeat_follows_nmt_state(master, emu):
    node = remote(master, timeout=0.1)
    node.sdo[0x1017].raw = 10
    frames = master.log.wait(0x701, 3)  # boot-up, then heartbeats
    assert [f.data for f in frames[1:3]] == [b"\x7f", b"\x7f"]
    node.nmt.state = "OPERATIONAL"
    master.log.wait_for(0x701, lambda fs: fs[-1].data == b"\x05")
    node.nmt.state = "STOPPED"
    master.log.wait_for(0x701, lambda fs: fs[-1].data == b"\x04")
    with pytest.raises(SdoCommunicationError):
        node.sdo[0x1000].raw  # noqa: B018  (no SDO in STOPPED)
    node.nmt.state = "PRE-OPERATIONAL"
    master.log.wait_for(0x701, lambda fs: fs[-1].data == b"\x7f")
    assert node.sdo[0x1000].raw == 0x00020192
    node.sdo[0x1017].raw = 0  # producer off: the heartbeats stop (checked in the monitor test)


def test_sdo_reads_and_aborts(master, emu):
    node = remote(master)
    assert node.sdo[0x1000].raw == 0x00020192
    assert node.sdo[0x6502].raw & 0x200
    assert node.sdo[0x608F][1].raw == 40000 and node.sdo[0x608F][2].raw == 1
    assert node.sdo[0x6076].raw == 200 and node.sdo[0x6072].raw == 3000
    assert node.sdo[0x1018][2].raw == 0x402
    with aborts(0x06090030):
        node.sdo[0x6060].raw = 9  # cyclic synchronous velocity: not supported
    with aborts(0x06090030):
        node.sdo[0x6060].raw = 1
    node.sdo[0x6060].raw = 10
    assert node.sdo[0x6061].raw == 10
    with aborts(0x06010002):
        node.sdo[0x6041].raw = 0x27
    with aborts(0x06010002):
        node.sdo[0x1000].raw = 0
    with aborts(0x06020000):
        node.sdo.upload(0x2000, 0)
    with aborts(0x06090011):
        node.sdo.upload(0x6041, 1)  # a variable has no sub-index 1
    with aborts(0x06090011):
        node.sdo.upload(0x608F, 3)
    with aborts(0x06090032):
        node.sdo[0x6076].raw = 0
    with aborts(0x06090030):
        node.sdo[0x605A].raw = 9
    with aborts(0x06090030):
        node.sdo[0x6007].raw = 4  # abort connection: 0..3 (negative codes: manufacturer's)
    with aborts(0x06090030):
        node.sdo[0x1016][1].raw = (0x80 << 16) | 100  # the consumed node id must be 1..127
    node.sdo[0x1016][1].raw = (0x7F << 16) | 100
    assert node.sdo[0x1016][1].raw == 0x007F0064


# ------------------------------------------------------------------ PDO configuration rules
def test_pdo_mapping_rules(master, emu):
    node = remote(master)
    sdo = node.sdo
    rp1, rm1 = sdo[0x1400], sdo[0x1600]
    with aborts(0x06090030):
        rm1[0].raw = 0  # the mapping of a valid PDO is fixed
    with aborts(0x06090030):
        rm1[1].raw = 0x60710010
    with aborts(0x06090030):
        rp1[1].raw = 0x205  # nor may its CAN-ID change
    rp1[1].raw = 0x80000201  # invalidate
    with aborts(0x06090030):
        rm1[1].raw = 0x60710010  # entries only while the count is 0
    rm1[0].raw = 0
    with aborts(0x06040041):
        rm1[1].raw = 0x60410010  # statusword is read-only: not receivable
    with aborts(0x06040041):
        rm1[1].raw = 0x60760020  # rated torque is not mappable
    with aborts(0x06040041):
        rm1[1].raw = 0x60710008  # partial object
    with aborts(0x06040041):
        rm1[1].raw = 0x60710110  # wrong sub-index
    with aborts(0x06040041):
        rm1[1].raw = 0x20000010  # no such object
    with aborts(0x06090030):
        rp1[1].raw = 0x201  # valid with nothing mapped
    tm1 = sdo[0x1A00]
    sdo[0x1800][1].raw = 0x80000181
    tm1[0].raw = 0
    for sub in (1, 2, 3):
        tm1[sub].raw = 0x60640020
    with aborts(0x06040042):
        tm1[0].raw = 3  # 96 bits
    with aborts(0x06040041):
        tm1[0].raw = 4  # entry 4 is unset
    tm1[0].raw = 2
    with aborts(0x06090030):
        sdo[0x1800][1].raw = 0x701  # a heartbeat id
    with aborts(0x06090030):
        sdo[0x1800][1].raw = 0x581  # an SDO id
    with aborts(0x06090030):
        sdo[0x1800][1].raw = 0x20000181  # 29-bit id
    with aborts(0x06090030):
        sdo[0x1800][2].raw = 245  # reserved transmission type
    sdo[0x1800][3].raw = 50  # inhibit time: allowed while invalid
    sdo[0x1800][1].raw = 0x40000191  # valid, new CAN-ID, no RTR
    with aborts(0x06090030):
        sdo[0x1800][3].raw = 20  # ... but not while the TPDO exists
    sdo[0x1800][5].raw = 20  # the event timer may change any time
    assert emu.drives[0].tx_cob_ids[0] == 0x191


def test_remap_with_canopens_pdo_writer(master, emu):
    """canopen's PdoMap.save() (CiA 301 procedure) remaps the drive; the PDO comes out on SYNC."""
    node = remote(master)
    node.tpdo.read()
    node.rpdo.read()
    tp = node.tpdo[4]
    tp.clear()
    tp.add_variable(0x6064)
    tp.add_variable(0x606C)
    tp.trans_type = 1
    tp.cob_id = 0x481
    tp.enabled = True
    tp.save()
    assert node.sdo[0x1A03][0].raw == 2 and node.sdo[0x1803][1].raw == 0x481
    emu.drives[0].set_feedback(2.0, -1.5, 0.0)
    node.nmt.state = "OPERATIONAL"
    master.sync()
    frame = master.log.take(0x481)
    assert struct.unpack("<ii", frame.data) == (
        rad_to_increments(2.0, 40000),
        rad_to_increments(-1.5, 40000),
    )


# ------------------------------------------------------------------ PDO timing in simulated time
class Lockstep:
    """One drive driven by direct calls (no thread): configuration by local SDO, SYNC by on_sync."""

    def __init__(self, channel: str, cfg: DrivesConfig | None = None) -> None:
        self.rx = can.Bus(interface="virtual", channel=channel)
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.drive = EmulatedDrive(
            canopen.Network(self.bus), DriveNodeConfig("m1", 1), cfg or DrivesConfig(), EDS
        )
        self.sdo = self.drive.node.sdo
        self.t = 0.0

    def map_pdo(self, comm: int, objects: list[int], trans: int, inhibit: int = 0, event_ms: int = 0) -> None:
        """The CiA 301 sequence, through the drive's own object dictionary."""
        rec, mapping = self.sdo[comm], self.sdo[comm + 0x200]
        cob = rec[1].raw & 0x7FF
        rec[1].raw = cob | 0x80000000
        mapping[0].raw = 0
        for sub, index in enumerate(objects, 1):
            mapping[sub].raw = index << 16 | {0x6041: 16, 0x6064: 32, 0x6071: 16, 0x6040: 16}[index]
        mapping[0].raw = len(objects)
        rec[2].raw = trans
        rec[3].raw = inhibit
        rec[5].raw = event_ms
        rec[1].raw = cob

    def operational(self) -> None:
        self.drive.node.nmt.state = "OPERATIONAL"
        self.frames()  # drop boot-up

    def sync(self, period: float = 0.001) -> None:
        self.t += period
        self.drive.on_sync(self.t)

    def frames(self) -> list[can.Message]:
        out = []
        while (msg := self.rx.recv(timeout=0)) is not None:
            out.append(msg)
        return out

    def close(self) -> None:
        self.bus.shutdown()
        self.rx.shutdown()


@pytest.fixture
def lockstep(channel):
    ls = Lockstep(channel)
    yield ls
    ls.close()


def test_event_tpdo_inhibit_and_event_timer(lockstep):
    ls = lockstep
    ls.map_pdo(0x1800, [0x6041], 255, inhibit=100, event_ms=50)  # 10 ms inhibit, 50 ms timer
    for comm in (0x1801, 0x1802):
        ls.sdo[comm][1].raw = ls.sdo[comm][1].raw | 0x80000000
    ls.operational()
    sent: list[tuple[int, int]] = []
    for k in range(1, 301):  # 300 ms of 1 ms SYNCs
        if k == 51:
            ls.sdo[0x6040].raw = 0x06  # → READY TO SWITCH ON, between SYNC 50 and 51
        if k == 53:
            ls.sdo[0x6040].raw = 0x07  # → SWITCHED ON, inside the inhibit time
        ls.sync()
        sent += [(k, decode_state(struct.unpack("<H", m.data)[0])) for m in ls.frames()]
    assert sent == [
        (1, S.SWITCH_ON_DISABLED),  # first SYNC in OPERATIONAL
        (51, S.READY_TO_SWITCH_ON),  # change; event timer also due
        (61, S.SWITCHED_ON),  # change at 53, held back to 51 + 10 ms
        (111, S.SWITCHED_ON),  # event timer
        (161, S.SWITCHED_ON),
        (211, S.SWITCHED_ON),
        (261, S.SWITCHED_ON),
    ]


@pytest.mark.parametrize("period", [0.001, 0.0001, 0.01])
def test_event_timer_counts_simulated_not_wall_time(channel, period):
    ls = Lockstep(channel)
    try:
        ls.map_pdo(0x1800, [0x6041], 255, event_ms=50)
        for comm in (0x1801, 0x1802):
            ls.sdo[comm][1].raw = ls.sdo[comm][1].raw | 0x80000000
        ls.operational()
        n = 0
        for _ in range(round(1.0 / period)):  # one simulated second, however fast it runs
            ls.sync(period)
            n += len(ls.frames())
        assert n == 20  # at 0, 50, …, 950 ms
    finally:
        ls.close()


def test_sync_tpdo_every_nth_sync_and_acyclic(lockstep):
    ls = lockstep
    ls.map_pdo(0x1802, [0x6064], 3)  # every 3rd SYNC
    ls.map_pdo(0x1801, [0x6041], 0)  # acyclic synchronous: at SYNC, on change
    ls.sdo[0x1800][1].raw = ls.sdo[0x1800][1].raw | 0x80000000
    ls.operational()
    got: dict[int, list[int]] = defaultdict(list)
    for k in range(1, 31):
        if k == 10:
            ls.sdo[0x6040].raw = 0x06
        ls.sync()
        for m in ls.frames():
            got[m.arbitration_id].append(k)
    assert got[0x381] == list(range(3, 31, 3))
    assert got[0x281] == [1, 10]


def test_no_pdos_outside_operational(lockstep):
    ls = lockstep
    ls.frames()
    for _ in range(5):
        ls.sync()
    assert ls.frames() == []
    assert ls.drive.handle_frame(0x401, struct.pack("<Hh", 0x06, 100))  # ours, but not applied
    assert ls.drive.state is S.SWITCH_ON_DISABLED and ls.drive.rpdo_received == 0


# ------------------------------------------------------------------ RPDOs and the plant coupling
def enable_locally(drive: EmulatedDrive) -> None:
    sdo = drive.node.sdo
    sdo[0x6060].raw = 10
    for cw in (0x06, 0x07, 0x0F):
        sdo[0x6040].raw = cw
    assert drive.state is S.OPERATION_ENABLED


def test_sync_rpdo_applied_at_sync_and_torque_scaling(lockstep):
    ls, d = lockstep, lockstep.drive
    ls.operational()
    enable_locally(d)
    # EDS default RPDO3: controlword + target torque, synchronous, COB-ID 0x401
    assert d.handles(0x401) and not d.handles(0x201 + 0x600)
    assert d.handle_frame(0x401, struct.pack("<Hh", 0x0F, 1500))
    assert d.torque_command_nm == 0.0  # synchronous RPDO: actuated at the next SYNC
    ls.sync()
    assert d.torque_command_nm == pytest.approx(1500 * 0.2 / 1000)
    ls.sdo[0x6072].raw = 1000  # torque limit 100 %
    assert d.torque_command_nm == pytest.approx(0.2)
    d.handle_frame(0x401, struct.pack("<Hh", 0x0F, -5000))
    d.sync_actuate()
    assert d.torque_command_nm == pytest.approx(-0.2)
    ls.sdo[0x6060].raw = 0  # no mode: no torque
    assert d.torque_command_nm == 0.0
    ls.sdo[0x6060].raw = 10
    d.handle_frame(0x401, struct.pack("<Hh", 0x07, 100))  # disable operation
    ls.sync()
    assert d.state is S.SWITCHED_ON and d.torque_command_nm == 0.0


def test_set_feedback_quantises(lockstep):
    d = lockstep.drive
    d.set_feedback(1e-5, 0.25, 0.0123)
    assert lockstep.sdo[0x6064].raw == 0  # below one increment (2π/40000 rad)
    assert lockstep.sdo[0x606C].raw == rad_to_increments(0.25, 40000)
    assert lockstep.sdo[0x6077].raw == torque_to_permille(0.0123, 0.2) == 62
    d.set_feedback(-3 * 2 * 3.141592653589793, 0.0, -0.2)
    assert lockstep.sdo[0x6064].raw == -120000 and lockstep.sdo[0x6077].raw == -1000


def test_velocity_measured_before_a_tpdo_maps_it_goes_out_in_that_tpdo(lockstep):
    """0x606C is kept in rad/s while no TPDO maps it: mapping it later must send the velocity
    last measured, not a stale count."""
    ls, d = lockstep, lockstep.drive
    d.set_feedback(0.0, 0.25, 0.0)  # 0.25 rad/s x 40000 / 2π = 1591.5 increments/s
    assert ls.sdo[0x606C].raw == 1592
    rec, mapping = ls.sdo[0x1800], ls.sdo[0x1A00]
    cob = rec[1].raw & 0x7FF
    rec[1].raw = cob | 0x80000000
    mapping[0].raw = 0
    mapping[1].raw = 0x606C0020  # velocity actual, 32 bits
    mapping[0].raw = 1
    rec[2].raw = 1  # every SYNC
    rec[1].raw = cob
    for comm in (0x1801, 0x1802):
        ls.sdo[comm][1].raw = ls.sdo[comm][1].raw | 0x80000000
    ls.operational()
    ls.sync()  # on_sync without feedback: the TPDO packs what is stored
    (frame,) = ls.frames()
    assert frame.arbitration_id == cob and struct.unpack("<i", frame.data) == (1592,)


def test_wrong_length_rpdo_counted_not_applied(lockstep):
    ls, d = lockstep, lockstep.drive
    ls.operational()
    enable_locally(d)
    d.handle_frame(0x401, struct.pack("<Hh", 0x0F, 100))
    ls.sync()
    ls.frames()
    assert d.handle_frame(0x401, b"\x0f\x00\x10")  # 3 bytes for a 4-byte mapping
    assert d.handle_frame(0x401, b"\x0f\x00")  # still wrong: counted, no second EMCY
    emcys = [decode_emcy(1, m.data) for m in ls.frames() if m.arbitration_id == 0x81]
    assert [e.code for e in emcys] == [0x8210]
    assert emcys[0].register & 0x10  # communication error
    assert d.handle_frame(0x401, struct.pack("<Hh", 0x0F, 200) + b"\x00")  # too long
    emcys = [decode_emcy(1, m.data) for m in ls.frames() if m.arbitration_id == 0x81]
    assert [e.code for e in emcys] == []  # same run of errors
    ls.sync()
    assert d.rpdo_length_errors == 3 and d.torque_command_nm == pytest.approx(0.02)
    d.handle_frame(0x401, struct.pack("<Hh", 0x0F, 300))  # a good frame ends the run
    d.handle_frame(0x401, struct.pack("<Hh", 0x0F, 300) + b"\x00")
    emcys = [decode_emcy(1, m.data) for m in ls.frames() if m.arbitration_id == 0x81]
    assert [e.code for e in emcys] == [0x8220]


def test_rpdo_deadline_monitoring_in_simulated_time(lockstep):
    ls, d = lockstep, lockstep.drive
    ls.map_pdo(0x1400, [0x6071], 1, event_ms=5)
    ls.operational()

    def emcys() -> list[int]:
        return [decode_emcy(1, m.data).code for m in ls.frames() if m.arbitration_id == 0x81]

    for _ in range(20):
        ls.sync()  # never received: not monitored yet
    assert emcys() == []
    d.handle_frame(0x201, struct.pack("<h", 10))
    for _ in range(5):
        ls.sync()
    assert emcys() == []
    ls.sync()
    assert emcys() == [0x8250]
    ls.sync()
    assert emcys() == []  # once per silence


def test_unsupported_mode_in_rpdo_is_ignored(lockstep):
    ls, d = lockstep, lockstep.drive
    ls.operational()  # EDS default RPDO2: controlword + mode, event-driven, 0x301
    d.handle_frame(0x301, struct.pack("<Hb", 0x06, 10))
    assert d.mode_display == 10 and d.state is S.READY_TO_SWITCH_ON
    d.handle_frame(0x301, struct.pack("<Hb", 0x06, 9))
    assert d.mode_display == 10 and d.rpdo_rejected_values == 1


def test_fault_emcy_and_reset(lockstep):
    ls, d = lockstep, lockstep.drive
    ls.operational()
    enable_locally(d)
    d.inject_fault(0x2310, b"\x2a")
    assert d.state is S.FAULT_REACTION_ACTIVE and d.torque_command_nm == 0.0
    (frame,) = [m for m in ls.frames() if m.arbitration_id == 0x81]
    assert len(frame.data) == 8
    e = decode_emcy(1, frame.data)
    assert (e.code, e.register, e.vendor) == (0x2310, 0x03, b"\x2a\x00\x00\x00\x00")
    assert ls.sdo[0x1001].raw == 0x03 and ls.sdo[0x603F].raw == 0x2310
    d.poll(0.0)
    assert d.state is S.FAULT
    ls.sdo[0x6040].raw = 0x0F  # not a reset
    assert d.state is S.FAULT
    ls.sdo[0x6040].raw = 0x8F  # rising edge of bit 7
    assert d.state is S.SWITCH_ON_DISABLED
    (frame,) = [m for m in ls.frames() if m.arbitration_id == 0x81]
    assert decode_emcy(1, frame.data).is_reset
    assert ls.sdo[0x603F].raw == 0 and ls.sdo[0x1001].raw == 0


@pytest.mark.parametrize(("option", "after"), [(2, S.SWITCH_ON_DISABLED), (6, S.QUICK_STOP_ACTIVE)])
def test_quick_stop_option_code(lockstep, option, after):
    d, sdo = lockstep.drive, lockstep.sdo
    sdo[0x605A].raw = option
    enable_locally(d)
    sdo[0x6040].raw = 0x02
    assert d.state is S.QUICK_STOP_ACTIVE and d.torque_command_nm == 0.0
    d.poll(0.0)
    assert d.state is after
    sdo[0x6040].raw = 0x0F
    assert d.state is (S.OPERATION_ENABLED if option == 6 else S.SWITCH_ON_DISABLED)


def test_eds_without_what_the_physics_needs_is_refused(channel, tmp_path):
    text = Path(EDS).read_text().replace("[6071]", "[6171]")  # no target torque
    eds = tmp_path / "broken.eds"
    eds.write_text(text)
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        with pytest.raises(ValueError, match=r"EDS .*broken\.eds lacks object 0x6071, the target torque"):
            EmulatedDrive(canopen.Network(bus), DriveNodeConfig("m1", 1), DrivesConfig(), eds)
    finally:
        bus.shutdown()


# ------------------------------------------------------------------ canopen's BaseNode402
def test_basenode402_enables_over_sdo(master, emu):
    node = canopen.BaseNode402(1, EDS)
    master.network.add_node(node)
    assert node.sdo[0x1000].raw == 0x00020192
    node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
    assert node.op_mode == "CYCLIC SYNCHRONOUS TORQUE"
    assert emu.drives[0].mode_display == 10
    node.state = "OPERATION ENABLED"
    assert node.state == "OPERATION ENABLED"
    assert emu.drives[0].state is S.OPERATION_ENABLED
    emu.drives[0].set_feedback(0.75, 0.0, 0.0)
    assert node.sdo[0x6064].raw == rad_to_increments(0.75, 40000)
    node.tpdo.read()
    node.rpdo.read()
    assert [v.index for v in node.tpdo[1]] == [0x6041]
    assert node.tpdo[1].enabled and node.tpdo[1].trans_type == 255 and node.tpdo[1].event_timer == 100
    assert [v.index for v in node.rpdo[3]] == [0x6040, 0x6071]
    assert not node.tpdo[4].enabled
    node.state = "SWITCH ON DISABLED"
    assert emu.drives[0].state is S.SWITCH_ON_DISABLED


def test_basenode402_runs_the_state_machine_over_pdos(master, emu):
    """setup_402_state_machine reads the PDO set; control/status words then travel by PDO."""
    node = canopen.BaseNode402(1, EDS)
    # canopen's waits are tuned for a real bus; this one is Python on a loaded test machine.
    node.TIMEOUT_CHECK_TPDO = node.TIMEOUT_SWITCH_STATE_SINGLE = TIMEOUT
    node.TIMEOUT_SWITCH_STATE_FINAL = 2 * TIMEOUT
    master.network.add_node(node)
    node.nmt.state = "PRE-OPERATIONAL"
    node.sdo[0x6060].raw = 10
    node.setup_402_state_machine()
    assert 0x6040 in node.rpdo_pointers and 0x6041 in node.tpdo_pointers
    node.nmt.state = "OPERATIONAL"
    master.network.sync.start(0.001)
    try:
        master.log.wait(0x181)  # statusword TPDO flowing
        node.state = "OPERATION ENABLED"
        assert emu.drives[0].state is S.OPERATION_ENABLED
        assert node.state == "OPERATION ENABLED"
        node.state = "READY TO SWITCH ON"
        assert emu.drives[0].state is S.READY_TO_SWITCH_ON
    finally:
        master.network.sync.stop()


# ------------------------------------------------------------------ the stack's Cia402Drive
def clients_for(master: Master, cfg: DrivesConfig) -> list[Cia402Drive]:
    return [Cia402Drive(master.network, n, cfg) for n in cfg.nodes]


def test_configure_start_enable_and_cyclic_pdos(master, emu, cfg):
    clients = clients_for(master, cfg)
    for c in clients:
        c.configure()
    for c in clients:
        c.start()
    for c in clients:
        c.enable()
    assert [c.state for c in clients] == [S.OPERATION_ENABLED] * 2
    assert [d.state for d in emu.drives] == [S.OPERATION_ENABLED] * 2
    assert [d.mode_display for d in emu.drives] == [10, 10]

    c1 = clients[0]
    tx1, tx2, rx1, rx2 = c1.pdo("tx", 1), c1.pdo("tx", 2), c1.pdo("rx", 1), c1.pdo("rx", 2)
    assert (tx1.cob_id, tx1.codec.size, tx1.transmission_type) == (0x181, 6, 1)
    assert (tx2.cob_id, tx2.codec.size, tx2.transmission_type) == (0x281, 2, 255)
    assert (rx1.cob_id, rx2.cob_id) == (0x201, 0x301)
    assert c1.read(0x1801, 3) == 100 and c1.read(0x1801, 5) == 100  # 10 ms inhibit, 100 ms timer
    assert c1.read(0x1802, 1) & 0x80000000  # TPDO3 of the EDS default set switched off
    assert emu.drives[0].rx_cob_ids == {0x201, 0x301}

    emu.drives[0].set_feedback(1.25, 3.0, 0.05)
    emu.drives[1].set_feedback(-0.5, 0.0, -0.1)
    master.log.clear()
    master.sync()
    pos, torque = tx1.codec.unpack(master.log.take(0x181).data)
    assert (pos, torque) == (rad_to_increments(1.25, 40000), torque_to_permille(0.05, 0.2))
    pos2, torque2 = clients[1].pdo("tx", 1).codec.unpack(master.log.take(0x182).data)
    assert (pos2, torque2) == (rad_to_increments(-0.5, 40000), -500)
    (sw,) = tx2.codec.unpack(master.log.take(0x281).data)  # event TPDO: first SYNC
    assert decode_state(sw) is S.OPERATION_ENABLED
    master.sync()
    master.log.take(0x181)
    master.log.take(0x182)  # the last frame of this SYNC: everything before it has arrived
    assert master.log.count(0x281) == 0  # statusword unchanged: no event TPDO
    assert master.log.count(0x381) == master.log.count(0x382) == 0

    # torque down by RPDO1 (synchronous): applied at the next SYNC
    master.network.send_message(rx1.cob_id, rx1.codec.pack(torque_to_permille(0.1, 0.2)))
    master.sync()
    master.log.take(0x182)
    assert emu.drives[0].torque_command_nm == pytest.approx(0.1)
    assert emu.drives[1].torque_command_nm == 0.0

    # controlword by RPDO2 (event-driven): applied on reception, reported by TPDO2 at SYNC
    master.network.send_message(rx2.cob_id, rx2.codec.pack(0x07))
    syncs = 0  # the 10 ms inhibit time (1 ms of simulated time per SYNC) holds TPDO2 back
    while not master.log.count(0x281):
        assert syncs < 20, "statusword TPDO never came"
        master.sync()
        master.log.take(0x182)  # the last frame of each SYNC
        syncs += 1
    assert syncs == 8  # TPDO2 last went out 3 SYNCs ago; due again 10 SYNCs after that
    (sw,) = tx2.codec.unpack(master.log.take(0x281).data)
    assert decode_state(sw) is S.SWITCHED_ON and emu.drives[0].torque_command_nm == 0.0
    assert c1.read_position_rad() == pytest.approx(1.25, abs=2e-4)


def test_wrong_length_rpdo_is_answered_with_emcy(master, emu, cfg):
    c1 = clients_for(master, cfg)[0]
    c1.configure()
    c1.start()
    c1.enable()
    master.network.send_message(0x201, b"\x01")
    e = c1.wait_emcy(0x8210)
    assert e.node == 1 and not e.is_reset and "length" in e.text
    assert emu.drives[0].rpdo_length_errors == 1


def test_sdo_abort_becomes_a_project_error(master, emu, cfg):
    c1 = clients_for(master, cfg)[0]
    with pytest.raises(DriveSdoError) as err:
        c1.write(0x6060, 0, 9)
    msg = str(err.value)
    assert "node 1" in msg and "motor1" in msg and "0x6060:00" in msg
    assert "0x06090030" in msg and "Value range of parameter exceeded" in msg
    assert (err.value.node_id, err.value.index, err.value.subindex) == (1, 0x6060, 0)
    assert err.value.abort_code == 0x06090030

    def refuse(index: int, subindex: int, od: object) -> None:
        if index == 0x6064:
            raise SdoAbortedError(0x08000022)

    emu.drives[0].node._read_callbacks.insert(0, refuse)  # ahead of the drive's live values
    with pytest.raises(DriveSdoError, match=r"read of 0x6064:00 aborted with 0x08000022 .*device state"):
        c1.read_position_rad()
    with pytest.raises(DriveConfigError, match=r"0x6041:01 is not in the EDS"):
        c1.read(0x6041, 1)


def test_sdo_timeout_names_node_and_object(master, emu):
    ghost = Cia402Drive(master.network, DriveNodeConfig("ghost", 9), DrivesConfig(sdo_timeout_s=0.05))
    with pytest.raises(DriveTimeoutError, match=r"node 9.*0x1000:00"):
        ghost.configure()


def test_fault_emcy_state_and_reset(master, emu, cfg):
    c1 = clients_for(master, cfg)[0]
    c1.configure()
    c1.start()
    c1.enable()
    emu.drives[0].inject_fault(0x2310)
    e = c1.wait_emcy(0x2310)
    assert e.text == "continuous over-current" and e.register == 0x03
    wait_state(c1, S.FAULT)
    assert c1.error_code == 0x2310 and c1.read(0x1001) == 0x03
    assert c1.fault_reset() is S.SWITCH_ON_DISABLED
    assert c1.wait_emcy().is_reset
    assert c1.error_code == 0
    c1.enable()
    assert emu.drives[0].state is S.OPERATION_ENABLED


def test_enable_resets_a_fault_and_reports_new_ones(master, emu, cfg):
    c1 = clients_for(master, cfg)[0]
    c1.configure()
    emu.drives[0].inject_fault(0x4310)
    wait_state(c1, S.FAULT)
    c1.enable()  # fault reset is the first step of the path
    assert c1.state is S.OPERATION_ENABLED
    c1.disable()
    assert emu.drives[0].state is S.SWITCH_ON_DISABLED
    c1.enable()
    assert c1.quick_stop() in (S.QUICK_STOP_ACTIVE, S.SWITCH_ON_DISABLED)
    wait_state(c1, S.SWITCH_ON_DISABLED)  # option code 2: stop, then switch on disabled


def test_enable_times_out_naming_node_and_states(master, emu):
    slow = DrivesConfig(state_timeout_s=0.05)
    c1 = Cia402Drive(master.network, slow.nodes[0], slow)
    emu.drives[0].node.sdo[0x605A].raw = 6  # the drive now stays in QUICK STOP ACTIVE …
    c1.enable()
    c1.write(0x6040, 0, 0x02)
    wait_state(c1, S.QUICK_STOP_ACTIVE)
    emu.drives[0].inject_fault(0x5000)  # … and then faults: FAULT REACTION ACTIVE → FAULT
    emu.polled.remove(emu.drives[0])  # with its fault reaction stuck (poll() no longer runs)
    with pytest.raises(DriveTimeoutError, match=r"node 1\).*FAULT REACTION ACTIVE.*OPERATION ENABLED"):
        c1.enable()


def test_enable_reports_fault_on_the_way(master, emu, cfg):
    c1 = clients_for(master, cfg)[0]
    c1.configure()
    drive = emu.drives[0]
    original = drive._sdo_setters[0x6040]

    def faulting(cw: int) -> None:  # a drive whose power stage trips at switch-on
        original(cw)
        if drive.state is S.SWITCHED_ON:
            drive.inject_fault(0x3210)

    drive._sdo_setters[0x6040] = faulting
    with pytest.raises(DriveFaultError, match=r"node 1.*0x3210.*DC link over-voltage") as err:
        c1.enable()
    assert err.value.error_code == 0x3210


def test_configure_rejects_wrong_device_type(master, emu, cfg):
    emu.drives[0].node.data_store[0x1000] = {0: (0x00020191).to_bytes(4, "little")}
    with pytest.raises(DriveConfigError, match=r"node 1.*0x1000.*0x00020191.*0x00020192"):
        clients_for(master, cfg)[0].configure()


def test_configure_rejects_wrong_encoder_resolution(channel, master):
    emu = Emulator(channel, DrivesConfig(encoder_increments_per_rev=10000)).start()
    try:
        with pytest.raises(DriveConfigError) as err:
            clients_for(master, DrivesConfig())[1].configure()
        msg = str(err.value)
        assert "node 2" in msg and "0x608F" in msg and "10000" in msg and "40000" in msg
    finally:
        emu.stop()


def test_heartbeat_monitor_detects_a_silent_node(master, emu, cfg):
    monitor = HeartbeatMonitor([n.node_id for n in cfg.nodes], cfg.heartbeat_timeout_s)
    beat = threading.Condition()

    def on_heartbeat(can_id: int, data: bytearray, timestamp: float) -> None:
        with beat:
            monitor.feed(can_id, data, timestamp)
            beat.notify_all()

    for n in cfg.nodes:
        master.network.subscribe(0x700 + n.node_id, on_heartbeat)
    clients = clients_for(master, cfg)
    monitor.start(time.time())  # virtual-bus timestamps are time.time()
    for c in clients:
        c.configure()
        c.start()  # confirmed by a heartbeat reporting OPERATIONAL
    with beat:
        assert beat.wait_for(lambda: monitor.state(1) == monitor.state(2) == "OPERATIONAL", TIMEOUT)
        assert monitor.check(time.time()) == []
    emu.polled.remove(emu.drives[1])  # drive 2 falls silent (its thread stops producing)
    with beat:  # node 1 keeps beating, so the predicate is re-evaluated every 20 ms
        assert beat.wait_for(lambda: monitor.check(time.time()) == [2], TIMEOUT)
    assert monitor.state(1) == "OPERATIONAL"


def test_silent_drive_is_a_cut_cable(master, emu, cfg):
    clients = clients_for(master, cfg)
    for c in clients:
        c.configure()
        c.start()
    d2 = emu.drives[1]
    d2.silent = True
    clients[1].node.sdo.RESPONSE_TIMEOUT = 0.05
    with pytest.raises(DriveTimeoutError, match=r"node 2.*0x6041:00"):
        clients[1].read(0x6041)
    d2.inject_fault(0x2310)  # no EMCY gets out
    master.log.clear()
    master.sync()
    master.log.take(0x181)
    master.log.take(0x281)  # drive 1's last frame of this SYNC (its event TPDO)
    master.sync()
    master.log.take(0x181)  # drive 2's frames of the first SYNC would have come before this
    assert master.log.count(0x182) == master.log.count(0x282) == master.log.count(0x82) == 0
    d2.silent = False
    assert clients[1].error_code == 0x2310
