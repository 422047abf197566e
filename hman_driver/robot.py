"""The robot façade: one cycle's :class:`RobotState` in SI units out, a :class:`Command` (forces
in the finger frame) in.

Two phases:

* **set-up** (:meth:`HMan.setup`): a canopen ``Network`` with its notifier thread configures both
  drives by SDO (PDO mapping, rated torque, CST mode), starts them by NMT, walks their power state
  machines to OPERATION ENABLED, reads the force sensor's calibration from the board and takes
  its bias on the host (docs/force-sensor.md).
* **cyclic** (:meth:`HMan.sync`, :meth:`HMan.read`, :meth:`HMan.write`): the notifier is stopped and
  the calling (loop) thread owns the bus; frames are packed and unpacked with pre-built codecs,
  heartbeats and EMCYs are handled inline. No thread hand-off on the 1 kHz path.

:meth:`HMan.shutdown` always leaves the drives without torque: zero torque (the zero RPDO and a SYNC
that applies it, or 0x6071 = 0 by SDO outside the cyclic phase), then quick stop / disable voltage,
then NMT pre-operational; it is idempotent and runs on ``__exit__``.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import can
import canopen
import numpy as np

from .busload import BusBudget, check_budget
from .canids import EMCY, HEARTBEAT, NETFT, SDO_RESPONSE, TPDO, Role, master_receive_table
from .cia402 import Command as Cw
from .cia402 import DriveState, decode_state
from .codecs.can_error import classify
from .codecs.netft import REPLY_LENGTH, Wrench, axis_index, can_id
from .codecs.pdo import PdoCodec
from .codecs.scaling import increments_to_rad, permille_to_torque, torque_to_permille
from .config import DriveNodeConfig, HManConfig, load_config, resolve
from .config.bounds import controlword_mapping_problem
from .drive_errors import DriveConfigError
from .heartbeat import HeartbeatMonitor
from .kinematics import HManKinematics
from .netft import NetFtClient, SensorSetupError
from .readback import SDO_REQUEST_BASE
from .transport import master_receive_ids, open_bus

log = logging.getLogger(__name__)


@dataclass(slots=True)
class RobotState:
    """One cycle's measurements, SI, finger frame (docs/conventions.md)."""

    cycle: int
    t: float  # robot time: cycle × period (s)
    x_normal: float
    x_tangential: float
    v_normal: float  # from the drives' velocity if mapped, else finite difference of positions
    v_tangential: float
    force_normal: float  # f⊥: the finger's push on the object (≥ 0 when pressing)
    force_tangential: float  # f∥
    wrench: Wrench | None  # raw sensor-frame sample (biased), None if it did not arrive
    q: tuple[float, float]  # motor angles (rad, drive direction, zeroed at home)
    torque: tuple[float, float]  # motor torque actual (N·m)
    statusword: tuple[int, int]
    drives_fresh: bool  # both drives' cyclic TPDOs arrived this cycle
    force_fresh: bool  # the force sample of this cycle arrived
    receive_time: float  # perf_counter when the last awaited frame arrived
    # NMT state byte of each drive's last heartbeat (5 OPERATIONAL, 127 PRE-OPERATIONAL, 4 STOPPED,
    # 0 boot-up), None before the first one: the supervisor stops a trial when a drive leaves 5.
    nmt_state: tuple[int | None, int | None] = (None, None)
    sensor_fault: str = ""  # this cycle's sample has a critical status bit or a saturated gauge


@dataclass(frozen=True, slots=True, init=False)
class Command:
    """Force the motors apply to the end effector, finger frame (N)."""

    u_normal: float = 0.0
    u_tangential: float = 0.0

    def __init__(self, u_normal: float = 0.0, u_tangential: float = 0.0) -> None:
        # Not the frozen dataclass's generated __init__, which goes through object.__setattr__
        # (a Python-level call each): the slots' own setters are C calls. The loop builds one
        # Command a cycle (0.43 → ~0.3 µs); frozen as before (assignment raises).
        _set_u_normal(self, u_normal)
        _set_u_tangential(self, u_tangential)


_set_u_normal = Command.__dict__["u_normal"].__set__
_set_u_tangential = Command.__dict__["u_tangential"].__set__


@dataclass
class BusStats:
    frames_rx: int = 0
    frames_tx: int = 0
    unknown_id: int = 0  # frames the stack does not use: other ids, remote, 29-bit (ignored)
    bad_length: dict[int, int] = field(default_factory=dict)  # CAN id → count
    error_frames: int = 0
    missed_drive_cycles: int = 0
    missed_force_cycles: int = 0


class DriveLost(RuntimeError):
    """A drive's heartbeat stopped or it reported a fault."""


#: The objects :meth:`HMan._state` reads from each drive's TPDOs, in the order of ``HMan._slots``.
_STATE_OBJECTS = ("position_actual", "torque_actual", "statusword", "velocity_actual")

#: RobotState.nmt_state before a heartbeat monitor exists (HMan.setup starts one)
_NO_NMT: tuple[None, None] = (None, None)

