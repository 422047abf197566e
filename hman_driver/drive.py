"""Master-side client of one CiA 402 drive: configuration, NMT and the power state machine by SDO.

The 1 kHz path is not here: the robot façade sends raw frames with the pre-built codecs that
:attr:`Cia402Drive.pdos` describes after :meth:`Cia402Drive.configure`. Everything in this
module blocks (SDO round trips) and runs while the network's notifier is running.

The client's object dictionary is the node's own EDS (``drives.eds_file_for(node)``): the set-up
writes only what that EDS declares (:mod:`hman_driver.drive_eds` decides, before any SDO, what
is required, what is skipped and what is used instead).

Errors name the drive (name and node id) and what failed: :class:`DriveSdoError` carries the
object index:subindex and the abort code with its CiA 301 text, :class:`DriveTimeoutError` says
what was awaited, :class:`DriveFaultError` the drive's error code (0x603F) and last EMCY,
:class:`DriveConfigError` the object and what it is needed for.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError, SdoVariable

from .cia402 import (
    ABORT_CONNECTION_CODES,
    MODE_CYCLIC_SYNC_TORQUE,
    PATH_TO_ENABLED,
    Command,
    DriveState,
    decode_state,
    next_state,
)
from .codecs.pdo import PdoCodec
from .codecs.scaling import (
    increments_to_rad,
    milliamps_to_amps,
    rated_torque_from_wire,
    rated_torque_to_wire,
    torque_per_thousand_from_current,
)
from .config import DriveNodeConfig, DrivesConfig, PdoConfig, resolve
from .drive_eds import (
    SUPPORTED_MODES_CST_BIT,
    EdsRefusal,
    Skipped,
    find,
    plan_configuration,
    rated_current_object,
    shared_od,
)
from .drive_errors import DriveConfigError, DriveError, DriveFaultError, DriveTimeoutError
from .emcy import EMCY_BASE, Emcy, decode_emcy, emcy_text
from .heartbeat import NMT_BOOT_UP, NMT_OPERATIONAL

log = logging.getLogger(__name__)

__all__ = [
    "Cia402Drive",
    "ConfiguredPdo",
    "DriveConfigError",
    "DriveError",
    "DriveFaultError",
    "DriveSdoError",
    "DriveTimeoutError",
]

# CiA 301 0x1000: bits 0-15 the device profile number, bits 16-31 additional information
# (for CiA 402, the device class: 0x0002 servo drive, 0x0006 e.g. the Nanotec C5-E's value).
DEVICE_PROFILE_402 = 0x0192
DEVICE_TYPE = 0x00020192  # CiA 402 servo drive: what config/drive.eds declares
# CiA 301 0x1029:01 "communication error" behaviour: 0 = to PRE-OPERATIONAL (if OPERATIONAL),
# 1 = no NMT change, 2 = to STOPPED. The master writes 0: on a lost master (heartbeat-consumer
# timeout), bus-off or the like the drive's PDOs stop, so no stale or stray RPDO can act, while SDO
# stays available to read out what happened (2 would cut SDO too; 1 would keep taking RPDOs);
# 0x6007 (drives.abort_connection) still stops the motor. The master's heartbeat supervision then
# sees PRE-OPERATIONAL and stops a trial (a drive that left OPERATIONAL).
ERROR_BEHAVIOUR_COMMUNICATION = 0
PDO_INVALID = 1 << 31
PDO_NO_RTR = 1 << 30
TRANSMISSION_SYNC = 1  # every SYNC
TRANSMISSION_EVENT = 255  # device-profile event: on change (TPDO), on reception (RPDO)

_FAULTY = (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE)


class DriveSdoError(DriveError):
    """The drive refused an SDO transfer (an SDO abort)."""

    def __init__(
        self, who: str, node_id: int, index: int, subindex: int, abort_code: int, action: str
    ) -> None:
        self.index, self.subindex, self.abort_code = index, subindex, abort_code
        self.abort_text = SdoAbortedError.CODES.get(abort_code, "unknown abort code")
        super().__init__(
            f"{who}: SDO {action} of 0x{index:04X}:{subindex:02X} aborted with 0x{abort_code:08X} "
            f"({self.abort_text})",
            node_id,
        )


@dataclass(frozen=True)
class ConfiguredPdo:
    """A PDO as written into the drive: what the cyclic path needs to pack/unpack it."""

    direction: str  # "rx" (master → drive) or "tx" (drive → master)
    number: int
    cob_id: int
    codec: PdoCodec
    transmission_type: int
    config: PdoConfig


class Cia402Drive:
    """One CiA 402 drive on ``network`` (a ``canopen.Network`` whose notifier is running).

    ``eds_path`` defaults to ``drives_cfg.eds_file`` resolved in the config directory.
    """

    def __init__(
        self,
        network: canopen.Network,
        node_cfg: DriveNodeConfig,
        drives_cfg: DrivesConfig,
        eds_path: str | Path | None = None,
    ) -> None:
        self.name = node_cfg.name
        self.node_id = node_cfg.node_id
        self.node_cfg = node_cfg
        self.cfg = drives_cfg
        self.network = network
        self._who = f"drive {self.name} (node {self.node_id})"
        if eds_path is None:
            eds_path = resolve(None, drives_cfg.eds_file_for(node_cfg))
        self.eds_path = Path(eds_path)
        self.torque = drives_cfg.torque_for(node_cfg)
        self.node = canopen.RemoteNode(self.node_id, shared_od(eds_path, self.node_id))
        self.node.sdo.RESPONSE_TIMEOUT = drives_cfg.sdo_timeout_s
        network.add_node(self.node)
        self._pdos: tuple[ConfiguredPdo, ...] = ()
        self._emcy_log: list[Emcy] = []
        self._emcy_cursor = 0
        self._emcy_cond = threading.Condition()
        self._hb_cond = threading.Condition()
        self._hb_state: int | None = None
        self._boot_ups = 0
        self.skipped: tuple[Skipped, ...] = ()  # what configure() left out (EDS lacks it)
        self.identity: dict[str, int | str] = {}  # device type, 0x1018, 0x100A as read by configure()
        self.rated_torque_nm: float | None = (
            self.torque.rated_torque_nm if self.torque.reference == "explicit" else None
        )
        network.subscribe(EMCY_BASE + self.node_id, self._on_emcy)
        self.node.nmt.add_heartbeat_callback(self._on_heartbeat)

    # ------------------------------------------------------------------ configuration
    def configure(self) -> None:
        """Bring the drive to PRE-OPERATIONAL and write the configuration its EDS allows, by SDO.

        First, without any SDO, the node's own EDS is checked for what the stack needs
        (:func:`hman_driver.drive_eds.plan_configuration`): a missing required object is a
        :class:`DriveConfigError` naming it and its purpose; a missing optional one is logged once
        and listed in :attr:`skipped`. Then: device type (0x1000, profile 402), supported modes
        (0x6502, CST), identity (0x1018, 0x100A, for ``hman check``), heartbeat time (0x1017),
        error behaviour (0x1029:01), master supervision (0x1016, 0x6007), the PDO set of
        ``drives.pdos`` (PDOs not in it are switched off), torque scaling (0x6076 or the rated
        current), torque limit (0x6072), encoder resolution (0x608F) and the CST mode request.
        """
        try:
            self.skipped = plan_configuration(self.node.object_dictionary, self.cfg, self.torque, self._who)
        except EdsRefusal as exc:
            raise DriveConfigError(f"{exc} (EDS {self.eds_path.name})", self.node_id) from None
        for skip in self.skipped:
            log.log(logging.WARNING if skip.warn else logging.INFO, "%s: %s", self._who, skip)
        self.node.nmt.state = "PRE-OPERATIONAL"
        self._check_device_type()
        self._check_supported_modes()
        self._read_identity()
        self._write(0x1017, 0, self.cfg.heartbeat_producer_ms)
        if self._has(0x1029, 1):  # also bus-off and an RPDO timeout are communication errors
            self._write(0x1029, 1, ERROR_BEHAVIOUR_COMMUNICATION)
        if self.cfg.master_heartbeat_ms > 0:
            # CiA 301 7.5.2.20: bits 16-23 the producer's node id, bits 0-15 the time in ms.
            # The drive watches from the first heartbeat it receives after this write.
            self._write(0x6007, 0, ABORT_CONNECTION_CODES[self.cfg.abort_connection])
            self._write(0x1016, 1, (self.cfg.master_node_id << 16) | self.cfg.master_heartbeat_timeout_ms)
        self._pdos = self._configure_pdos()
        self.rated_torque_nm = self._configure_torque_scaling()
        if self._has(0x6072):
            self._write(0x6072, 0, self.cfg.max_torque_permille)
        if self._has(0x608F, 1) and self._has(0x608F, 2):
            self._check_encoder()
        self.request_cst()

    def describe(self) -> list[str]:
        """What :meth:`configure` found and did, for ``hman check``: device type, identity
        (0x1018), software version (0x100A), EDS, torque scaling, and each skipped object."""
        ident = self.identity
        dt = ident.get("device type")
        parts = [
            f"device type 0x{dt:08X} (profile {dt & 0xFFFF})" if isinstance(dt, int) else "device type ?"
        ]
        ids = [
            f"{k} 0x{ident[k]:08X}"
            for k in ("vendor", "product", "revision")
            if isinstance(ident.get(k), int)
        ]
        parts.append(", ".join(ids) if ids else "no identity object 0x1018")
        parts.append(
            f"software {ident['software']!r}" if "software" in ident else "no software version 0x100A"
        )
        rated = f"{self.rated_torque_nm:g} N·m" if self.rated_torque_nm is not None else "?"
        lines = [
            f"{self.name} (node {self.node_id}): " + "; ".join(parts),
            f"  EDS {self.eds_path.name}; torque at 1000 per mille: {rated} ({self.torque.reference})",
        ]
        lines += [f"  skipped {skip}" for skip in self.skipped] or [
            "  skipped nothing: the EDS has every object used"
        ]
        return lines

    def _has(self, index: int, subindex: int = 0) -> bool:
        return find(self.node.object_dictionary, index, subindex) is not None

    def _check_device_type(self) -> None:
        device_type = self._read(0x1000)
        self.identity["device type"] = device_type
        if device_type & 0xFFFF != DEVICE_PROFILE_402:
            raise DriveConfigError(
                f"{self._who}: device type 0x1000 is 0x{device_type:08X}, expected a CiA 402 drive "
                f"(profile 0x{DEVICE_PROFILE_402:04X} = 402 in the low 16 bits, e.g. 0x{DEVICE_TYPE:08X}); "
                "wrong node id or wrong device?",
                self.node_id,
            )

    def _check_supported_modes(self) -> None:
        if not self._has(0x6502):
            return
        modes = self._read(0x6502)
        if not modes & SUPPORTED_MODES_CST_BIT:
            raise DriveConfigError(
                f"{self._who}: refused before any enable: supported drive modes 0x6502 is 0x{modes:08X}, "
                "bit 9 (cyclic synchronous torque) clear; cyclic synchronous torque is what the loop runs",
                self.node_id,
            )

    def _read_identity(self) -> None:
        """0x1018 (vendor, product, revision) and 0x100A (software version), where the EDS has them."""
        for sub, key in ((1, "vendor"), (2, "product"), (3, "revision")):
            if self._has(0x1018, sub):
                self.identity[key] = self._read(0x1018, sub)
        if self._has(0x100A):
            self.identity["software"] = self._read(0x100A)

    def _configure_torque_scaling(self) -> float:
        """The torque (N·m) at 1000 ‰ of this drive, written or read as ``self.torque`` says."""
        t = self.torque
        if t.reference == "explicit":
            return t.rated_torque_nm  # type: ignore[return-value]  # checked by TorqueScaling
        if t.reference == "rated_torque":
            if t.rated_torque_nm is not None:
                self._write(0x6076, 0, rated_torque_to_wire(t.rated_torque_nm))
                return t.rated_torque_nm
            rated = rated_torque_from_wire(self._read(0x6076))
            what = "motor rated torque 0x6076:00"
        else:
            index, sub = rated_current_object(self.node.object_dictionary)
            amps = milliamps_to_amps(self._read(index, sub))
            rated = torque_per_thousand_from_current(amps, t.torque_constant_nm_per_a)  # type: ignore[arg-type]
            what = f"motor rated current 0x{index:04X}:{sub:02X} ({amps:g} A)"
        if not rated > 0:
            raise DriveConfigError(
                f"{self._who}: {what} gives a torque of {rated:g} N·m at 1000 per mille; expected > 0 "
                f"(torque_reference {t.reference}): set the motor data in the drive",
                self.node_id,
            )
        return rated

    def request_cst(self) -> None:
        """Select cyclic synchronous torque (0x6060 = 10) and wait for 0x6061 to confirm it.

        Idempotent: a drive whose 0x6061 already displays CST gets no write (CiA 402: 0x6060 is a
        request, 0x6061 the mode in effect; re-requesting the mode in effect changes nothing)."""
        if self._read(0x6061) == MODE_CYCLIC_SYNC_TORQUE:
            return
        self._write(0x6060, 0, MODE_CYCLIC_SYNC_TORQUE)
        deadline = time.monotonic() + self.cfg.state_timeout_s
        while (mode := self._read(0x6061)) != MODE_CYCLIC_SYNC_TORQUE:
            if time.monotonic() > deadline:
                raise DriveTimeoutError(
                    f"{self._who}: modes of operation display 0x6061 is {mode} "
                    f"{self.cfg.state_timeout_s} s after writing 0x6060; awaited "
                    f"{MODE_CYCLIC_SYNC_TORQUE} (cyclic synchronous torque)",
                    self.node_id,
                )

    def _configure_pdos(self) -> tuple[ConfiguredPdo, ...]:
        wanted: dict[tuple[str, int], PdoConfig] = {}
        for p in self.cfg.pdos:
            key = (p.direction, p.number)
            if key in wanted:
                raise DriveConfigError(
                    f"{self._who}: drives.pdos lists {p.direction} PDO {p.number} twice", self.node_id
                )
            wanted[key] = p
        done = []
        for direction in ("rx", "tx"):
            for number in range(1, 5):
                comm = (0x1400 if direction == "rx" else 0x1800) + number - 1
                if not self._has(comm, 1):
                    continue  # the drive has fewer PDOs; a configured one is required by the EDS plan
                # CiA 301: a PDO's mapping and CAN-ID change only while it does not exist.
                current = self._read(comm, 1)
                if not current & PDO_INVALID:
                    self._write(comm, 1, current | PDO_INVALID)
                p = wanted.get((direction, number))
                if p is not None:
                    done.append(self._write_pdo(p, comm))
        return tuple(done)

    def _write_pdo(self, p: PdoConfig, comm: int) -> ConfiguredPdo:
        codec = PdoCodec(p.objects)
        entries = codec.mapping_entries()
        mapping = comm + 0x200
        tx = p.direction == "tx"
        cob_id = p.cob_id_for(self.node_id)
        trans = TRANSMISSION_SYNC if p.transmission == "sync" else TRANSMISSION_EVENT
        self._write(mapping, 0, 0)
        for sub, entry in enumerate(entries, start=1):
            self._write(mapping, sub, entry)
        self._write(mapping, 0, len(entries))
        self._write(comm, 2, trans)
        if tx:
            inhibit = round(p.inhibit_time_ms * 10)  # 100 µs units
            if not 0 <= inhibit <= 0xFFFF:
                raise DriveConfigError(
                    f"{self._who}: TPDO {p.number} inhibit_time_ms {p.inhibit_time_ms} does not fit "
                    "0x180x:03 (0..6553.5 ms)",
                    self.node_id,
                )
            if self._has(comm, 3):
                self._write(comm, 3, inhibit)
            if self._has(comm, 5):
                self._write(comm, 5, p.event_timer_ms)
        elif p.event_timer_ms and self._has(comm, 5):
            self._write(comm, 5, p.event_timer_ms)  # RPDO deadline monitoring
        # TPDOs: no RTR (bit 30); the stack never requests PDOs remotely.
        self._write(comm, 1, cob_id | (PDO_NO_RTR if tx else 0))
        return ConfiguredPdo(p.direction, p.number, cob_id, codec, trans, p)

    def _check_encoder(self) -> None:
        increments, revolutions = self._read(0x608F, 1), self._read(0x608F, 2)
        expected = self.cfg.encoder_increments_per_rev
        if revolutions == 0 or increments != expected * revolutions:
            raise DriveConfigError(
                f"{self._who}: position encoder resolution 0x608F is {increments} increments / "
                f"{revolutions} revolution(s), config drives.encoder_increments_per_rev is "
                f"{expected} per revolution",
                self.node_id,
            )

    @property
    def pdos(self) -> tuple[ConfiguredPdo, ...]:
        """The PDOs written by :meth:`configure` (empty before)."""
        return self._pdos

    def pdo(self, direction: str, number: int) -> ConfiguredPdo:
        for p in self._pdos:
            if p.direction == direction and p.number == number:
                return p
        raise KeyError(f"{self._who}: no {direction} PDO {number} configured")

    # ------------------------------------------------------------------ NMT
    def start(self, confirm: bool = True) -> None:
        """NMT start (OPERATIONAL). With ``confirm`` and a heartbeat configured, wait for a
        heartbeat that reports OPERATIONAL."""
        with self._hb_cond:
            self._hb_state = None
        self.node.nmt.state = "OPERATIONAL"
        if not confirm or self.cfg.heartbeat_producer_ms <= 0:
            return
        timeout = max(self.cfg.heartbeat_timeout_s, self.cfg.state_timeout_s)
        with self._hb_cond:
            ok = self._hb_cond.wait_for(lambda: self._hb_state == NMT_OPERATIONAL, timeout)
            seen = self._hb_state
        if not ok:
            got = "no heartbeat" if seen is None else f"heartbeat state {seen}"
            raise DriveTimeoutError(
                f"{self._who}: {got} within {timeout} s of NMT start; awaited a heartbeat "
                "reporting OPERATIONAL (5)",
                self.node_id,
            )

    def stop(self) -> None:
        """NMT stop: PDOs and SDO cease (only NMT and the heartbeat remain)."""
        self.node.nmt.state = "STOPPED"

    def await_boot(self) -> str:
        """Wait until the drive is up; returns how that was seen.

        Up is: a boot-up message or heartbeat heard since this client was created, else an answer
        to an SDO read of 0x1000 (a drive that booted before the master listened says nothing
        more), else a boot-up within ``boot_timeout_s``. If none comes, one NMT reset node and
        another ``boot_timeout_s`` for its boot-up; then :class:`DriveTimeoutError`, never a hang.
        """
        with self._hb_cond:
            if self._hb_state is not None:
                return "boot-up" if self._boot_ups else "heartbeat"
        with contextlib.suppress(DriveTimeoutError):
            self._read(0x1000)
            return "answers SDO"
        timeout = self.cfg.boot_timeout_s
        if self._wait_heard(timeout):
            return "boot-up"
        log.warning("%s: no boot-up within %g s; sending NMT reset node", self._who, timeout)
        self.node.nmt.send_command(0x81)  # CiA 301 NMT "reset node"
        if self._wait_heard(timeout):
            return "boot-up after NMT reset node"
        raise DriveTimeoutError(
            f"{self._who}: no boot-up within {timeout} s, nor within {timeout} s of an NMT reset node; "
            "is it powered, on this bus, at this node id and bit rate?",
            self.node_id,
        )

    def _wait_heard(self, timeout: float) -> bool:
        with self._hb_cond:
            self._hb_state = None
            return self._hb_cond.wait_for(lambda: self._hb_state is not None, timeout)

    def heartbeat_state(self, timeout: float) -> int | None:
        """The NMT state of the last heartbeat heard from this drive (waiting at most ``timeout``
        for one), None if none came: for ``hman check``'s "heartbeat seen"."""
        with self._hb_cond:
            self._hb_cond.wait_for(lambda: self._hb_state is not None, timeout)
            return self._hb_state

    def _on_heartbeat(self, state: int) -> None:
        with self._hb_cond:
            if state == NMT_BOOT_UP:
                self._boot_ups += 1
            self._hb_state = state
            self._hb_cond.notify_all()

    # ------------------------------------------------------------------ 402 state machine
    @property
    def statusword(self) -> int:
        return self._read(0x6041)

    @property
    def state(self) -> DriveState:
        """The 402 state from the statusword, read by SDO."""
        return decode_state(self._read(0x6041))

    @property
    def error_code(self) -> int:
        """0x603F: the drive's last error code (0 = none)."""
        return self._read(0x603F)

    def enable(self, timeout: float | None = None) -> None:
        """Zero the target torque, then walk the power state machine to OPERATION ENABLED.

        0x6071 = 0 by confirmed SDO first: a drive keeps its last target torque and would apply it
        in CST from OPERATION ENABLED until the first cyclic RPDO. A drive in FAULT gets one fault
        reset; if it stays in FAULT, :class:`DriveFaultError` with its error code (0x603F) and
        last EMCY. A drive that stays in SWITCH ON DISABLED (enable / STO input off) ends in a
        :class:`DriveTimeoutError` saying so. Each transition waits ``state_timeout_s``; the whole
        walk at most ``timeout`` (default six transitions' worth).
        """
        self._write(0x6071, 0, 0)
        budget = timeout if timeout is not None else 6 * self.cfg.state_timeout_s
        deadline = time.monotonic() + budget
        target = DriveState.OPERATION_ENABLED
        reset_done = False
        state = self.state
        while state is not target:
            if time.monotonic() > deadline:
                raise DriveTimeoutError(
                    f"{self._who}: in {state.value} after {budget} s, awaited {target.value}",
                    self.node_id,
                )
            if state in (DriveState.NOT_READY_TO_SWITCH_ON, DriveState.FAULT_REACTION_ACTIVE):
                # Transitions 1 and 14 are the drive's own: wait for it to leave.
                left = state
                state = self._await(lambda s, left=left: s is not left, f"leaving {left.value}", target)
                continue
            if state is DriveState.FAULT:
                if reset_done:
                    raise self._fault_error("back in FAULT after its one fault reset")
                reset_done = True
                state = self._reset_fault_once()
                continue
            cw = PATH_TO_ENABLED[state]
            self.write_controlword(cw)
            try:
                state = self._await_state(next_state(state, cw), target, from_state=state)
            except DriveTimeoutError:
                if state is DriveState.SWITCH_ON_DISABLED:
                    raise DriveTimeoutError(
                        f"{self._who}: stayed in SWITCH ON DISABLED {self.cfg.state_timeout_s} s after "
                        "the shutdown command (controlword 0x0006), awaited READY TO SWITCH ON: the drive "
                        "does not let its power stage on; is its enable input or safe torque off (STO) off?",
                        self.node_id,
                    ) from None
                raise

    def _reset_fault_once(self) -> DriveState:
        """One fault reset (rising edge of controlword bit 7); the state the drive then reports."""
        self.write_controlword(0)
        self.write_controlword(Command.FAULT_RESET)
        try:
            return self._await(lambda s: s is not DriveState.FAULT, "leaving FAULT after a fault reset", None)
        except DriveTimeoutError:
            raise self._fault_error(
                f"still in FAULT {self.cfg.state_timeout_s} s after a fault reset"
            ) from None

    def _fault_error(self, what: str) -> DriveFaultError:
        """A fault message with the drive's error code (0x603F, if it has one) and its last EMCY."""
        code = self._read(0x603F) if self._has(0x603F) else None
        with self._emcy_cond:
            last = self._emcy_log[-1] if self._emcy_log else None
        err = f"error code 0x603F = 0x{code:04X} ({emcy_text(code)})" if code is not None else "no 0x603F"
        emcy = f"last EMCY: {last}" if last is not None else "no EMCY received"
        return DriveFaultError(f"{self._who}: {what}; {err}; {emcy}", self.node_id, code)

    def disable(self) -> DriveState:
        """Disable voltage: power stage off, motor free (→ SWITCH ON DISABLED)."""
        state = self.state
        if state in (DriveState.SWITCH_ON_DISABLED, DriveState.NOT_READY_TO_SWITCH_ON, *_FAULTY):
            return state
        self.write_controlword(Command.DISABLE_VOLTAGE)
        return self._await_state(DriveState.SWITCH_ON_DISABLED, DriveState.SWITCH_ON_DISABLED, state)

    def quick_stop(self) -> DriveState:
        """Quick stop; returns QUICK STOP ACTIVE or SWITCH ON DISABLED, as the drive's quick-stop
        option code (0x605A) decides."""
        state = self.state
        if state not in (
            DriveState.OPERATION_ENABLED,
            DriveState.SWITCHED_ON,
            DriveState.READY_TO_SWITCH_ON,
        ):
            return state
        self.write_controlword(Command.QUICK_STOP)
        stopped = (DriveState.QUICK_STOP_ACTIVE, DriveState.SWITCH_ON_DISABLED)
        return self._await(lambda s: s in stopped, "QUICK STOP ACTIVE or SWITCH ON DISABLED", None)

    def fault_reset(self) -> DriveState:
        """Reset a fault (rising edge of controlword bit 7) and wait for SWITCH ON DISABLED."""
        state = self.state
        if state is DriveState.FAULT_REACTION_ACTIVE:
            state = self._await(lambda s: s is DriveState.FAULT, "FAULT (end of fault reaction)", None)
        if state is not DriveState.FAULT:
            return state
        self.write_controlword(0)
        self.write_controlword(Command.FAULT_RESET)
        return self._await_state(
            DriveState.SWITCH_ON_DISABLED, DriveState.SWITCH_ON_DISABLED, DriveState.FAULT
        )

    def write_controlword(self, cw: int) -> None:
        """Controlword (0x6040) by SDO, confirmed by the drive; no state check."""
        self._write(0x6040, 0, int(cw))

    def _await_state(self, expected: DriveState, target: DriveState, from_state: DriveState) -> DriveState:
        # A drive that faults on the way is reported at once rather than after the timeout.
        fail_on_fault = from_state not in _FAULTY
        return self._await(
            lambda s: s is expected,
            expected.value,
            target,
            fail_on_fault=fail_on_fault,
        )

    def _await(
        self,
        done: Callable[[DriveState], bool],
        awaited: str,
        target: DriveState | None,
        fail_on_fault: bool = False,
    ) -> DriveState:
        timeout = self.cfg.state_timeout_s
        deadline = time.monotonic() + timeout
        while True:
            state = self.state
            if done(state):
                return state
            if fail_on_fault and state in _FAULTY:
                raise self._fault_error(f"went to {state.value} while awaiting {awaited}")
            if time.monotonic() > deadline:
                goal = f" on the way to {target.value}" if target is not None else ""
                raise DriveTimeoutError(
                    f"{self._who}: still {state.value} after {timeout} s, awaited {awaited}{goal}",
                    self.node_id,
                )

    # ------------------------------------------------------------------ values
    def read_position_rad(self) -> float:
        """Position actual value 0x6064 by SDO, in rad of the drive's own direction."""
        return increments_to_rad(self._read(0x6064), self.cfg.encoder_increments_per_rev)

    # ------------------------------------------------------------------ EMCY
    def _on_emcy(self, can_id: int, data: bytearray, timestamp: float) -> None:
        emcy = decode_emcy(self.node_id, data)
        with self._emcy_cond:
            self._emcy_log.append(emcy)
            self._emcy_cond.notify_all()

    @property
    def emcy_log(self) -> tuple[Emcy, ...]:
        """Every EMCY received from this drive since construction."""
        with self._emcy_cond:
            return tuple(self._emcy_log)

    def wait_emcy(self, code: int | None = None, timeout: float = 1.0) -> Emcy:
        """The next not yet returned EMCY (with ``code``, if given), waiting up to ``timeout``."""

        def find() -> Emcy | None:
            for i in range(self._emcy_cursor, len(self._emcy_log)):
                e = self._emcy_log[i]
                if code is None or e.code == code:
                    self._emcy_cursor = i + 1
                    return e
            return None

        deadline = time.monotonic() + timeout
        with self._emcy_cond:
            while (emcy := find()) is None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._emcy_cond.wait(remaining)
            else:
                return emcy
        what = "an EMCY" if code is None else f"EMCY 0x{code:04X} ({emcy_text(code)})"
        raise DriveTimeoutError(f"{self._who}: no {what} within {timeout} s", self.node_id)

    # ------------------------------------------------------------------ SDO helpers
    def _var(self, index: int, subindex: int) -> SdoVariable:
        try:
            entry = self.node.sdo[index]
            if not isinstance(entry, SdoVariable):
                return entry[subindex]
            if subindex == 0:
                return entry
            raise KeyError(subindex)  # canopen would silently use sub-index 0
        except KeyError:
            raise DriveConfigError(
                f"{self._who}: object 0x{index:04X}:{subindex:02X} is not in the EDS", self.node_id
            ) from None

    def _read(self, index: int, subindex: int = 0) -> int:
        try:
            return self._var(index, subindex).raw
        except SdoAbortedError as exc:
            raise DriveSdoError(self._who, self.node_id, index, subindex, exc.code, "read") from exc
        except SdoCommunicationError as exc:
            raise DriveTimeoutError(
                f"{self._who}: no SDO response reading 0x{index:04X}:{subindex:02X} within "
                f"{self.node.sdo.RESPONSE_TIMEOUT} s ({exc})",
                self.node_id,
            ) from exc

    def _write(self, index: int, subindex: int, value: int) -> None:
        try:
            self._var(index, subindex).raw = value
        except SdoAbortedError as exc:
            raise DriveSdoError(
                self._who, self.node_id, index, subindex, exc.code, f"write of {value:#x}"
            ) from exc
        except SdoCommunicationError as exc:
            raise DriveTimeoutError(
                f"{self._who}: no SDO response writing {value:#x} to 0x{index:04X}:{subindex:02X} "
                f"within {self.node.sdo.RESPONSE_TIMEOUT} s ({exc})",
                self.node_id,
            ) from exc

    def read(self, index: int, subindex: int = 0) -> int:
        """Read any object by SDO (project errors as for the rest of the client)."""
        return self._read(index, subindex)

    def write(self, index: int, subindex: int, value: int) -> None:
        """Write any object by SDO."""
        self._write(index, subindex, value)

    def close(self) -> None:
        """Detach from the network (unsubscribe EMCY, remove the node)."""
        with contextlib.suppress(KeyError, ValueError):  # already gone
            self.network.unsubscribe(EMCY_BASE + self.node_id, self._on_emcy)
        if self.node_id in self.network:
            del self.network[self.node_id]

    def __repr__(self) -> str:
        return f"Cia402Drive({self.name!r}, node {self.node_id})"
