"""Emulated CiA 402 servo drive: a CANopen slave that any master can configure and run.

canopen's :class:`~canopen.LocalNode` provides the SDO server, the NMT slave and the EMCY producer
on the object dictionary of ``config/drive.eds``. What a real drive's firmware adds on top is here:

* the PDO engine: CiA 301 rules for rewriting 0x1400-0x1BFF over SDO (aborts on invalid
  mappings, COB-IDs or transmission types), RPDO reception with length checks (EMCY 0x8210 /
  0x8220), TPDOs on SYNC (type 1..240: every n-th SYNC, 0: on change at SYNC) and event-driven
  (254/255: on change, with inhibit time and event timer measured in *simulated* time);
* the 402 power state machine (:mod:`hman_driver.cia402`), modes of operation (only 0 and 10,
  cyclic synchronous torque), the quick-stop option code, faults with EMCY and fault reset;
* NMT states with boot-up message and a heartbeat producer driven by :meth:`EmulatedDrive.poll`.

The emulator core owns one bus and one ``canopen.Network(bus)`` without a notifier, and a single
thread that does, per received frame::

    if can_id == drive.sync_cob_id:                  # SYNC: one period of lockstep
        plant.step([d.torque_command_nm for d in drives])
        for d in drives:
            d.set_feedback(...)                      # the state at the end of the step
            d.on_sync(t)                             # actuate this period's RPDOs, send TPDOs
    else:
        handled = False
        for d in drives:                             # a COB-ID may feed several drives
            handled |= d.handle_frame(can_id, data, timestamp)
        if not handled:
            network.notify(can_id, data, timestamp)  # SDO requests, NMT
    for d in drives:
        d.poll(time.monotonic())                     # heartbeats, end of fault reactions

Timing: a synchronous RPDO (types 0..240, the torque) received in period k is actuated at the next
SYNC, as CiA 301 says, so in the loop above it drives the plant over period k+1, exactly the dead
time of a real drive. Call :meth:`EmulatedDrive.sync_actuate` for every drive before reading
``torque_command_nm`` to apply it already in the step ending at this SYNC (the x_{k+1} = f(x_k, u_k)
of the estimator's model, without the drive's dead time).

All values crossing this API are SI and in the drive's own direction (``motor_sign`` is the
core's business, mirroring the master's façade). Only the emulator thread should call
:meth:`handle_frame`, :meth:`on_sync` and :meth:`poll`; :meth:`inject_fault` and
:meth:`set_feedback` may come from another thread.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import canopen
from canopen import LocalNode
from canopen.nmt import NMT_STATES, NmtSlave
from canopen.objectdictionary import ODArray, ODVariable
from canopen.sdo import SdoAbortedError

from hman_driver.cia402 import (
    MODE_CYCLIC_SYNC_TORQUE,
    DriveState,
    next_state,
    power_up,
    statusword_for,
)
from hman_driver.codecs.objects import OBJECTS
from hman_driver.codecs.pdo import PdoCodec, decode_mapping_entry
from hman_driver.codecs.scaling import (
    permille_to_torque,
    rad_to_increments,
    rated_torque_to_wire,
    torque_to_permille,
)
from hman_driver.config import DriveNodeConfig, DrivesConfig

DEVICE_TYPE = 0x00020192  # CiA 402 servo drive

NMT_INITIALISING = 0
NMT_STOPPED = 4
NMT_OPERATIONAL = 5
NMT_PRE_OPERATIONAL = 127

SUPPORTED_MODES = frozenset({0, MODE_CYCLIC_SYNC_TORQUE})

# SDO abort codes (CiA 301 table 22), chosen as CANopenNode does for the same conditions.
ABORT_READ_ONLY = 0x06010002
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_LENGTH = 0x06040042
ABORT_NO_SUBINDEX = 0x06090011
ABORT_INVALID_VALUE = 0x06090030
ABORT_VALUE_TOO_LOW = 0x06090032

EMCY_PDO_LENGTH_SHORT = 0x8210  # PDO not processed due to length error
EMCY_PDO_LENGTH_LONG = 0x8220  # PDO length exceeded
EMCY_RPDO_TIMEOUT = 0x8250
EMCY_HEARTBEAT = 0x8130  # life guard error or heartbeat error (a consumed heartbeat timed out)

PDO_INVALID = 1 << 31
_EPS_S = 1e-9  # simulated times are sums of float periods: 10 x 0.001 may fall short of 0.01

# Objects the emulation needs in the object dictionary.
REQUIRED_OBJECTS = (
    0x1000, 0x1001, 0x1005, 0x1017,
    *range(0x1400, 0x1404), *range(0x1600, 0x1604), *range(0x1800, 0x1804), *range(0x1A00, 0x1A04),
    0x603F, 0x6040, 0x6041, 0x605A, 0x6060, 0x6061, 0x6064, 0x606C, 0x6071, 0x6072, 0x6076, 0x6077,
    0x608F,
)  # fmt: skip

# Objects derived from the drive's state: not writable, not even by local SDO access.
_DERIVED = (0x603F, 0x6041, 0x6061, 0x6064, 0x606C, 0x6077)


def is_restricted_cob_id(can_id: int) -> bool:
    """CiA 301 table 3: ids that no PDO, SYNC, EMCY or SDO may use (NMT, heartbeats, LSS …)."""
    return (
        can_id <= 0x7F
        or 0x101 <= can_id <= 0x180
        or 0x581 <= can_id <= 0x5FF
        or 0x601 <= can_id <= 0x67F
        or 0x6E0 <= can_id <= 0x6FF
        or can_id >= 0x701
    )


def error_register_for(code: int) -> int:
    """Error register 0x1001 bits for an error code (generic bit always set)."""
    reg = 0x01
    cls = code >> 12
    if cls == 0x2:
        reg |= 0x02  # current
    elif cls == 0x3:
        reg |= 0x04  # voltage
    elif cls == 0x4:
        reg |= 0x08  # temperature
    elif code & 0xFF00 in (0x8100, 0x8200):
        reg |= 0x10  # communication
    elif 0x8300 <= code < 0x8700:
        reg |= 0x20  # device profile: the 402 control loops
    elif code >= 0xFF00:
        reg |= 0x80
    return reg


class _Pdo:
    """One PDO channel as the drive's firmware holds it: the OD values, decoded once."""

    __slots__ = (
        "cob_id", "codec", "comm", "count", "entries", "event_ms", "event_s", "inhibit",
        "inhibit_s", "last_data", "last_rx_t", "last_t", "length_error", "mapping", "msg",
        "number", "objects", "pending", "plain", "rx", "size", "sync", "sync_count",
        "timed_out", "trans", "valid",
    )  # fmt: skip

    def __init__(self, rx: bool, number: int) -> None:
        self.rx = rx
        self.number = number
        self.comm = (0x1400 if rx else 0x1800) + number - 1
        self.mapping = self.comm + 0x200
        self.cob_id = 0
        self.valid = False
        self.trans = 255
        self.inhibit = 0  # 100 µs units
        self.event_ms = 0
        self.count = 0
        self.entries = [0] * 8
        self.codec: PdoCodec | None = None
        self.objects: tuple[int, ...] = ()
        self.size = 0
        self.plain = True  # no mapped object needs a handler: apply with one dict.update
        self.sync = False
        self.inhibit_s = 0.0
        self.event_s = 0.0
        self.msg: can.Message | None = None
        self.reset_runtime()

    def reset_runtime(self) -> None:
        self.last_data: bytes | None = None
        self.last_t = -math.inf
        self.sync_count = 0
        self.pending: bytes | None = None
        self.last_rx_t: float | None = None
        self.length_error = False
        self.timed_out = False

    @property
    def label(self) -> str:
        return f"{'R' if self.rx else 'T'}PDO{self.number}"


