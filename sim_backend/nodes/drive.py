"""Emulated CiA 402 servo drive: a CANopen slave that plays the drive its EDS describes.

The object dictionary is the drive's own EDS (``drives.eds_file``, per node ``eds_file``): an
object or sub-index it lacks is an SDO abort (0x06020000 / 0x06090011) here as on the real drive,
and its device identity (0x1000, 0x1018) and power-on values are the EDS's. The parts, one job each:

* :mod:`.slave` — canopen's ``LocalNode`` as a drive's firmware (SDO server, NMT slave, EMCY), the
  only module that knows how canopen builds it;
* :mod:`.pdo` — the PDO engine (mapping and comm-parameter rules, RPDO apply at SYNC, TPDO send);
* :mod:`.heartbeat` — heartbeat producer (0x1017) and consumer (0x1016);
* :mod:`hman_driver.cia402` — the 402 state machine's tables, shared with the master;
* this module — the drive that wires them: modes (0 and 10, cyclic synchronous torque), the
  quick-stop and abort-connection option codes, CiA 301 error behaviour (0x1029), faults with EMCY,
  NMT states with boot-up, torque scaling and the bring-up behaviours of real drives (an STO input
  that is off, a fault at boot or one that a fault reset does not clear, a late boot-up, a drive
  leaving OPERATIONAL).

Objects the EDS may lack and what the drive does instead: no 0x6072 (max torque) → no clipping
object; no 0x6076 (rated torque) → per mille of the rated current (0x6075, or Nanotec's 0x203B:01)
times a torque constant; TPDO comm records without sub-index 5 → no event timer; no 0x608F → the
encoder resolution of the config; no 0x1029 → no NMT change on a heartbeat timeout. Refused, with
the EDS file and the object named, is only what the emulated physics cannot run without
(:data:`REQUIRED_OBJECTS`, and a torque reference).

The emulator core owns one bus and one ``canopen.Network(bus)`` without a notifier, and a single
thread that does, per received frame::

    if can_id == drive.sync_cob_id:                  # SYNC: one period of lockstep
        plant.step([d.torque_command_nm for d in drives])
        for d in drives:
            d.on_sync(t, feedback)                   # store the state at the end of the step
                                                     # (set_feedback), actuate this period's
                                                     # RPDOs, send TPDOs
    else:
        handled = False
        for d in drives:                             # a COB-ID may feed several drives
            handled |= d.handle_frame(can_id, data, timestamp)
        if not handled:
            network.notify(can_id, data, timestamp)  # SDO requests, NMT
    for d in drives:
        d.poll(time.monotonic())                     # heartbeats, boot-up, end of fault reactions

(:class:`sim_backend.Emulator` does the same with a dispatch table, CAN id → the drives'
:meth:`EmulatedDrive.rx_handlers`, rebuilt when :attr:`EmulatedDrive.on_rx_change` says, and
polls again at the same instant only when :meth:`EmulatedDrive.poll_due`.)

Timing: a synchronous RPDO (types 0..240, the torque) received in period k is actuated at the next
SYNC, as CiA 301 says, so in the loop above it drives the plant over period k+1, exactly the dead
time of a real drive. Call :meth:`EmulatedDrive.sync_actuate` for every drive before reading
``torque_command_nm`` to apply it already in the step ending at this SYNC. Like a real drive, it
keeps its last target torque 0x6071 across disable and enable and acts on it in CST as soon as it
is OPERATION ENABLED: only the master can zero it first.

All values crossing this API are SI and in the drive's own direction (``motor_sign`` is the
core's business, mirroring the master's façade). Only the emulator thread should call
:meth:`handle_frame`, :meth:`on_sync` and :meth:`poll`; :meth:`inject_fault` and
:meth:`set_feedback` may come from another thread. Velocity actual 0x606C is kept in rad/s and
converted to increments/s only when read by SDO, unless a TPDO maps it (then at every SYNC).
"""

from __future__ import annotations

import functools
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import canopen
from canopen import LocalNode
from canopen.nmt import NMT_STATES, NmtSlave
from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError

from hman_driver.cia402 import (
    MODE_CYCLIC_SYNC_TORQUE,
    DriveState,
    next_state,
    power_up,
    statusword_for,
)
from hman_driver.codecs.scaling import (
    permille_to_torque,
    rad_to_increments,
    rated_torque_to_wire,
    torque_to_permille,
)
from hman_driver.config import DriveNodeConfig, DrivesConfig
from hman_driver.drive_eds import has
from hman_driver.heartbeat import (
    NMT_CODES,
    NMT_INITIALISING,
    NMT_OPERATIONAL,
    NMT_PRE_OPERATIONAL,
    NMT_STOPPED,
)

from .heartbeat import HeartbeatConsumer, HeartbeatProducer
from .pdo import PdoChannel, PdoEngine, is_restricted_cob_id, value_key
from .slave import (
    ABORT_INVALID_VALUE,
    ABORT_READ_ONLY,
    ABORT_VALUE_TOO_LOW,
    SlaveNode,
    od_value,
)

__all__ = ["EmulatedDrive", "error_register_for", "is_restricted_cob_id"]