#: A received frame's handler: (CAN id, data, perf_counter time).
Handler = Callable[[int, bytes, float], None]


#: A synchronous RPDO's payload from (target torque ‰, controlword) of its drive.
RpdoPacker = Callable[[int, int], bytes]


def _rpdo_packer(codec: PdoCodec) -> RpdoPacker:
    """The payload builder of one synchronous RPDO mapping, chosen once instead of a dict and a
    generator per frame: the master's cyclic RPDOs carry the target torque and/or the
    controlword (any other mapped object has no cyclic value: KeyError, as before)."""
    pack, names = codec.pack, codec.names
    if names == ("target_torque",):
        return lambda pm, cw: pack(pm)
    if names == ("controlword",):
        return lambda pm, cw: pack(cw)
    return lambda pm, cw: pack(*[{"target_torque": pm, "controlword": cw}[n] for n in names])


#: How long the set-up notifier's thread waits in ``recv`` before it looks whether it was
#: stopped: each stop (twice a trial: :meth:`HMan.begin_cyclic`, :meth:`HMan.shutdown`) joins it
#: after at most this long. A frame wakes it at once whatever this is; 50 ms cost a campaign
#: trial ~60 ms of wall time in joins (the thread only runs during set-up and shut-down).
NOTIFIER_TIMEOUT_S = 0.005