class _DriveNmt(NmtSlave):
    """NMT slave whose state and heartbeat belong to the :class:`EmulatedDrive`.

    canopen's ``NmtSlave`` produces heartbeats with a python-can periodic task (its own thread,
    wall-clock only) and sends no boot-up after a reset command; here the drive does both.
    """

    def __init__(self, node_id: int, local_node: LocalNode, owner: EmulatedDrive) -> None:
        super().__init__(node_id, local_node)
        self._owner = owner

    def on_command(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) >= 2 and data[1] in (0, self.id) and not self._owner.silent:
            self._owner._on_nmt_command(data[0])

    def send_command(self, code: int) -> None:  # local use: ``drive.node.nmt.state = ...``
        self._owner._on_nmt_command(code)

    def start_heartbeat(self, heartbeat_time_ms: int) -> None:
        self._owner._set_heartbeat_ms(heartbeat_time_ms)

    def stop_heartbeat(self) -> None:
        self._owner._set_heartbeat_ms(0)

    def update_heartbeat(self) -> None:
        pass  # poll() sends the current state


class _DriveNode(LocalNode):
    """LocalNode with the drive's NMT, stricter sub-index checks and no SDO while STOPPED."""

    def __init__(self, node_id: int, eds: str, owner: EmulatedDrive) -> None:
        super().__init__(node_id, eds)
        # Drop the NmtSlave write hook for 0x1017 (it would start a periodic task); the
        # drive's own write callback handles 0x1017.
        self._write_callbacks.clear()
        self._owner = owner
        self.nmt = _DriveNmt(self.id, self, owner)

    def associate_network(self, network: canopen.Network) -> None:
        super().associate_network(network)
        network.unsubscribe(self.sdo.rx_cobid, self.sdo.on_request)
        network.subscribe(self.sdo.rx_cobid, self._on_sdo_request)

    def remove_network(self) -> None:
        if self.has_network():
            # Hand the base class back the subscription it made, so it can remove it.
            self.network.unsubscribe(self.sdo.rx_cobid, self._on_sdo_request)
            self.network.subscribe(self.sdo.rx_cobid, self.sdo.on_request)
        super().remove_network()

    def _on_sdo_request(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self._owner._nmt == NMT_STOPPED or self._owner.silent:
            return  # CiA 301: in STOPPED only NMT (and the heartbeat) is alive
        self.sdo.on_request(can_id, data, timestamp)

    def _find_object(self, index: int, subindex: int) -> ODVariable:
        entry = self.object_dictionary.get(index)
        # canopen ignores the sub-index of a plain variable and invents array members on
        # access; a real drive aborts both.
        if isinstance(entry, ODVariable) and subindex != 0:
            raise SdoAbortedError(ABORT_NO_SUBINDEX)
        if isinstance(entry, ODArray) and subindex not in entry.subindices:
            raise SdoAbortedError(ABORT_NO_SUBINDEX)
        return super()._find_object(index, subindex)


class EmulatedDrive:
    """One emulated HMan motor drive on ``network`` (a ``canopen.Network`` with a bus).

    ``boot=False`` leaves it powered off (no boot-up message) until :meth:`boot` is called.
    """

    def __init__(
        self,
        network: canopen.Network,
        node_cfg: DriveNodeConfig,
        drives_cfg: DrivesConfig,
        eds_path: str | Path,
        *,
        boot: bool = True,
    ) -> None:
        self.name = node_cfg.name
        self.node_id = node_cfg.node_id
        self.network = network
        self._cfg = drives_cfg
        self._lock = threading.RLock()  # state-machine changes may come from two threads
        self.node = _DriveNode(self.node_id, str(eds_path), self)
        od = self.node.object_dictionary
        missing = [f"0x{i:04X}" for i in REQUIRED_OBJECTS if i not in od]
        if missing:
            raise ValueError(f"EDS {eds_path} lacks objects the drive needs: {', '.join(missing)}")

        # Live values of the process objects (sub-index 0), the one copy PDOs and SDO share.
        self._v: dict[int, int] = {}
        self._state = DriveState.NOT_READY_TO_SWITCH_ON
        self._sw = {s: statusword_for(s) for s in DriveState}
        self._nmt = NMT_INITIALISING
        self._error_register = 0
        self._qs_option = 2
        self._inc_per_rev = drives_cfg.encoder_increments_per_rev
        self._sync_cob_id = 0x080
        self._t = 0.0  # simulated time of the last SYNC
        self._auto_pending = False  # a drive-side transition (fault reaction, quick stop) is due
        self._hb_period_s = 0.0
        self._hb_next: float | None = None
        self._hb_msg = can.Message(arbitration_id=0x700 + self.node_id, is_extended_id=False, data=b"\0")
        # Heartbeat consumer (0x1016:01): the master's heartbeat COB-ID and time; watching starts
        # at the first heartbeat received (CiA 301), a timeout triggers 0x6007 once per silence.
        self._consumer_cob: int | None = None
        self._consumer_s = 0.0
        self._consumer_last: float | None = None  # monotonic s of the last one; None: not watching
        self._consumer_tripped = False
        self._last_poll: float | None = None
        self._abort_option = 1
        #: Master heartbeats that timed out (for tests and the emulator's statistics).
        self.consumer_timeouts = 0

        self._rpdos = [_Pdo(True, n) for n in range(1, 5)]
        self._tpdos = [_Pdo(False, n) for n in range(1, 5)]
        self._by_index = {i: ch for ch in (*self._rpdos, *self._tpdos) for i in (ch.comm, ch.mapping)}
        self._rpdo_by_cob: dict[int, tuple[_Pdo, ...]] = {}
        self._tpdo_active: tuple[_Pdo, ...] = ()
        self._rpdo_deadlines: tuple[_Pdo, ...] = ()
        self._pending: list[_Pdo] = []
        self.config_version = 0  # bumped whenever the PDO configuration changes
        #: A cut cable: nothing goes out (PDOs, SDO answers, EMCY, heartbeat) and nothing comes
        #: in (RPDOs, SDO, NMT, SYNC); the drive keeps its last actuated torque.
        self.silent = False

        #: Counters for tests and the emulator's statistics.
        self.rpdo_received = 0
        self.rpdo_length_errors = 0
        self.rpdo_rejected_values = 0  # e.g. an unsupported mode in an RPDO (ignored)
        self.tpdo_sent = 0
        self.tx_errors = 0

        store = self._store
        self._sdo_setters: dict[int, Callable[[int], None]] = {
            0x6040: self._on_controlword,
            0x6060: self._on_mode_sdo,
            0x6071: store(0x6071),
            0x6072: store(0x6072),
            0x6076: self._on_rated_torque,
            0x605A: self._on_quick_stop_option,
            0x6007: self._on_abort_option,
            0x1017: self._set_heartbeat_ms,
            0x1005: self._on_sync_cob_id,
            **dict.fromkeys(_DERIVED, self._read_only),
        }
        self._pdo_setters: dict[int, Callable[[int], None]] = {
            0x6040: self._on_controlword,
            0x6060: self._on_mode_pdo,
        }
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        network.add_node(self.node)
        self._load_application_defaults()
        self._load_communication_defaults()
        if boot:
            self.boot()

    # ------------------------------------------------------------------ emulator thread API
    def handles(self, can_id: int) -> bool:
        """True if ``can_id`` is one of this drive's valid RPDO COB-IDs right now."""
        return can_id in self._rpdo_by_cob

    def handle_frame(self, can_id: int, data: bytes | bytearray, timestamp: float = 0.0) -> bool:
        """Process a frame if it is one of this drive's RPDOs (or the heartbeat it consumes);
        returns whether it was.

        Applied only in OPERATIONAL: asynchronous RPDOs (type 254/255) at once, synchronous ones
        (0..240) at the next SYNC. A wrong length is counted and not applied; the first of a run
        of bad frames raises EMCY 0x8210 (too short) or 0x8220 (too long).
        """
        channels = self._rpdo_by_cob.get(can_id)
        if channels is None:
            if can_id == self._consumer_cob and not self.silent:
                self.heartbeat_received(time.monotonic())
                return True
            return False
        if self._nmt != NMT_OPERATIONAL or self.silent:
            return True
        n = len(data)
        for ch in channels:
            if n != ch.size:
                self.rpdo_length_errors += 1
                if not ch.length_error:
                    ch.length_error = True
                    code = EMCY_PDO_LENGTH_SHORT if n < ch.size else EMCY_PDO_LENGTH_LONG
                    self._emcy(code, self._error_register | 0x11, struct.pack("<BB", ch.number, n))
                continue
            ch.length_error = False
            ch.last_rx_t = self._t
            self.rpdo_received += 1
            if ch.sync:
                if ch.pending is None:
                    self._pending.append(ch)
                ch.pending = bytes(data)
            else:
                self._apply_rpdo(ch, data)
        return True

    def sync_actuate(self) -> None:
        """Apply the synchronous RPDOs received since the last SYNC (CiA 301: actuate at SYNC).

        :meth:`on_sync` does this first anyway; call it separately to step the plant with the
        new torque before the TPDOs sample the feedback.
        """
        pending = self._pending
        if pending:
            for ch in pending:
                data, ch.pending = ch.pending, None
                if data is not None:
                    self._apply_rpdo(ch, data)
            pending.clear()

    def on_sync(self, t: float) -> int:
        """One SYNC at simulated time ``t`` (s): actuate synchronous RPDOs, then send the TPDOs
        that are due. Returns the number of TPDOs sent."""
        if self.silent:
            return 0
        self._t = t
        if self._auto_pending:
            self._auto_transitions()
        if self._nmt != NMT_OPERATIONAL:
            return 0
        if self._pending:
            self.sync_actuate()
        v = self._v
        sent = 0
        for ch in self._tpdo_active:
            tt = ch.trans
            if 0 < tt <= 240:
                ch.sync_count += 1
                if ch.sync_count < tt:
                    continue
                ch.sync_count = 0
                data = ch.codec.pack(*[v[i] for i in ch.objects])
            else:
                data = ch.codec.pack(*[v[i] for i in ch.objects])
                if tt == 0:  # acyclic synchronous: at SYNC, when something changed
                    if data == ch.last_data:
                        continue
                elif data != ch.last_data:  # event-driven: a change, unless inhibited
                    if t - ch.last_t < ch.inhibit_s - _EPS_S:
                        continue  # still differs at a later SYNC, so it goes out then
                elif not ch.event_s or t - ch.last_t < ch.event_s - _EPS_S:
                    continue
            msg = ch.msg
            msg.data = data
            self._send_msg(msg)
            ch.last_data = data
            ch.last_t = t
            sent += 1
        self.tpdo_sent += sent
        for ch in self._rpdo_deadlines:
            last = ch.last_rx_t
            if last is not None and not ch.timed_out and t - last > ch.event_s + _EPS_S:
                ch.timed_out = True  # reported once per silence; monitoring restarts on reception
                self._emcy(EMCY_RPDO_TIMEOUT, self._error_register | 0x11, bytes((ch.number,)))
        return sent

    def heartbeat_received(self, now: float) -> None:
        """The consumed (master's) heartbeat arrived at ``now`` (monotonic s): watching starts or
        goes on, and a tripped consumer re-arms."""
        self._consumer_last = now
        self._consumer_tripped = False

    def poll(self, now: float | None = None) -> None:
        """Housekeeping between frames: finish fault reactions and quick stops, watch the consumed
        heartbeat, and send the heartbeat when due (``now``: wall-clock seconds, default
        ``time.monotonic()``)."""
        if self._auto_pending:
            self._auto_transitions()
        if now is None:
            now = time.monotonic()
        last, prev = self._consumer_last, self._last_poll
        self._last_poll = now
        if last is not None and not self._consumer_tripped:
            if prev is not None and now - prev > 0.5 * self._consumer_s:
                # The emulator itself did not run (its thread starved of the GIL, the host busy,
                # nobody polling an inline bus): a drive's firmware never pauses, so that time is
                # not the master's silence. The heartbeat may also be queued behind this poll.
                last = self._consumer_last = last + (now - prev)
            if now - last > self._consumer_s:
                self._consumer_timeout()
        period = self._hb_period_s
        if period and self._nmt != NMT_INITIALISING:
            due = self._hb_next
            if due is None or now >= due:
                msg = self._hb_msg
                msg.data = bytes((self._nmt,))
                self._send_msg(msg)
                # Keep the phase unless we fell a whole period behind (a stalled thread).
                self._hb_next = now + period if due is None or now - due >= period else due + period

    # ------------------------------------------------------------------ plant coupling
    @property
    def torque_command_nm(self) -> float:
        """The torque the drive applies (N·m): last target torque 0x6071, clipped at 0x6072;
        zero unless OPERATION ENABLED in cyclic synchronous torque mode."""
        v = self._v
        if self._state is not DriveState.OPERATION_ENABLED or v[0x6061] != MODE_CYCLIC_SYNC_TORQUE:
            return 0.0
        permille, limit = v[0x6071], v[0x6072]
        if permille > limit:
            permille = limit
        elif permille < -limit:
            permille = -limit
        return permille_to_torque(permille, v[0x6076] * 1e-3)

    def set_feedback(self, position_rad: float, velocity_rad_s: float, torque_nm: float) -> None:
        """Store what the drive measures: 0x6064 (increments), 0x606C (increments/s), 0x6077 (‰)."""
        v = self._v
        ipr = self._inc_per_rev
        v[0x6064] = rad_to_increments(position_rad, ipr)
        v[0x606C] = rad_to_increments(velocity_rad_s, ipr)
        v[0x6077] = torque_to_permille(torque_nm, v[0x6076] * 1e-3)

    # ------------------------------------------------------------------ faults, NMT, state
    def inject_fault(self, error_code: int = 0x2310, vendor: bytes = b"") -> None:
        """Raise a drive fault: FAULT REACTION ACTIVE now (EMCY sent, 0x603F set), FAULT at the
        next :meth:`poll` or :meth:`on_sync` (the reaction takes one step)."""
        if not 0x1000 <= error_code <= 0xFFFF:
            raise ValueError(f"error code 0x{error_code:04X} is not an error (0x1000..0xFFFF)")
        if len(vendor) > 5:
            raise ValueError("at most 5 manufacturer-specific bytes fit in an EMCY frame")
        with self._lock:
            self._v[0x603F] = error_code
            self._error_register = error_register_for(error_code)
            self._set_state(DriveState.FAULT_REACTION_ACTIVE)
            self._auto_pending = True
            self._emcy(error_code, self._error_register, vendor)

    def boot(self, *, power_on: bool = True) -> None:
        """Boot-up message (0x700 + id, 0x00), then PRE-OPERATIONAL. ``power_on`` also runs the
        power state machine's transitions 0 and 1 (to SWITCH ON DISABLED)."""
        with self._lock:
            self._set_nmt(NMT_INITIALISING)
            if power_on:
                self._set_state(DriveState.NOT_READY_TO_SWITCH_ON)
            self._send(0x700 + self.node_id, b"\0")
            if power_on:
                self._set_state(power_up())
            self._set_nmt(NMT_PRE_OPERATIONAL)
            self._hb_next = None  # first heartbeat at the next poll

    def reset(self, application: bool = True) -> None:
        """NMT reset node (``application``: all objects to power-on values, power state machine
        restarted) or reset communication (0x1000-0x1FFF only), then boot."""
        with self._lock:
            if application:
                self._load_application_defaults()
            self._load_communication_defaults()
            self.boot(power_on=application)

    def close(self) -> None:
        """Take the drive off the network (its SDO server and NMT slave stop listening)."""
        if self.node_id in self.network:
            del self.network[self.node_id]

    @property
    def state(self) -> DriveState:
        return self._state

    @property
    def statusword(self) -> int:
        return self._v[0x6041]

    @property
    def error_code(self) -> int:
        return self._v[0x603F]

    @property
    def mode_display(self) -> int:
        return self._v[0x6061]

    @property
    def nmt_state(self) -> str:
        return NMT_STATES[self._nmt]

    @property
    def sync_cob_id(self) -> int:
        """The SYNC COB-ID this drive listens to (0x1005)."""
        return self._sync_cob_id

    @property
    def rx_cob_ids(self) -> frozenset[int]:
        """The COB-IDs :meth:`handle_frame` takes (valid RPDOs); see :attr:`config_version`."""
        return frozenset(self._rpdo_by_cob)

    @property
    def tx_cob_ids(self) -> tuple[int, ...]:
        """COB-IDs of the valid TPDOs, in PDO number order."""
        return tuple(ch.cob_id for ch in self._tpdo_active)

    @property
    def heartbeat_period_s(self) -> float:
        return self._hb_period_s

    # ------------------------------------------------------------------ internals: OD access
    def _on_read(self, index: int, subindex: int, od: ODVariable) -> int | None:
        if subindex == 0:
            value = self._v.get(index)
            if value is not None:
                return value
            if index == 0x1001:
                return self._error_register
        return None  # LocalNode falls back to the stored value or the EDS default

    def _on_write(self, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        # Runs before LocalNode stores the bytes: raising SdoAbortedError rejects the write.
        if subindex == 0:
            setter = self._sdo_setters.get(index)
            if setter is not None:
                setter(od.decode_raw(data))
                return
        elif index == 0x1016 and subindex == 1:
            self._on_consumer_heartbeat(od.decode_raw(data))
            return
        ch = self._by_index.get(index)
        if ch is not None:
            self._write_pdo_param(ch, index == ch.comm, subindex, od.decode_raw(data))

    def _store(self, index: int) -> Callable[[int], None]:
        v = self._v

        def store(value: int) -> None:
            v[index] = value

        return store

    @staticmethod
    def _read_only(value: int) -> None:
        raise SdoAbortedError(ABORT_READ_ONLY)

    def _od_default(self, index: int, subindex: int = 0) -> int:
        entry = self.node.object_dictionary[index]
        var = entry if isinstance(entry, ODVariable) else entry[subindex]
        value = var.value if var.value is not None else var.default
        return int(value or 0)

    def _load_application_defaults(self) -> None:
        """Power-on values of the application objects (0x2000 and up): EDS defaults, then the
        drive's hardware as the config describes it (rated torque, torque limit, encoder)."""
        store = self.node.data_store
        for index in [i for i in store if i >= 0x2000]:
            del store[index]
        od = self.node.object_dictionary
        self._v = v = {i: self._od_default(i) for i in OBJECTS if i in od}
        v[0x6076] = rated_torque_to_wire(self._cfg.rated_torque_nm)
        v[0x6072] = self._cfg.max_torque_permille
        enc = od[0x608F]
        store[0x608F] = {
            1: enc[1].encode_raw(self._cfg.encoder_increments_per_rev),
            2: enc[2].encode_raw(1),
        }
        self._inc_per_rev = self._cfg.encoder_increments_per_rev
        self._qs_option = self._od_default(0x605A)
        self._abort_option = self._od_default(0x6007) if 0x6007 in od else 1
        self._error_register = 0
        self._auto_pending = False
        self._state = DriveState.NOT_READY_TO_SWITCH_ON
        v[0x6041] = self._sw[self._state]
        # Rebind the closures that captured the old dict.
        self._sdo_setters[0x6071] = self._store(0x6071)
        self._sdo_setters[0x6072] = self._store(0x6072)

    def _load_communication_defaults(self) -> None:
        """Communication objects (0x1000-0x1FFF) back to the EDS: PDOs, SYNC, heartbeat."""
        store = self.node.data_store
        for index in [i for i in store if 0x1000 <= i < 0x2000]:
            del store[index]
        self._sync_cob_id = self._od_default(0x1005) & 0x7FF
        self._set_heartbeat_ms(self._od_default(0x1017))
        od = self.node.object_dictionary
        self._on_consumer_heartbeat(self._od_default(0x1016, 1) if 0x1016 in od else 0)
        for ch in (*self._rpdos, *self._tpdos):
            raw = self._od_default(ch.comm, 1)
            ch.valid = not raw & PDO_INVALID
            ch.cob_id = raw & 0x7FF
            ch.trans = self._od_default(ch.comm, 2)
            ch.inhibit = self._od_default(ch.comm, 3)
            ch.event_ms = self._od_default(ch.comm, 5)
            ch.entries = [self._od_default(ch.mapping, k) for k in range(1, 9)]
            count = self._od_default(ch.mapping, 0)
            try:
                objects = self._validate_mapping(ch, count)
            except SdoAbortedError as exc:
                raise ValueError(f"EDS default mapping of {ch.label} is invalid: {exc}") from None
            ch.count = count
            self._set_codec(ch, objects)
            ch.reset_runtime()
        self._pending.clear()
        self._rebuild()

    # ------------------------------------------------------------------ internals: PDO config
    def _write_pdo_param(self, ch: _Pdo, comm: bool, sub: int, value: int) -> None:
        """CiA 301 7.5.2.35-38 as a drive enforces it; raises SdoAbortedError to refuse."""
        if comm:
            if sub == 1:
                can_id = value & 0x7FF
                valid = not value & PDO_INVALID
                if value & 0x3FFFF800:  # 29-bit ids and reserved bits
                    raise SdoAbortedError(ABORT_INVALID_VALUE)
                if valid and (
                    (ch.valid and can_id != ch.cob_id)  # an existing PDO keeps its CAN-ID
                    or is_restricted_cob_id(can_id)
                    or ch.count == 0  # map first, then make valid
                ):
                    raise SdoAbortedError(ABORT_INVALID_VALUE)
                if valid and not ch.valid:
                    ch.reset_runtime()
                ch.cob_id, ch.valid = can_id, valid
            elif sub == 2:
                if 240 < value < 254:  # 241-251 reserved; 252/253 (RTR only) not supported
                    raise SdoAbortedError(ABORT_INVALID_VALUE)
                ch.trans = value
                ch.sync_count = 0
            elif sub == 3:
                if ch.valid and not ch.rx:  # may not change while the TPDO exists
                    raise SdoAbortedError(ABORT_INVALID_VALUE)
                ch.inhibit = value
            elif sub == 5:
                ch.event_ms = value
                ch.timed_out = False
            else:
                raise SdoAbortedError(ABORT_READ_ONLY)
        else:
            if ch.valid:  # the mapping of an existing PDO is fixed
                raise SdoAbortedError(ABORT_INVALID_VALUE)
            if sub == 0:
                objects = self._validate_mapping(ch, value)
                ch.count = value
                self._set_codec(ch, objects)
            else:
                if ch.count != 0:  # entries change only while the mapping is disabled
                    raise SdoAbortedError(ABORT_INVALID_VALUE)
                if value != 0:
                    self._check_entry(ch, value)
                ch.entries[sub - 1] = value
        self._rebuild()

    def _check_entry(self, ch: _Pdo, entry: int) -> int:
        """The object index of a mapping entry, if this drive can map it in ``ch``."""
        index, sub, bits = decode_mapping_entry(entry)
        spec = OBJECTS.get(index)
        var = self.node.object_dictionary.get(index)
        if (
            spec is None
            or not isinstance(var, ODVariable)
            or sub != 0
            or not var.pdo_mappable
            or bits != spec.bits  # whole objects only
            or not (var.writable if ch.rx else var.readable)
        ):
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)
        return index

    def _validate_mapping(self, ch: _Pdo, count: int) -> list[int]:
        if count > 8:
            raise SdoAbortedError(ABORT_INVALID_VALUE)
        objects = [self._check_entry(ch, e) if e else -1 for e in ch.entries[:count]]
        if -1 in objects:
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)
        if sum(OBJECTS[i].bits for i in objects) > 64:
            raise SdoAbortedError(ABORT_PDO_LENGTH)
        return objects

    def _set_codec(self, ch: _Pdo, objects: list[int]) -> None:
        ch.codec = PdoCodec(objects) if objects else None
        ch.objects = tuple(objects)
        ch.size = ch.codec.size if ch.codec else 0
        ch.plain = not any(i in self._pdo_setters for i in objects)

    def _rebuild(self) -> None:
        """Re-derive the hot-path tables after any PDO configuration change."""
        by_cob: dict[int, list[_Pdo]] = {}
        for ch in self._rpdos:
            ch.sync = ch.trans <= 240
            ch.event_s = ch.event_ms * 1e-3
            if ch.valid and ch.count:
                by_cob.setdefault(ch.cob_id, []).append(ch)
        self._rpdo_by_cob = {cob: tuple(chs) for cob, chs in by_cob.items()}
        self._rpdo_deadlines = tuple(ch for ch in self._rpdos if ch.valid and ch.count and ch.event_ms)
        for ch in self._tpdos:
            ch.inhibit_s = ch.inhibit * 1e-4
            ch.event_s = ch.event_ms * 1e-3
            if ch.valid and ch.count:
                ch.msg = can.Message(arbitration_id=ch.cob_id, is_extended_id=False, data=bytes(ch.size))
        self._tpdo_active = tuple(ch for ch in self._tpdos if ch.valid and ch.count)
        live = {ch for chs in self._rpdo_by_cob.values() for ch in chs}
        for ch in self._pending:
            if ch not in live or not ch.sync:
                ch.pending = None
        self._pending = [ch for ch in self._pending if ch.pending is not None]
        self.config_version += 1

    def _apply_rpdo(self, ch: _Pdo, data: bytes | bytearray) -> None:
        values = ch.codec.unpack(data)
        if ch.plain:
            self._v.update(zip(ch.objects, values, strict=True))
            return
        setters, v = self._pdo_setters, self._v
        for index, value in zip(ch.objects, values, strict=True):
            setter = setters.get(index)
            if setter is None:
                v[index] = value
            else:
                setter(value)

    # ------------------------------------------------------------------ internals: 402
    def _set_state(self, state: DriveState) -> None:
        self._state = state
        self._v[0x6041] = self._sw[state]

    def _on_controlword(self, cw: int) -> None:
        with self._lock:
            v = self._v
            previous, v[0x6040] = v[0x6040], cw
            state = self._state
            if state is DriveState.FAULT:
                if cw & 0x80 and not previous & 0x80:  # transition 15 on the rising edge only
                    self._clear_fault()
                    self._set_state(DriveState.SWITCH_ON_DISABLED)
                return
            new = next_state(state, cw)
            if new is state:
                return
            if state is DriveState.QUICK_STOP_ACTIVE and not 5 <= self._qs_option <= 8:
                return  # transition 16 exists only for quick-stop option codes 5..8
            self._set_state(new)
            if new is DriveState.QUICK_STOP_ACTIVE and self._qs_option <= 4:
                self._auto_pending = True  # stop, then transition 12 to SWITCH ON DISABLED

    def _auto_transitions(self) -> None:
        with self._lock:
            self._auto_pending = False
            if self._state is DriveState.FAULT_REACTION_ACTIVE:
                self._set_state(DriveState.FAULT)  # transition 14
            elif self._state is DriveState.QUICK_STOP_ACTIVE and self._qs_option <= 4:
                # In torque mode the "ramp" is the torque going to zero: one step.
                self._set_state(DriveState.SWITCH_ON_DISABLED)  # transition 12

    def _clear_fault(self) -> None:
        self._v[0x603F] = 0
        self._error_register = 0
        self._emcy(0x0000, 0, b"")

    def _set_mode(self, mode: int) -> None:
        self._v[0x6060] = mode
        self._v[0x6061] = mode  # mode switches take effect at once in this drive

    def _on_mode_sdo(self, mode: int) -> None:
        if mode not in SUPPORTED_MODES:
            raise SdoAbortedError(ABORT_INVALID_VALUE)
        self._set_mode(mode)

    def _on_mode_pdo(self, mode: int) -> None:
        if mode in SUPPORTED_MODES:
            self._set_mode(mode)
        else:
            self.rpdo_rejected_values += 1  # a PDO cannot be refused: ignore it, keep the mode

    def _on_rated_torque(self, value: int) -> None:
        if value == 0:
            raise SdoAbortedError(ABORT_VALUE_TOO_LOW)
        self._v[0x6076] = value

    def _on_quick_stop_option(self, value: int) -> None:
        if not 0 <= value <= 8:
            raise SdoAbortedError(ABORT_INVALID_VALUE)
        self._qs_option = value

    def _on_abort_option(self, value: int) -> None:
        if not 0 <= value <= 3:  # negative codes are manufacturer-specific: this drive has none
            raise SdoAbortedError(ABORT_INVALID_VALUE)
        self._abort_option = value

    def _on_consumer_heartbeat(self, value: int) -> None:
        node, ms = (value >> 16) & 0xFF, value & 0xFFFF
        if value & 0xFF000000 or (ms and not 1 <= node <= 127):
            raise SdoAbortedError(ABORT_INVALID_VALUE)
        with self._lock:
            self._consumer_cob = 0x700 + node if ms else None
            self._consumer_s = ms * 1e-3
            self._consumer_last = None  # watching starts with the next heartbeat received
            self._consumer_tripped = False

    def _consumer_timeout(self) -> None:
        """CiA 301 heartbeat event: EMCY 0x8130, then the abort connection option (0x6007)."""
        with self._lock:
            self._consumer_tripped = True
            self.consumer_timeouts += 1
            master = bytes(((self._consumer_cob or 0x700) - 0x700,))  # which node was lost
            option, state = self._abort_option, self._state
            if option == 1 and state is not DriveState.FAULT:
                self.inject_fault(EMCY_HEARTBEAT, master)  # state first, then the EMCY
                return
            if option == 2 and state not in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
                self._set_state(DriveState.SWITCH_ON_DISABLED)
            elif option == 3 and state is DriveState.OPERATION_ENABLED:
                self._set_state(DriveState.QUICK_STOP_ACTIVE)
                if self._qs_option <= 4:
                    self._auto_pending = True  # stop, then transition 12 to SWITCH ON DISABLED
            # The EMCY last: whoever hears it finds the drive already stopped.
            self._error_register |= 0x11  # generic + communication error
            self._emcy(EMCY_HEARTBEAT, self._error_register, master)

    def _on_sync_cob_id(self, value: int) -> None:
        # Bit 30 would make the drive a SYNC producer, which it is not.
        if value & 0xFFFFF800 or is_restricted_cob_id(value & 0x7FF):
            raise SdoAbortedError(ABORT_INVALID_VALUE)
        self._sync_cob_id = value & 0x7FF

    # ------------------------------------------------------------------ internals: NMT, EMCY
    def _set_heartbeat_ms(self, ms: int) -> None:
        self._hb_period_s = ms * 1e-3
        self._hb_next = None  # the producer (re)starts with a heartbeat at the next poll

    def _on_nmt_command(self, cmd: int) -> None:
        if cmd == 0x01:
            self._set_nmt(NMT_OPERATIONAL)
        elif cmd == 0x02:
            self._set_nmt(NMT_STOPPED)
        elif cmd == 0x80:
            self._set_nmt(NMT_PRE_OPERATIONAL)
        elif cmd == 0x81:
            self.reset(application=True)
        elif cmd == 0x82:
            self.reset(application=False)

    def _set_nmt(self, state: int) -> None:
        if state == NMT_OPERATIONAL and self._nmt != NMT_OPERATIONAL:
            # Fresh start of the PDO service: event TPDOs go out at the first SYNC.
            for ch in (*self._rpdos, *self._tpdos):
                ch.reset_runtime()
            self._pending.clear()
        elif state != NMT_OPERATIONAL:
            for ch in self._pending:
                ch.pending = None
            self._pending.clear()
        self._nmt = state
        self.node.nmt._state = state  # keep canopen's view (node.nmt.state) in step

    def _emcy(self, code: int, register: int, vendor: bytes) -> None:
        if self._nmt in (NMT_PRE_OPERATIONAL, NMT_OPERATIONAL) and not self.silent:
            try:
                self.node.emcy.send(code, register, vendor)
            except can.CanError:
                self.tx_errors += 1

    def _send(self, can_id: int, data: bytes) -> None:
        self._send_msg(can.Message(arbitration_id=can_id, is_extended_id=False, data=data))

    def _send_msg(self, msg: can.Message) -> None:
        if self.silent:
            return
        network = self.network
        try:
            with network.send_lock:
                network.bus.send(msg)
        except can.CanError:
            self.tx_errors += 1  # a real drive loses the frame too; the master sees it missing

    def __repr__(self) -> str:
        return f"EmulatedDrive({self.name!r}, node {self.node_id}, {self.nmt_state}, {self._state.value})"