SUPPORTED_MODES = frozenset({0, MODE_CYCLIC_SYNC_TORQUE})

EMCY_HEARTBEAT = 0x8130  # life guard error or heartbeat error (a consumed heartbeat timed out)

#: What the emulated physics cannot run without: the state machine, the torque mode, the torque
#: set-point and the position it measures. An EDS lacking one is refused, naming it.
REQUIRED_OBJECTS = {
    0x6040: "controlword (the 402 state machine)",
    0x6041: "statusword (the 402 state machine)",
    0x6060: "modes of operation (cyclic synchronous torque)",
    0x6061: "modes of operation display (cyclic synchronous torque)",
    0x6064: "position actual value (the encoder feedback)",
    0x6071: "target torque (the torque set-point)",
}
# The drive's rated current, in mA, where 0x6076 is absent and torques are per mille of it:
# CiA 402's motor rated current, then Nanotec's nominal current (C5-E manual, 0x203B:01, as the
# fixture README cites it).
RATED_CURRENT_OBJECTS = ((0x6075, 0), (0x203B, 1))
# Power-on device type where the EDS declares none (maxon's EPOS4 EDS leaves 0x1000 to the
# device and we found no published value): profile 402, no additional information.
DEVICE_TYPE_FALLBACK = 0x00000192

# The statusword of each state, with the power stage's voltage (STO input on) and without.
_STATUSWORDS = {on: {s: statusword_for(s, voltage=on) for s in DriveState} for on in (True, False)}
# Objects derived from the drive's state: not writable, not even by local SDO access.
_DERIVED = (0x603F, 0x6041, 0x6061, 0x6064, 0x606C, 0x6077)
# Keys the drive's code reads every cycle, present even if the EDS lacks the object.
EMULATED_RATED_TORQUE_NM = 0.2  # the schema's default drives.rated_torque_nm
SUPPORTED_MODES_CST = 1 << 9  # 0x6502 bit 9: cyclic synchronous torque (CiA 402-2)
_INTERNAL = (0x1001, 0x603F, 0x6040, 0x6041, 0x6060, 0x6061, 0x6064, 0x606C, 0x6071, 0x6077)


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

    def on_write(self, index: int, data: bytes, **kwargs: object) -> None:
        pass  # 0x1017 is the drive's write callback's (it restarts the drive's producer)

    @property
    def state(self) -> str:
        """The drive's NMT state, as canopen names it."""
        return NMT_STATES[self._owner._nmt]

    @state.setter
    def state(self, new_state: str) -> None:
        NmtSlave.state.fset(self, new_state)  # canopen's name → command, then send_command

    def start_heartbeat(self, heartbeat_time_ms: int) -> None:
        self._owner._set_heartbeat_ms(heartbeat_time_ms)

    def stop_heartbeat(self) -> None:
        self._owner._set_heartbeat_ms(0)

    def update_heartbeat(self) -> None:
        pass  # poll() sends the current state