class HMan:
    """The HMan robot (or its emulator) on a CAN bus."""

    #: the drives are enabled by :meth:`setup` and torque is sent (False: ``dryrun.DryRunHMan``);
    #: the supervisor checks the drives' state against it
    torque_enabled = True

    def __init__(
        self,
        cfg: HManConfig | None = None,
        bus: can.BusABC | None = None,
        *,
        config_path: str | Path | None = None,
        interface: str | None = None,
        channel: str | None = None,
    ) -> None:
        self.cfg = cfg or load_config(config_path)
        self.config_path = config_path
        self.budget: BusBudget = check_budget(self.cfg)  # refuse a rate the bus cannot carry
        self.kin = HManKinematics(self.cfg.kinematics, self.cfg.drives)
        self.netft = NetFtClient(self.cfg.force_sensor)
        self.stats = BusStats()
        self.events: list[tuple[float, str, str]] = []  # (time, kind, text): faults, EMCY, lost nodes
        self.emcy_log: list = []  # every decoded hman_driver.emcy.Emcy, in arrival order (the supervisor's)
        self.can_errors: list[str] = []  # each error frame's class (codecs.can_error.classify)
        self.torque_sent: tuple[float, float] = (0.0, 0.0)  # N·m in the last RPDOs, after quantising and clipping
        self.permille_sent: tuple[int, int] = (0, 0)  # the same in the RPDOs' counts (0x6071, ‰)
        #: per drive, the last SDO answer heard in the cyclic phase (the supervisor's read-back of
        #: 0x6071, hman_driver.readback: it takes and clears it), None while none came
        self.sdo_answers: list[bytes | None] = [None] * len(self.cfg.drives.nodes)
        #: per drive, until when (perf_counter) the answer to a cyclic SDO request (send_sdo) may
        #: still come; None when none is on its way (see _await_sdo_answers)
        self._sdo_due: list[float | None] = [None] * len(self.cfg.drives.nodes)
        #: the time the drives' heartbeats are judged on (heartbeat_timeout_s); a flat-out run on
        #: the built-in emulator gives it the emulator's lockstep time (sim_backend.Emulator.lockstep)
        self.clock: Callable[[], float] = time.perf_counter
        self._own_bus = bus is None
        self.bus = bus or open_bus(
            self.cfg.can, master_receive_ids(self.cfg), interface=interface, channel=channel
        )
        self.network = canopen.Network(self.bus)
        self.drives: list = []
        self.heartbeat: HeartbeatMonitor | None = None  # setup() starts watching the drives
        self._cyclic = False
        self._shut = False
        self._maybe_enabled = False  # set-up began enabling drives (shutdown must disable them)
        self._master_hb: can.broadcastmanager.CyclicSendTaskABC | None = None
        self.cycle = 0
        self.period = self.cfg.period_s
        self._q_offset = [0.0, 0.0]
        # Optional tap on the raw traffic of the cyclic phase: hook(timestamp, can_id, data, is_rx).
        # The recorder sets it; it must not block (it runs on the loop thread).
        self.frame_hook: Callable[[float, int, bytes, bool], None] | None = None
        self._sync_msg = can.Message(arbitration_id=self.cfg.can.sync_cob_id, data=b"", is_extended_id=False)
        self._ft_req = can.Message(
            arbitration_id=self.netft.request_id,
            data=self.netft.request_payload,
            is_extended_id=False,
        )
        self._build_codecs()

    # ------------------------------------------------------------------ codecs, dispatch
    def _build_codecs(self) -> None:
        cfg = self.cfg
        self.node_ids = [n.node_id for n in cfg.drives.nodes]
        self._dispatch: dict[int, Handler] = {}
        self._sync_tpdo_ids: set[int] = set()
        self._got: set[int] = set()  # sync TPDO ids received this cycle
        self._wrench: Wrench | None = None
        self._rpdo_sync: list[tuple[can.Message, RpdoPacker, int]] = []
        self._rpdo_event: list[tuple[int, PdoCodec, int]] = []
        # Each drive's latest values in a list, one slot per object, numbered in the order the
        # TPDO mappings name them: a TPDO's values then land in one slice assignment (no dict,
        # zip or generator per frame). _slots: the slots _state reads.
        self._slot: dict[str, int] = {}
        for pdo in cfg.drives.pdos:
            if pdo.direction == "tx":
                for name in PdoCodec(pdo.objects).names:
                    self._slot.setdefault(name, len(self._slot))
        for name in _STATE_OBJECTS:
            self._slot.setdefault(name, len(self._slot))
        self._slots = tuple(self._slot[name] for name in _STATE_OBJECTS)
        self._values: list[list[int]] = [[0] * len(self._slot) for _ in self.node_ids]
        self.has_velocity = any(0x606C in p.objects for p in cfg.drives.pdos if p.direction == "tx")
        for d, n in enumerate(self.node_ids):
            for pdo in cfg.drives.pdos:
                codec = PdoCodec(pdo.objects)
                cob = pdo.cob_id_for(n)
                if pdo.direction == "tx":
                    if pdo.transmission == "sync":
                        self._sync_tpdo_ids.add(cob)
                elif pdo.transmission == "sync":
                    msg = can.Message(arbitration_id=cob, data=bytes(codec.size), is_extended_id=False)
                    self._rpdo_sync.append((msg, _rpdo_packer(codec), d))
                else:
                    self._rpdo_event.append((cob, codec, d))
        # One table of handlers keyed by CAN id, built from canids.master_receive_table: the
        # kernel filters (transport.master_receive_ids) come from the same table.
        for cid, role in master_receive_table(cfg).items():
            self._dispatch[cid] = self._handler(role)
        problem = controlword_mapping_problem(cfg.drives.pdos)
        if problem:  # the loader refuses it too; this guards a config built in code
            raise DriveConfigError(f"drives.pdos: expected {problem}", self.node_ids[0])
        self._controlword = [int(Cw.DISABLE_VOLTAGE)] * len(self.node_ids)
        # N·m at 1000 ‰ per drive; known from the config unless the drive must be read
        # (torque_reference rated_current, or rated_torque without rated_torque_nm): set in setup().
        self._rated = [self._configured_rated(n) for n in cfg.drives.nodes]
        self._max_pm = cfg.drives.max_torque_permille
        fs = cfg.force_sensor
        self._force_axes = (axis_index(fs.normal_axis), axis_index(fs.tangential_axis))  # f⊥, f∥ in a Wrench
        self._inc = cfg.drives.encoder_increments_per_rev

    def _configured_rated(self, node: DriveNodeConfig) -> float:
        t = self.cfg.drives.torque_for(node)
        if t.reference != "rated_current" and t.rated_torque_nm is not None:
            return t.rated_torque_nm
        return math.nan  # not known before the drive is read: a command before setup() fails loudly

    # ------------------------------------------------------------------ set-up phase
    def setup(self, enable: bool = True, bias: bool = True, zero: bool = True) -> None:
        """Configure, start and enable both drives; bias the force sensor (``force_sensor.bias``
        saved: the saved bias instead); zero the encoders at the current (home) pose, or from
        ``drives.nodes[].encoder_home_rad`` where saved."""
        from .drive import Cia402Drive  # canopen master side

        cfg = self.cfg
        self._start_notifier()
        self._start_master_heartbeat()  # before configure() arms the drives' consumers
        self.drives = [
            Cia402Drive(self.network, node, cfg.drives, resolve(self.config_path, cfg.drives.eds_file_for(node)))
            for node in cfg.drives.nodes
        ]
        self.heartbeat = HeartbeatMonitor(self.node_ids, cfg.drives.heartbeat_timeout_s)
        for drive in self.drives:
            drive.await_boot()
        for drive in self.drives:
            drive.configure()
        self._rated = [drive.rated_torque_nm for drive in self.drives]
        for drive in self.drives:
            drive.start()
        if enable:
            # From here a failure may leave a drive enabled: shutdown() must stop it by SDO.
            self._maybe_enabled = True
            for drive in self.drives:
                drive.enable()
            self._controlword = [int(Cw.ENABLE_OPERATION)] * len(self.node_ids)
        homes = [n.encoder_home_rad for n in cfg.drives.nodes]
        saved_zero = all(h is not None for h in homes)  # drives.nodes[].encoder_home_rad (calibrate encoder-zero)
        if saved_zero:  # before the first cyclic read: no cycle sees the positions unzeroed
            self._q_offset = [float(h) for h in homes]  # type: ignore[arg-type]
        self.begin_cyclic()
        self.setup_force_sensor()
        if cfg.force_sensor.bias == "saved":  # force_sensor.saved_bias (hman calibrate sensor-bias)
            self.netft.set_saved_bias(cfg.force_sensor.saved_bias)
        elif bias:
            self.bias_force_sensor()
        if zero and not saved_zero:
            self.zero_encoders()

    def _start_master_heartbeat(self) -> None:
        """The master's heartbeat, which the drives consume (drives.master_heartbeat_ms).

        Sent with python-can's ``send_periodic``: on socketcan that is the kernel's broadcast
        manager, so it keeps time whatever the loop does and stops when this process dies, which
        is what the drives must notice. (A hung but living process keeps it going: the loop's own
        supervisor and the drives' torque limit are the guards there.)"""
        d = self.cfg.drives
        if d.master_heartbeat_ms <= 0 or self._master_hb is not None:
            return
        msg = can.Message(arbitration_id=0x700 + d.master_node_id, data=b"\x05", is_extended_id=False)
        self._master_hb = self.bus.send_periodic(msg, d.master_heartbeat_ms * 1e-3, store_task=False)

    def _start_notifier(self) -> None:
        if self.network.notifier is None:
            self.network.notifier = can.Notifier(self.bus, self.network.listeners, NOTIFIER_TIMEOUT_S)

    def _stop_notifier(self) -> None:
        if self.network.notifier is not None:
            self.network.notifier.stop(1.0)
            self.network.notifier = None

    def begin_cyclic(self) -> None:
        """Hand the bus to the calling thread for the cyclic phase."""
        self._stop_notifier()
        self._drain()
        self._cyclic = True
        self.resume_supervision()

    def end_cyclic(self) -> None:
        self._await_sdo_answers()
        self._cyclic = False
        self._start_notifier()

    def _drain(self) -> None:
        while self.bus.recv(timeout=0) is not None:
            pass

    def setup_force_sensor(self) -> None:
        """Read the sensor's calibration, counts per unit, units, serial and firmware (cyclic
        phase: this thread owns the bus). Raises :class:`SensorSetupError` saying what failed."""
        info = self.netft.setup(self._sensor_exchange)
        for line in info.lines():
            log.info("%s: %s", self.netft.name(), line)

    def _sensor_exchange(self, opcode: int, data: bytes, replies: Sequence[int]) -> dict[int, bytes]:
        """Send one request to the sensor; other frames meanwhile go through the dispatch table."""
        netft = self.netft
        self.bus.send(can.Message(arbitration_id=can_id(netft.base, opcode), data=data, is_extended_id=False))
        deadline = time.perf_counter() + self.cfg.force_sensor.setup_timeout_s
        while not all(op in netft.replies for op in replies):
            remaining = deadline - time.perf_counter()
            msg = self.bus.recv(remaining) if remaining > 0 else None
            if msg is None:
                raise TimeoutError(f"sensor opcode 0x{opcode:X}")
            self._handle(msg, time.perf_counter())
        return {op: netft.replies[op] for op in replies}

    def bias_force_sensor(self, samples: int | None = None) -> Wrench:
        """Average ``force_sensor.bias_samples`` gauge vectors over zero-torque cycles at rest and
        make that the host-side bias; returns the last sample with that bias applied.

        Raises TimeoutError naming the sensor if samples do not arrive, SensorSetupError if one
        has a critical status bit or a saturated gauge (a bias taken then would be wrong)."""
        fs = self.cfg.force_sensor
        want = samples or fs.bias_samples
        gauges = []
        for _ in range(want + 5):  # a few cycles of slack for a late reply
            self.sync()
            st = self.read(time.perf_counter() + fs.bias_timeout_s)
            self.write(Command())
            if st.force_fresh:
                if st.sensor_fault:
                    raise SensorSetupError(f"{self.netft.name()}: cannot bias: {st.sensor_fault}")
                gauges.append(self.netft.last_gauges)
            if len(gauges) == want:
                break
        if len(gauges) < want:
            raise TimeoutError(
                f"{self.netft.name()}: {len(gauges)} of {want} samples within "
                f"{fs.bias_timeout_s} s each (force_sensor.bias_timeout_s) while biasing"
            )
        self.netft.set_bias(np.mean(np.asarray(gauges, dtype=float), axis=0))
        cal = self.netft.calibration  # set: samples arrive only once it is (NetFtClient.second_gauges)
        return cal.wrench(gauges[-1], self.netft.bias)  # type: ignore[union-attr]

    @property
    def encoder_zero_rad(self) -> tuple[float, float]:
        """Each drive's position actual (rad, drive direction) that reads as the home pose:
        ``RobotState.q`` + this = what the encoder reports."""
        return self._q_offset[0], self._q_offset[1]

    def zero_encoders(self) -> None:
        """Declare the current pose the home pose (x⊥ = x∥ = 0)."""
        self.sync()
        st = self.read(time.perf_counter() + 0.2)
        self.write(Command())
        self._q_offset = [self._q_offset[0] + st.q[0], self._q_offset[1] + st.q[1]]
        self._prev_x = (0.0, 0.0)  # that pose is home now: the next cycle's velocity is from there

    # ------------------------------------------------------------------ cyclic phase
    def sync(self) -> None:
        """Start a cycle: SYNC, then the force request (the drives sample on SYNC)."""
        self.netft.begin()
        self._got.clear()
        self._wrench = None
        send = self.bus.send
        send(self._sync_msg)
        send(self._ft_req)
        self.stats.frames_tx += 2
        hook = self.frame_hook
        if hook is not None:
            now = time.time()
            hook(now, self._sync_msg.arbitration_id, b"", False)
            hook(now, self._ft_req.arbitration_id, self.netft.request_payload, False)

    def read(self, deadline: float) -> RobotState:
        """Collect this cycle's frames until all arrived or ``deadline`` (perf_counter) passes."""
        want = self._sync_tpdo_ids
        got = self._got
        recv = self.bus.recv
        handle = self._handle
        dispatch = self._dispatch.get
        hook = self.frame_hook
        stats = self.stats
        clock = time.perf_counter
        now = clock()
        t_last = now
        n_rx = 0
        while True:
            if self._wrench is not None and want <= got:
                # Complete. Also take what else is already queued (heartbeats, EMCY, event
                # TPDOs) without waiting: supervision must see the newest frames, not last
                # cycle's; on an empty queue this is one non-blocking recv.
                while (msg := recv(0.0)) is not None:
                    handle(msg, clock())
                break
            # Past the deadline, still take what has already arrived (recv(0) does not block): a
            # late wake-up must not throw away frames that are waiting in the queue.
            remaining = deadline - now
            msg = recv(remaining if remaining > 0 else 0.0)
            now = clock()
            if msg is None:
                break
            t_last = now
            # The cycle's own frames straight to their handler, as _handle would (its call cost
            # ~0.1 µs a frame, four a cycle); error frames, remote, 29-bit and unknown ids, the
            # ones _handle counts or reports, go through it.
            cid = msg.arbitration_id
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or (h := dispatch(cid)) is None:
                handle(msg, now)
                continue
            n_rx += 1
            if hook is not None:  # a copy: the hook may keep it, the frame's buffer is not ours
                hook(msg.timestamp, cid, bytes(msg.data), True)
            h(cid, msg.data, now)
        stats.frames_rx += n_rx
        drives_fresh = want <= got
        force_fresh = self._wrench is not None
        if not drives_fresh:
            stats.missed_drive_cycles += 1
        if not force_fresh:
            stats.missed_force_cycles += 1
        return self._state(drives_fresh, force_fresh, t_last)

    def _handle(self, msg: can.Message, now: float) -> None:
        stats = self.stats
        stats.frames_rx += 1
        hook = self.frame_hook
        if hook is not None:  # a copy: the hook may keep it, the frame's buffer is not ours
            hook(msg.timestamp, msg.arbitration_id, bytes(msg.data), True)
        if msg.is_error_frame:
            stats.error_frames += 1
            kind = classify(msg.arbitration_id, bytes(msg.data))
            self.can_errors.append(kind)
            what = f"CAN {kind}: error frame class 0x{msg.arbitration_id:03X} data={bytes(msg.data).hex()}"
            self.events.append((now, "error_frame", what))
            return
        # Remote and 29-bit frames are never ours, whatever their id's low bits: socketcan's
        # kernel filters drop them (transport.exact_filters), other backends may not.
        handler = None if msg.is_remote_frame or msg.is_extended_id else self._dispatch.get(msg.arbitration_id)
        if handler is None:
            stats.unknown_id += 1
            return
        handler(msg.arbitration_id, msg.data, now)

    def _handler(self, role: Role) -> Handler:
        """The handler of one received id (what it is: :class:`hman_driver.canids.Role`)."""
        if role.kind == TPDO:
            codec = PdoCodec(self.cfg.drives.pdos[role.pdo].objects)
            vals, got, size, unpack = self._values[role.index], self._got, codec.size, codec.unpack
            slots = [self._slot[name] for name in codec.names]
            lo, hi = slots[0], slots[-1] + 1
            if slots != list(range(lo, hi)):  # an object in two mappings: slot by slot
                return self._tpdo_by_slot(role, codec, slots)

            def tpdo(cid: int, data: bytes, now: float) -> None:
                if len(data) != size:
                    self._bad_length(cid, len(data), size, role.what)
                    return
                vals[lo:hi] = unpack(data)
                got.add(cid)

            return tpdo
        if role.kind == NETFT:
            expected = REPLY_LENGTH[role.index]
            take = self.netft.reply_handler(role.index)  # bound once: no opcode look-up per frame

            def netft(cid: int, data: bytes, now: float) -> None:
                if len(data) != expected:
                    self._bad_length(cid, len(data), expected, role.what)
                    return
                w = take(data)
                if w is not None:
                    self._wrench = w

            return netft
        if role.kind == HEARTBEAT:

            def heartbeat(cid: int, data: bytes, now: float) -> None:
                if len(data) != 1:
                    self._bad_length(cid, len(data), 1, role.what)
                elif self.heartbeat is not None:
                    self.heartbeat.feed(cid, data, self.clock())

            return heartbeat
        if role.kind == EMCY:
            node = self.node_ids[role.index]

            def emcy(cid: int, data: bytes, now: float) -> None:
                from .emcy import decode_emcy

                e = decode_emcy(node, bytes(data))
                if e.malformed:
                    self._bad_length(cid, len(data), 8, role.what)
                    return
                self.emcy_log.append(e)
                self.events.append((now, "emcy", str(e)))

            return emcy
        if role.kind == SDO_RESPONSE:
            # In the cyclic phase: the answer to a read-back (send_sdo), kept for whoever asked
            # (a late answer to a timed-out set-up request is kept too, and not what they asked).
            answers, due, d = self.sdo_answers, self._sdo_due, role.index

            def sdo_response(cid: int, data: bytes, now: float) -> None:
                answers[d] = bytes(data)
                due[d] = None

            return sdo_response
        raise ValueError(f"no handler for {role}")

    def _tpdo_by_slot(self, role: Role, codec: PdoCodec, slots: list[int]) -> Handler:
        """A TPDO handler for a mapping whose objects do not sit in consecutive slots (one of
        them also in an earlier TPDO's mapping): each value to its slot."""
        vals, got, size, unpack = self._values[role.index], self._got, codec.size, codec.unpack

        def tpdo(cid: int, data: bytes, now: float) -> None:
            if len(data) != size:
                self._bad_length(cid, len(data), size, role.what)
                return
            for slot, value in zip(slots, unpack(data), strict=True):
                vals[slot] = value
            got.add(cid)

        return tpdo

    def _bad_length(self, can_id: int, got: int, expected: int, what: str) -> None:
        n = self.stats.bad_length.get(can_id, 0) + 1
        self.stats.bad_length[can_id] = n
        if n == 1 or n % 1000 == 0:
            log.warning(
                "CAN id 0x%03X (%s): %d data bytes, expected %d (%d so far)",
                can_id,
                what,
                got,
                expected,
                n,
            )

    def _state(self, drives_fresh: bool, force_fresh: bool, t_last: float) -> RobotState:
        v1, v2 = self._values
        pos, trq, sw, vel = self._slots
        inc = self._inc
        off = self._q_offset
        forward = self.kin.forward
        q1 = increments_to_rad(v1[pos], inc) - off[0]
        q2 = increments_to_rad(v2[pos], inc) - off[1]
        xn, xt = forward(q1, q2)
        cycle = self.cycle
        if self.has_velocity:
            vn, vt = forward(increments_to_rad(v1[vel], inc), increments_to_rad(v2[vel], inc))
        elif cycle > 0:
            period = self.period
            px, pt = self._prev_x
            vn, vt = (xn - px) / period, (xt - pt) / period
        else:
            vn = vt = 0.0
        self._prev_x = (xn, xt)
        w = self._wrench
        if w is not None:
            (ni, ns), (ti, ts) = self._force_axes
            fn, ft = ns * w[ni], ts * w[ti]
            self._last_force = (fn, ft)
        elif cycle:
            fn, ft = self._last_force
        else:
            fn = ft = 0.0
            self._last_force = (fn, ft)
        r1, r2 = self._rated
        hb = self.heartbeat
        st = RobotState(
            cycle,
            cycle * self.period,
            xn,
            xt,
            vn,
            vt,
            fn,
            ft,
            w,
            (q1, q2),
            (permille_to_torque(v1[trq], r1), permille_to_torque(v2[trq], r2)),
            (v1[sw], v2[sw]),
            drives_fresh,
            force_fresh,
            t_last,
            _NO_NMT if hb is None else hb.codes,  # type: ignore[arg-type]
            self.netft.fault if force_fresh else "",
        )  # positional, in RobotState's field order: keywords cost more at 1 kHz
        self.cycle = cycle + 1
        return st

    def write(self, cmd: Command) -> Command:
        """Send this cycle's RPDOs; returns the command actually applied after the drives'
        quantisation (‰ of rated torque) and clipping at 0x6072, which the estimator should use."""
        kin = self.kin
        t1, t2 = kin.forces_to_torques(cmd.u_normal, cmd.u_tangential)
        lim = self._max_pm
        r1, r2 = self._rated
        p1, p2 = torque_to_permille(t1, r1), torque_to_permille(t2, r2)
        pm = (
            lim if p1 > lim else -lim if p1 < -lim else p1,
            lim if p2 > lim else -lim if p2 < -lim else p2,
        )
        cw = self._controlword
        send, rpdos = self.bus.send, self._rpdo_sync
        for msg, pack, d in rpdos:
            # bytes, not a bytearray: the hook takes the same object, and nothing changes it
            # later (python-can's socketcan and the emulator copy it with bytes())
            msg.data = pack(pm[d], cw[d])
            send(msg)
        self.stats.frames_tx += len(rpdos)
        hook = self.frame_hook
        if hook is not None:  # after the sends, one wall-clock time for the cycle's RPDOs
            now = time.time()
            for msg, _, _ in rpdos:
                hook(now, msg.arbitration_id, msg.data, False)
        self.permille_sent = pm
        s1, s2 = permille_to_torque(pm[0], r1), permille_to_torque(pm[1], r2)
        self.torque_sent = (s1, s2)
        un, ut = kin.torques_to_forces(s1, s2)
        return Command(un, ut)

    def resume_supervision(self, max_frames: int = 100_000) -> int:
        """Call when the bus was not read for a while (e.g. between set-up and a trial).

        In the cyclic phase, first handles what queued up meanwhile (heartbeats at 100 frames/s
        fill a socket's receive buffer within seconds; left there, the first cycle would read
        that backlog and could lose its own frames to the overflow): EMCYs and error frames are
        still reported, stale TPDOs are overwritten by the next cycle. Then the heartbeat
        timeout counts from now, not from the last heartbeat that happened to be read.
        Returns how many queued frames were handled (at most ``max_frames``: a flooded bus
        must not hold the caller)."""
        n = 0
        if self._cyclic:
            now = time.perf_counter()
            while n < max_frames and (msg := self.bus.recv(timeout=0)) is not None:
                self._handle(msg, now)
                n += 1
        if self.heartbeat is not None:
            self.heartbeat.resume(self.clock())
        return n

    def lost_drives(self, now: float | None = None) -> list[int]:
        """Node ids whose heartbeat is overdue at ``now`` (default: :attr:`clock` now; checked
        by the loop every cycle)."""
        if self.heartbeat is None:
            return []
        return self.heartbeat.check(self.clock() if now is None else now)

    def drive_states(self) -> list[DriveState]:
        sw = self._slot["statusword"]
        return [decode_state(v[sw]) for v in self._values]

    def send_sdo(self, d: int, data: bytes) -> None:
        """One SDO request (8 bytes) to drive index ``d`` in the cyclic phase, without waiting:
        its answer lands in :attr:`sdo_answers` (the supervisor's read-back of 0x6071)."""
        msg = can.Message(arbitration_id=SDO_REQUEST_BASE + self.node_ids[d], data=data, is_extended_id=False)
        self._sdo_due[d] = time.perf_counter() + self.cfg.drives.sdo_timeout_s
        self.bus.send(msg)
        self.stats.frames_tx += 1
        if self.frame_hook is not None:
            self.frame_hook(time.time(), msg.arbitration_id, bytes(data), False)

    def send_controlword(self, d: int, word: int) -> None:
        """Controlword to drive index ``d`` through its event RPDO (construction refuses a mapping
        without one: ``config.bounds.controlword_mapping_problem``), sent at once."""
        self._controlword[d] = word
        for cob, codec, dd in self._rpdo_event:
            if dd == d and "controlword" in codec.names:
                vals = {"controlword": word, "target_torque": 0}
                data = codec.pack(*(vals[n] for n in codec.names))
                self.bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
                return

    # ------------------------------------------------------------------ shutdown
    def zero_torque(self) -> None:
        """Zero torque applied now, in the cyclic phase: the zero RPDO and then a SYNC. A
        synchronous RPDO acts at the next SYNC (CiA 301): without it the drives would go on with
        the last cycle's torque until somebody sends one."""
        self.write(Command())
        self.bus.send(self._sync_msg)

    def shutdown(self) -> None:
        """Leave the robot safe: zero torque, quick stop + disable voltage, NMT pre-operational.

        Safe to call more than once and from any phase; every step is attempted even if an
        earlier one fails (a drive may already be gone), and a Ctrl-C or SIGTERM arriving in any
        step (also while it looks for the drives that still answer) is held until the last step
        ran, then re-raised."""
        if self._shut:
            return
        self._shut = True
        held: list[BaseException] = []
        if self._cyclic:
            self._run_steps(self._pdo_stop_steps(), held)
            # Then make sure by SDO: a drive that left NMT OPERATIONAL on its own, or no longer
            # takes its RPDOs, heard neither the zero torque nor the quick stop above. SDO works in
            # PRE-OPERATIONAL (CiA 301); quick_stop()/disable() read the state first and do
            # nothing more where the PDOs worked. Not for a drive whose heartbeat is lost: each
            # request would only wait out the SDO timeout.
            alive: list[int] = []
            n_held = len(held)
            find = ("find the drives that still answer", lambda: alive.extend(self._alive_drives()))
            self._run_steps([find], held)
            if len(held) > n_held and not alive:  # cut short: check every drive (slower, not unsafe)
                alive = list(range(len(self.drives)))
            self._run_steps(self._sdo_check_steps(alive), held)
        elif self._maybe_enabled:
            # Set-up failed part-way through enabling (e.g. one drive faulted): the others may be
            # OPERATION ENABLED. The notifier still runs, so confirmed SDO writes work.
            steps: list[tuple[str, Callable[[], object]]] = []
            for d, drive in enumerate(self.drives):
                zero = lambda drive=drive: drive.write(0x6071, 0, 0)  # noqa: E731
                steps.append((f"zero target torque node {self.node_ids[d]} (SDO)", zero))
                steps.append((f"quick stop node {self.node_ids[d]} (SDO)", drive.quick_stop))
                steps.append((f"disable voltage node {self.node_ids[d]} (SDO)", drive.disable))
            self._run_steps(steps, held)
        nmt = self.network.send_message
        self._run_steps(
            [(f"NMT pre-operational node {n}", lambda n=n: nmt(0x000, bytes([0x80, n]))) for n in self.node_ids],
            held,
        )
        self._cyclic = False
        self._stop_notifier()
        if self._master_hb is not None:  # last: the drives are already stopped and disabled
            try:
                self._master_hb.stop()
            except Exception as exc:
                log.error("shutdown: stopping the master heartbeat failed: %s", exc)
            self._master_hb = None
        if self._own_bus:
            self.bus.shutdown()
        if held:
            raise held[0]

    @staticmethod
    def _run_steps(steps: Sequence[tuple[str, Callable[[], object]]], held: list[BaseException]) -> None:
        """Run every step whatever the others do: an error is logged; a Ctrl-C / SIGTERM
        (KeyboardInterrupt, SystemExit) is appended to ``held`` and the next step runs."""
        for what, fn in steps:
            try:
                fn()
            except Exception as exc:  # keep going: the remaining steps still make the robot safer
                log.error("shutdown: %s failed: %s", what, exc)
            except (KeyboardInterrupt, SystemExit) as exc:  # Ctrl-C / SIGTERM mid-shutdown: finish first
                log.error("shutdown: %s interrupted (%s); finishing the shutdown", what, type(exc).__name__)
                held.append(exc)

    def _pdo_stop_steps(self) -> list[tuple[str, Callable[[], object]]]:
        """Cyclic phase: the zero torque and its SYNC, then quick stop and disable voltage by PDO."""
        steps: list[tuple[str, Callable[[], object]]] = [
            ("zero torque, and the SYNC that applies it", self.zero_torque)
        ]
        for word, what in ((Cw.QUICK_STOP, "quick stop"), (Cw.DISABLE_VOLTAGE, "disable voltage")):
            for d, n in enumerate(self.node_ids):
                steps.append((f"{what} node {n}", lambda d=d, word=word: self.send_controlword(d, int(word))))
        return steps

    def _sdo_check_steps(self, alive: Sequence[int]) -> list[tuple[str, Callable[[], object]]]:
        """The same stop by confirmed SDO for the drives in ``alive`` (indices)."""
        steps: list[tuple[str, Callable[[], object]]] = []
        if alive:
            steps.append(("restart the notifier for SDO", self._start_notifier))
        for d in alive:
            drive = self.drives[d]
            steps.append((f"quick stop node {self.node_ids[d]} (SDO check)", drive.quick_stop))
            steps.append((f"disable voltage node {self.node_ids[d]} (SDO check)", drive.disable))
        return steps

    def _alive_drives(self) -> list[int]:
        """Drive indices that answer (set up, heartbeat not lost), for the shutdown's SDO check."""
        if not self.drives:
            return []
        # Nobody may have read the bus since the trial ended: take the heartbeats queued meanwhile
        # first, or every drive would look lost after a slow wind-down.
        for _ in range(10_000):  # bounded: a flooded bus must not hold the shutdown
            msg = self.bus.recv(timeout=0)
            if msg is None:
                break
            self._handle(msg, time.perf_counter())
        lost = set(self.lost_drives())
        alive = [d for d, n in enumerate(self.node_ids) if n not in lost]
        self._await_sdo_answers(alive)
        return alive

    def _await_sdo_answers(self, drives: Sequence[int] | None = None) -> None:
        """Before canopen's SDO client takes the channel back (the shutdown's SDO check,
        :meth:`end_cyclic`): let the answers to cyclic requests still on their way arrive first,
        each until its request's ``drives.sdo_timeout_s``. canopen empties its response queue only
        before it sends a request, so a read-back's answer arriving just after the first
        shutdown request would be taken as that request's answer (``SdoCommunicationError``, and
        the real answer then confuses the next request). ``drives``: the indices to wait for
        (default all; a drive whose heartbeat is lost would only run out its timeout)."""
        due = self._sdo_due
        wait = range(len(due)) if drives is None else drives
        while True:
            pending = [due[d] for d in wait if due[d] is not None]
            remaining = max(pending, default=0.0) - time.perf_counter()
            if not pending or remaining <= 0:
                break
            msg = self.bus.recv(remaining)
            if msg is None:
                break
            self._handle(msg, time.perf_counter())
        for d in range(len(due)):
            due[d] = None

    def __enter__(self) -> HMan:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()