class EmulatedDrive:
    """One emulated HMan motor drive on ``network`` (a ``canopen.Network`` with a bus), playing
    the drive ``eds_path`` describes.

    ``boot=False`` leaves it powered off (no boot-up message) until :meth:`boot` is called.
    ``device_type`` overrides 0x1000 where the EDS declares no value. Where the EDS has no rated
    torque 0x6076, torques are per mille of the rated current: ``rated_current_a`` (default: the
    EDS's value of :data:`RATED_CURRENT_OBJECTS`) times ``torque_constant_nm_per_a`` (default: the
    one that makes ``drives_cfg.rated_torque_nm`` at rated current).

    Bring-up behaviours (fault injection): ``enable_input=False`` is an STO / enable input that is
    off, ``boot_fault`` an error code the drive boots with (FAULT, 0x603F, EMCY),
    ``fault_persists`` a fault that a fault reset does not clear, ``boot_delay_s`` a boot-up that
    comes that late, ``boot_on_reset_only`` a boot-up that comes only after an NMT reset node.
    All but ``enable_input`` (use :meth:`set_enable_input`) are attributes of the same name that
    may be set before :meth:`boot` (the emulator constructs its drives with ``boot=False``).
    """

    #: the drive's own time (heartbeat consumer, boot delay): monotonic seconds, or the emulator's
    #: lockstep time (:meth:`sim_backend.Emulator.lockstep`) when it runs flat out
    clock: Callable[[], float] = staticmethod(time.monotonic)
    #: called whenever the ids :meth:`handle_frame` takes change (a PDO or heartbeat-consumer
    #: configuration, reset communication): the emulator then rebuilds its dispatch table
    on_rx_change: Callable[[], None] = staticmethod(lambda: None)

    def __init__(
        self,
        network: canopen.Network,
        node_cfg: DriveNodeConfig,
        drives_cfg: DrivesConfig,
        eds_path: str | Path,
        *,
        boot: bool = True,
        device_type: int | None = None,
        rated_current_a: float | None = None,
        torque_constant_nm_per_a: float | None = None,
        enable_input: bool = True,
        boot_fault: int | None = None,
        fault_persists: bool = False,
        boot_delay_s: float = 0.0,
        boot_on_reset_only: bool = False,
    ) -> None:
        self.name = node_cfg.name
        self.node_id = node_cfg.node_id
        self.network = network
        self.eds_path = str(eds_path)
        self._cfg = drives_cfg
        scaling = drives_cfg.torque_for(node_cfg)
        # The emulated motor: the config's rated torque where it names one (else the drives' default
        # of the schema: a rated torque read from a real drive has to come from somewhere here).
        self._motor_rated_torque_nm = scaling.rated_torque_nm or EMULATED_RATED_TORQUE_NM
        if torque_constant_nm_per_a is None:
            torque_constant_nm_per_a = scaling.torque_constant_nm_per_a
        self._lock = threading.RLock()  # state-machine changes may come from two threads
        self._nmt = NMT_INITIALISING
        #: A cut cable: nothing goes out (PDOs, SDO answers, EMCY, heartbeat) and nothing comes
        #: in (RPDOs, SDO, NMT, SYNC); the drive keeps its last actuated torque.
        self.silent = False
        self.node = SlaveNode(
            self.node_id, self.eds_path, lambda nid, node: _DriveNmt(nid, node, self), self._sdo_allowed
        )
        od = self.node.object_dictionary
        self._check_required()

        # Live values of the process objects, the one copy PDOs and SDO share (key: value_key).
        self._v: dict[int, int] = {}
        self._state = DriveState.NOT_READY_TO_SWITCH_ON
        self._qs_option = 2
        self._abort_option = 1
        self._error_behaviour: int | None = None  # 0x1029:01; None: the EDS has no 0x1029
        self._inc_per_rev = drives_cfg.encoder_increments_per_rev
        self._sync_cob_id = 0x080
        self._t = 0.0  # simulated time of the last SYNC
        self._velocity_rad_s = 0.0  # velocity actual (0x606C) as last measured, in rad/s
        self._auto_pending = False  # a drive-side transition (fault reaction, quick stop) is due
        self._limit_key = 0x6072 if has(od, 0x6072) else None
        self._rated_key, self._rated_to_nm, self._rated_currents, self._rated_current_ma = (
            self._torque_reference(rated_current_a, torque_constant_nm_per_a)
        )
        self._fallback = self._identity_fallback(device_type)
        self._heartbeat = HeartbeatProducer(self.node_id)
        self._consumer = HeartbeatConsumer()
        #: Master heartbeats that timed out (for tests and the emulator's statistics).
        self.consumer_timeouts = 0
        self.rpdo_rejected_values = 0  # e.g. an unsupported mode in an RPDO (ignored)
        self.tx_errors = 0

        # Bring-up behaviours (see the class docstring); attributes, so a test may change them.
        self.enable_input = enable_input
        self.boot_fault = boot_fault
        self.fault_persists = fault_persists
        self.boot_on_reset_only = boot_on_reset_only
        self.boot_delay_s = boot_delay_s
        self._boot_at: float | None = None

        self._sdo_setters, self._pdo_setters = self._setters()
        self._pdo = PdoEngine(od, self._v, self._pdo_setters, self._send_msg, self._pdo_emcy)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        network.add_node(self.node)
        self._load_application_defaults()
        self._load_communication_defaults()
        if boot:
            self.boot()

    # ------------------------------------------------------------------ construction
    def _check_required(self) -> None:
        od = self.node.object_dictionary
        for index, what in REQUIRED_OBJECTS.items():
            if not has(od, index):
                raise ValueError(
                    f"EDS {self.eds_path} lacks object 0x{index:04X}, the {what}: "
                    "the emulated drive cannot run without it"
                )

    def _setters(self) -> tuple[dict[int, Callable[[int], None]], dict[int, Callable[[int], None]]]:
        """Handlers of the objects whose writes are more than a store, by value key: for SDO
        (raising SdoAbortedError refuses the write) and for RPDOs (which cannot be refused)."""
        sdo = {
            0x6040: self._on_controlword,
            0x6060: self._on_mode_sdo,
            0x6076: self._on_rated_torque,
            0x605A: self._on_quick_stop_option,
            0x6007: self._on_abort_option,
            0x1017: self._set_heartbeat_ms,
            0x1005: self._on_sync_cob_id,
            value_key(0x1029, 1): self._on_error_behaviour,
            **{value_key(0x1016, s): self._consumer_setter(s) for s in range(1, 128)},
            **dict.fromkeys(_DERIVED, self._read_only),
            **dict.fromkeys(self._rated_currents, self._on_rated_current),
        }
        pdo = {0x6040: self._on_controlword, 0x6060: self._on_mode_pdo}
        return sdo, pdo

    def _torque_reference(
        self, rated_current_a: float | None, kt: float | None
    ) -> tuple[int, float, tuple[int, ...], int]:
        """What a per-mille torque refers to: (value key, its factor to N·m, the rated-current
        keys, the power-on rated current in mA)."""
        od = self.node.object_dictionary
        if has(od, 0x6076):
            return 0x6076, 1e-3, (), 0  # mN·m
        keys = tuple(value_key(i, s) for i, s in RATED_CURRENT_OBJECTS if has(od, i, s))
        if rated_current_a is None:
            declared = [od_value(od, i, s) for i, s in RATED_CURRENT_OBJECTS if has(od, i, s)]
            declared = [ma for ma in declared if ma > 0]
            if not declared:
                raise ValueError(
                    f"EDS {self.eds_path} has no rated torque 0x6076 and no rated current "
                    "(0x6075, 0x203B:01) with a value: the emulated drive cannot scale its "
                    "per-mille torques; pass rated_current_a"
                )
            rated_current_a = declared[0] * 1e-3
        if kt is None:
            kt = self._motor_rated_torque_nm / rated_current_a
        key = keys[0] if keys else value_key(*RATED_CURRENT_OBJECTS[0])
        return key, kt * 1e-3, keys, round(rated_current_a * 1000.0)

    def _identity_fallback(self, device_type: int | None) -> dict[int, int]:
        """Values for identity objects the EDS declares without one: 0x1000 (``device_type``, which
        also overrides the EDS, or :data:`DEVICE_TYPE_FALLBACK`), 0x1018:01..03 from the EDS's
        [DeviceInfo] and serial number 0."""
        od = self.node.object_dictionary
        info = od.device_information
        out: dict[int, int] = {}
        if device_type is not None:
            out[0x1000] = device_type
        elif has(od, 0x1000) and od_value(od, 0x1000, 0, -1) == -1:
            out[0x1000] = DEVICE_TYPE_FALLBACK
        declared = ((1, info.vendor_number), (2, info.product_number), (3, info.revision_number), (4, 0))
        for sub, value in declared:
            if value is not None and has(od, 0x1018, sub) and od_value(od, 0x1018, sub, -1) == -1:
                out[value_key(0x1018, sub)] = value
        return out

    # ------------------------------------------------------------------ emulator thread API
    def handles(self, can_id: int) -> bool:
        """True if ``can_id`` is one of this drive's valid RPDO COB-IDs right now."""
        return can_id in self._pdo.rpdo_by_cob

    def handle_frame(self, can_id: int, data: bytes | bytearray, timestamp: float = 0.0) -> bool:
        """Process a frame if it is one of this drive's RPDOs (or a heartbeat it consumes);
        returns whether it was. RPDOs are applied only in OPERATIONAL (see :mod:`.pdo`)."""
        channels = self._pdo.rpdo_by_cob.get(can_id)
        if channels is not None:
            return self._take_rpdo(channels, data)
        if can_id in self._consumer.cob_ids:
            return self._take_heartbeat(can_id, data)
        return False

    def rx_handlers(self) -> dict[int, Callable[[bytes], bool]]:
        """The ids :meth:`handle_frame` takes now, each with what it runs for it (``data →
        handled``): the emulator's dispatch table, rebuilt whenever :attr:`on_rx_change` says."""
        out: dict[int, Callable[[bytes], bool]] = {
            cob: functools.partial(self._take_rpdo, channels) for cob, channels in self._pdo.rpdo_by_cob.items()
        }
        for cob in self._consumer.cob_ids:
            out.setdefault(cob, functools.partial(self._take_heartbeat, cob))
        return out

    def _take_rpdo(self, channels: tuple[PdoChannel, ...], data: bytes | bytearray) -> bool:
        if self._nmt == NMT_OPERATIONAL and not self.silent:
            self._pdo.receive(channels, data, self._t)
        return True

    def _take_heartbeat(self, can_id: int, data: bytes | bytearray) -> bool:
        if self.silent:
            return False
        self._consumer.received(can_id, self.clock())
        return True

    def sync_actuate(self) -> None:
        """Apply the synchronous RPDOs received since the last SYNC (CiA 301: actuate at SYNC).

        :meth:`on_sync` does this first anyway; call it separately to step the plant with the
        new torque before the TPDOs sample the feedback.
        """
        if self._pdo.pending:
            self._pdo.actuate()

    def on_sync(self, t: float, feedback: tuple[float, float, float] | None = None) -> int:
        """One SYNC at simulated time ``t`` (s): store ``feedback`` (position rad, velocity
        rad/s, torque N·m: :meth:`set_feedback`, one call less at every SYNC), actuate
        synchronous RPDOs, then send the TPDOs that are due. Returns the number of TPDOs sent."""
        if feedback is not None:  # set_feedback written out: a call less per drive and SYNC
            position_rad, velocity_rad_s, torque_nm = feedback
            v = self._v
            ipr = self._inc_per_rev
            v[0x6064] = rad_to_increments(position_rad, ipr)
            self._velocity_rad_s = velocity_rad_s
            if self._pdo.velocity_mapped:
                v[0x606C] = rad_to_increments(velocity_rad_s, ipr)
            v[0x6077] = torque_to_permille(torque_nm, v[self._rated_key] * self._rated_to_nm)
        if self.silent:
            return 0
        self._t = t
        if self._auto_pending:
            self._auto_transitions()
        if self._nmt != NMT_OPERATIONAL:
            return 0
        pdo = self._pdo
        if pdo.pending:
            pdo.actuate()
        return pdo.on_sync(t)

    def shift_time(self, seconds: float) -> None:
        """The drive's clock now reads ``seconds`` less for the same instant (back from lockstep
        time, :meth:`sim_backend.Emulator.wall_clock`): every time it scheduled moves with it."""
        self._heartbeat.next_due -= seconds
        self._consumer.age(seconds)
        if self._boot_at is not None:
            self._boot_at -= seconds

    def heartbeat_received(self, now: float, node_id: int | None = None) -> None:
        """The consumed heartbeat of ``node_id`` (default: every one watched) arrived at ``now``
        (monotonic s): watching starts or goes on, and a tripped consumer re-arms."""
        for cob in self._consumer.cob_ids:
            if node_id is None or cob == 0x700 + node_id:
                self._consumer.received(cob, now)

    def poll_due(self, now: float) -> bool:
        """Whether :meth:`poll` at ``now`` could do anything when a poll at this same ``now``
        already ran: a transition to finish, a boot-up or a heartbeat due (a producer restarted
        since sends at once). The heartbeat consumer never needs a second look at one instant:
        a silence cannot grow within it, and a heartbeat heard only ends one."""
        heartbeat = self._heartbeat
        return (
            self._auto_pending
            or (self._boot_at is not None and now >= self._boot_at)
            or bool(heartbeat.period_s and now >= heartbeat.next_due and self._nmt != NMT_INITIALISING)
        )

    def poll(self, now: float | None = None) -> None:
        """Housekeeping between frames: a late boot-up, the end of fault reactions and quick
        stops, the consumed heartbeats, and the heartbeat when due (``now``: wall-clock seconds,
        default ``time.monotonic()``)."""
        if self._auto_pending:
            self._auto_transitions()
        if now is None:
            now = self.clock()
        if self._boot_at is not None and now >= self._boot_at:
            self._boot_up(power_on=True)
        for node in self._consumer.timed_out(now):
            self._consumer_timeout(node)
        heartbeat = self._heartbeat
        if heartbeat.period_s and now >= heartbeat.next_due and self._nmt != NMT_INITIALISING:
            self._send_msg(heartbeat.take(now, self._nmt))

    # ------------------------------------------------------------------ plant coupling
    @property
    def torque_command_nm(self) -> float:
        """The torque the drive applies (N·m): last target torque 0x6071, clipped at 0x6072 (if the
        drive has it); zero unless OPERATION ENABLED in cyclic synchronous torque mode."""
        v = self._v
        if self._state is not DriveState.OPERATION_ENABLED or v[0x6061] != MODE_CYCLIC_SYNC_TORQUE:
            return 0.0
        permille = v[0x6071]
        if self._limit_key is not None:
            limit = v[self._limit_key]
            if permille > limit:
                permille = limit
            elif permille < -limit:
                permille = -limit
        return permille_to_torque(permille, v[self._rated_key] * self._rated_to_nm)

    @property
    def rated_torque_nm(self) -> float:
        """The torque 1000 ‰ stands for in this drive, now (0x6076, or rated current × kt)."""
        return self._v[self._rated_key] * self._rated_to_nm

    def set_feedback(self, position_rad: float, velocity_rad_s: float, torque_nm: float) -> None:
        """Store what the drive measures: 0x6064 (increments), 0x606C (increments/s), 0x6077 (‰)."""
        v = self._v
        ipr = self._inc_per_rev
        v[0x6064] = rad_to_increments(position_rad, ipr)
        self._velocity_rad_s = velocity_rad_s
        if self._pdo.velocity_mapped:  # else 0x606C is converted only when read (_on_read)
            v[0x606C] = rad_to_increments(velocity_rad_s, ipr)
        v[0x6077] = torque_to_permille(torque_nm, v[self._rated_key] * self._rated_to_nm)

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
            self._v[0x1001] = error_register_for(error_code)
            self._set_state(DriveState.FAULT_REACTION_ACTIVE)
            self._auto_pending = True
            self._emcy(error_code, self._v[0x1001], vendor)

    def set_enable_input(self, on: bool) -> None:
        """The STO / enable input. Off: the power stage has no voltage, so the drive cannot leave
        SWITCH ON DISABLED (CiA 402 transition 2 needs it) and, if it was further on, drops back
        to SWITCH ON DISABLED with the torque off at once (statusword bit 4 "voltage enabled"
        clear); no fault and no EMCY, as with a safety input that is simply not given."""
        with self._lock:
            self.enable_input = on
            if not on and self._state in (
                DriveState.READY_TO_SWITCH_ON,
                DriveState.SWITCHED_ON,
                DriveState.OPERATION_ENABLED,
                DriveState.QUICK_STOP_ACTIVE,
            ):
                self._state = DriveState.SWITCH_ON_DISABLED
            self._set_state(self._state)

    def clear_fault_cause(self) -> None:
        """The cause of a persisting fault is gone: the next fault reset clears it."""
        self.fault_persists = False

    def leave_operational(self, state: str = "PRE-OPERATIONAL") -> None:
        """The drive leaves NMT OPERATIONAL on its own (``state``: "PRE-OPERATIONAL" or
        "STOPPED"), as after an internal error: PDOs stop, the heartbeat reports it."""
        if state not in ("PRE-OPERATIONAL", "STOPPED"):
            raise ValueError(f"state {state!r}: expected 'PRE-OPERATIONAL' or 'STOPPED'")
        with self._lock:
            self._set_nmt(NMT_CODES[state])

    def boot(self) -> None:
        """Power on: the boot-up now, or ``boot_delay_s`` later (at a :meth:`poll`), or, with
        ``boot_on_reset_only``, not before an NMT reset node or communication."""
        with self._lock:
            self._set_nmt(NMT_INITIALISING)
            if self.boot_on_reset_only:
                self._boot_at = None
            elif self.boot_delay_s > 0:
                self._boot_at = self.clock() + self.boot_delay_s
            else:
                self._boot_up(power_on=True)

    def _boot_up(self, *, power_on: bool) -> None:
        """Boot-up message (0x700 + id, 0x00), then PRE-OPERATIONAL. ``power_on`` also runs the
        power state machine's transitions 0 and 1 (to SWITCH ON DISABLED); a drive with a
        ``boot_fault`` goes on to FAULT with its EMCY."""
        with self._lock:
            self._boot_at = None
            self._set_nmt(NMT_INITIALISING)
            if power_on:
                self._set_state(DriveState.NOT_READY_TO_SWITCH_ON)
            self._send(0x700 + self.node_id, b"\0")
            if power_on:
                self._set_state(power_up())
            self._set_nmt(NMT_PRE_OPERATIONAL)
            self._heartbeat.restart()  # first heartbeat at the next poll
            if power_on and self.boot_fault is not None:
                self.inject_fault(self.boot_fault)
                self._auto_transitions()  # found in FAULT by whoever looks after the boot-up

    def reset(self, application: bool = True) -> None:
        """NMT reset node (``application``: all objects to power-on values, power state machine
        restarted) or reset communication (0x1000-0x1FFF only), then boot."""
        with self._lock:
            if application:
                self._load_application_defaults()
            self._load_communication_defaults()
            self._boot_up(power_on=application or self._state is DriveState.NOT_READY_TO_SWITCH_ON)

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
        return frozenset(self._pdo.rpdo_by_cob)

    @property
    def tx_cob_ids(self) -> tuple[int, ...]:
        """COB-IDs of the valid TPDOs, in PDO number order."""
        return tuple(ch.cob_id for ch in self._pdo.tpdo_active)

    @property
    def config_version(self) -> int:
        """Bumped whenever the PDO configuration changes."""
        return self._pdo.config_version

    @property
    def rpdo_received(self) -> int:
        return self._pdo.rpdo_received

    @property
    def rpdo_length_errors(self) -> int:
        return self._pdo.rpdo_length_errors

    @property
    def tpdo_sent(self) -> int:
        return self._pdo.tpdo_sent

    @property
    def heartbeat_period_s(self) -> float:
        return self._heartbeat.period_s

    # ------------------------------------------------------------------ internals: 402
    def _set_state(self, state: DriveState) -> None:
        self._state = state
        self._v[0x6041] = _STATUSWORDS[self.enable_input][state]

    def _on_controlword(self, cw: int) -> None:
        with self._lock:
            v = self._v
            previous, v[0x6040] = v[0x6040], cw
            state = self._state
            if state is DriveState.FAULT:
                if cw & 0x80 and not previous & 0x80:  # transition 15 on the rising edge only
                    self._fault_reset()
                return
            new = next_state(state, cw)
            if new is state:
                return
            if state is DriveState.QUICK_STOP_ACTIVE and not 5 <= self._qs_option <= 8:
                return  # transition 16 exists only for quick-stop option codes 5..8
            if new is DriveState.READY_TO_SWITCH_ON and not self.enable_input:
                return  # transition 2 needs the power stage: the STO / enable input is off
            self._set_state(new)
            if new is DriveState.QUICK_STOP_ACTIVE and self._qs_option <= 4:
                self._auto_pending = True  # stop, then transition 12 to SWITCH ON DISABLED

    def _fault_reset(self) -> None:
        if self.fault_persists:  # the cause is still there: FAULT stays, the EMCY comes again
            self._emcy(self._v[0x603F], self._v[0x1001], b"")
            return
        self._v[0x603F] = 0
        self._v[0x1001] = 0
        self._emcy(0x0000, 0, b"")
        self._set_state(DriveState.SWITCH_ON_DISABLED)

    def _auto_transitions(self) -> None:
        with self._lock:
            self._auto_pending = False
            if self._state is DriveState.FAULT_REACTION_ACTIVE:
                self._set_state(DriveState.FAULT)  # transition 14
            elif self._state is DriveState.QUICK_STOP_ACTIVE and self._qs_option <= 4:
                # In torque mode the "ramp" is the torque going to zero: one step.
                self._set_state(DriveState.SWITCH_ON_DISABLED)  # transition 12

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

    def _on_rated_current(self, ma: int) -> None:
        if ma == 0:
            raise SdoAbortedError(ABORT_VALUE_TOO_LOW)
        for key in self._rated_currents:  # one quantity, however many objects show it
            self._v[key] = ma

    def _on_quick_stop_option(self, value: int) -> None:
        if not 0 <= value <= 8:
            raise SdoAbortedError(ABORT_INVALID_VALUE)
        self._qs_option = value

    def _on_abort_option(self, value: int) -> None:
        if not 0 <= value <= 3:  # negative codes are manufacturer-specific: this drive has none
            raise SdoAbortedError(ABORT_INVALID_VALUE)
        self._abort_option = value

    def _on_error_behaviour(self, value: int) -> None:
        # CiA 301 7.5.2.33: 0 pre-operational, 1 no state change, 2 stopped; 3..127 reserved,
        # 128..255 manufacturer-specific (this drive has none).
        if value > 2:
            raise SdoAbortedError(ABORT_INVALID_VALUE)
        self._error_behaviour = value

    def _consumer_setter(self, sub: int) -> Callable[[int], None]:
        def configure(value: int) -> None:
            with self._lock:
                self._consumer.configure(sub, value)
            self.on_rx_change()

        return configure

    def _consumer_timeout(self, node: int) -> None:
        """CiA 301 heartbeat event: the abort connection option (0x6007), EMCY 0x8130, then the
        error behaviour 0x1029:01 (the EMCY first: in STOPPED it could not go out)."""
        with self._lock:
            self.consumer_timeouts += 1
            master = bytes((node,))  # which node was lost
            option, state = self._abort_option, self._state
            if option == 1 and state is not DriveState.FAULT:
                self.inject_fault(EMCY_HEARTBEAT, master)  # state first, then the EMCY
            else:
                if option == 2 and state not in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
                    self._set_state(DriveState.SWITCH_ON_DISABLED)
                elif option == 3 and state is DriveState.OPERATION_ENABLED:
                    self._set_state(DriveState.QUICK_STOP_ACTIVE)
                    if self._qs_option <= 4:
                        self._auto_pending = True  # stop, then transition 12 to SWITCH ON DISABLED
                # The EMCY last: whoever hears it finds the drive already stopped.
                self._v[0x1001] |= 0x11  # generic + communication error
                self._emcy(EMCY_HEARTBEAT, self._v[0x1001], master)
            behaviour = self._error_behaviour
            if behaviour == 0 and self._nmt == NMT_OPERATIONAL:
                self._set_nmt(NMT_PRE_OPERATIONAL)
            elif behaviour == 2:
                self._set_nmt(NMT_STOPPED)

    def _on_sync_cob_id(self, value: int) -> None:
        # Bit 30 would make the drive a SYNC producer, which it is not.
        if value & 0xFFFFF800 or is_restricted_cob_id(value & 0x7FF):
            raise SdoAbortedError(ABORT_INVALID_VALUE)
        self._sync_cob_id = value & 0x7FF

    # ------------------------------------------------------------------ internals: NMT, EMCY
    def _sdo_allowed(self) -> bool:
        # CiA 301: in STOPPED only NMT (and the heartbeat) is alive; before boot-up nothing is.
        return self._nmt not in (NMT_STOPPED, NMT_INITIALISING) and not self.silent

    def _set_heartbeat_ms(self, ms: int) -> None:
        self._heartbeat.set_ms(ms)

    def _on_nmt_command(self, cmd: int) -> None:
        if self._nmt == NMT_INITIALISING and cmd not in (0x81, 0x82):
            return  # not booted: only a reset reaches it
        if cmd == 0x01:
            self._set_nmt(NMT_OPERATIONAL)
        elif cmd == 0x02:
            self._set_nmt(NMT_STOPPED)
        elif cmd == 0x80:
            self._set_nmt(NMT_PRE_OPERATIONAL)
        elif cmd == 0x81:
            self.boot_on_reset_only = False
            self.reset(application=True)
        elif cmd == 0x82:
            self.boot_on_reset_only = False
            self.reset(application=False)

    def _set_nmt(self, state: int) -> None:
        if state == NMT_OPERATIONAL and self._nmt != NMT_OPERATIONAL:
            self._pdo.restart()
        elif state != NMT_OPERATIONAL:
            self._pdo.drop_pending()
        self._nmt = state

    def _emcy(self, code: int, register: int, vendor: bytes) -> None:
        if self._nmt in (NMT_PRE_OPERATIONAL, NMT_OPERATIONAL) and not self.silent:
            try:
                self.node.emcy.send(code, register, vendor)
            except can.CanError:
                self.tx_errors += 1

    def _pdo_emcy(self, code: int, vendor: bytes) -> None:
        self._emcy(code, self._v[0x1001] | 0x11, vendor)

    def _send(self, can_id: int, data: bytes) -> None:
        self._send_msg(can.Message(arbitration_id=can_id, is_extended_id=False, data=data))

    def _send_msg(self, msg: can.Message) -> None:
        if self.silent:
            return
        # Without canopen's ``network.send_lock`` (a lock costs as much as the send here, and
        # this is every TPDO and heartbeat): the emulator calls the drive under its own lock,
        # which serialises its sends, and the buses it runs on (inline, python-can's virtual,
        # SocketCAN) take concurrent sends anyway.
        try:
            self.network.bus.send(msg)
        except can.CanError:
            self.tx_errors += 1  # a real drive loses the frame too; the master sees it missing

    def __repr__(self) -> str:
        return f"EmulatedDrive({self.name!r}, node {self.node_id}, {self.nmt_state}, {self._state.value})"

    # ------------------------------------------------------------------ internals: OD access
    def _on_read(self, index: int, subindex: int, od: ODVariable) -> int | None:
        key = value_key(index, subindex)
        if key == 0x606C and not self._pdo.velocity_mapped:  # kept in rad/s: see set_feedback
            return rad_to_increments(self._velocity_rad_s, self._inc_per_rev)
        value = self._v.get(key)
        if value is not None or index in self.node.data_store:
            return value  # None: LocalNode serves the stored value
        return self._fallback.get(key)  # None: LocalNode serves the EDS's value

    def _on_write(self, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        # Runs before LocalNode stores the bytes: raising SdoAbortedError rejects the write.
        key = value_key(index, subindex)
        setter = self._sdo_setters.get(key)
        if setter is not None:
            setter(od.decode_raw(data))
        elif self._pdo.owns(index):
            self._pdo.write(index, subindex, od.decode_raw(data))
            self._velocity_to_values()
            self.on_rx_change()
        elif key in self._v:
            self._v[key] = od.decode_raw(data)

    def _velocity_to_values(self) -> None:
        """A TPDO may map 0x606C now: its value as last measured, not as last converted (set_feedback
        converts it only while one does)."""
        if self._pdo.velocity_mapped:
            self._v[0x606C] = rad_to_increments(self._velocity_rad_s, self._inc_per_rev)

    @staticmethod
    def _read_only(value: int) -> None:
        raise SdoAbortedError(ABORT_READ_ONLY)

    def _load_application_defaults(self) -> None:
        """Power-on values of the application objects (0x2000 and up): EDS defaults, then the
        drive's hardware as the config describes it (rated torque, torque limit, encoder)."""
        store = self.node.data_store
        for index in [i for i in store if i >= 0x2000]:
            del store[index]
        od = self.node.object_dictionary
        v = self._v
        v.clear()  # the PDO engine holds this dict: clear, never rebind
        for entry in od.values():
            for var in (entry,) if isinstance(entry, ODVariable) else entry.subindices.values():
                if (var.pdo_mappable and var.index >= 0x2000) or var.index == 0x1001:
                    v[value_key(var.index, var.subindex)] = od_value(od, var.index, var.subindex)
        for key in _INTERNAL:
            v.setdefault(key, od_value(od, key))
        if self._rated_key == 0x6076:
            v[0x6076] = rated_torque_to_wire(self._motor_rated_torque_nm)
        else:
            for key in self._rated_currents:
                v[key] = self._rated_current_ma
            v.setdefault(self._rated_key, self._rated_current_ma)
        if self._limit_key is not None:
            v[0x6072] = self._cfg.max_torque_permille
        if has(od, 0x608F, 1):
            store[0x608F] = {1: od[0x608F][1].encode_raw(self._cfg.encoder_increments_per_rev)}
            if has(od, 0x608F, 2):
                store[0x608F][2] = od[0x608F][2].encode_raw(1)
            for sub in (1, 2):  # where the EDS maps it (the Nanotec's), the live value is the one read
                if value_key(0x608F, sub) in v:
                    v[value_key(0x608F, sub)] = self._cfg.encoder_increments_per_rev if sub == 1 else 1
        if has(od, 0x6502) and od_value(od, 0x6502, 0, -1) == -1:
            # The EDS declares 0x6502 without a value (the EPOS4's): the emulated drive reports the
            # one mode it emulates, cyclic synchronous torque (bit 9, CiA 402-2). Not the vendor's
            # word: that drive's real value is not in its EDS.
            if 0x6502 in v:  # mappable (the EPOS4's): the live value is the one read
                v[0x6502] = SUPPORTED_MODES_CST
            else:
                store[0x6502] = {0: od[0x6502].encode_raw(SUPPORTED_MODES_CST)}
        self._inc_per_rev = self._cfg.encoder_increments_per_rev
        self._qs_option = od_value(od, 0x605A, 0, 2)
        self._abort_option = od_value(od, 0x6007, 0, 1)
        self._auto_pending = False
        self._set_state(DriveState.NOT_READY_TO_SWITCH_ON)

    def _load_communication_defaults(self) -> None:
        """Communication objects (0x1000-0x1FFF) back to the EDS: PDOs, SYNC, heartbeat, error
        behaviour."""
        store = self.node.data_store
        for index in [i for i in store if 0x1000 <= i < 0x2000]:
            del store[index]
        od = self.node.object_dictionary
        self._v[0x1001] = 0
        self._sync_cob_id = od_value(od, 0x1005, 0, 0x80) & 0x7FF
        self._set_heartbeat_ms(od_value(od, 0x1017))
        self._consumer = HeartbeatConsumer()
        for sub in range(1, 128):
            if has(od, 0x1016, sub):
                self._consumer.configure(sub, od_value(od, 0x1016, sub))
        self._error_behaviour = od_value(od, 0x1029, 1) if has(od, 0x1029, 1) else None
        self._pdo.load_defaults(self.eds_path)
        self._velocity_to_values()
        self.on_rx_change()
