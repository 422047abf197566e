"""Preflight (``hman check --json``): what the bus, each drive and the force sensor say, and
every problem with what to do about it. Nothing is enabled and nothing moves.

Per drive: answering (SDO 0x1000), heartbeat seen and its NMT state, device type, identity
(0x1018) and software version (0x100A) against the ``[DeviceInfo]`` of the EDS in use, then the
configuration of ``Cia402Drive.configure`` (SDO writes only: PDO set, heartbeat, CST request)
and the PDO set read back by SDO and compared with ``drives.pdos`` (each difference named). A
drive whose identity is not the EDS's is not configured. The sensor: the board's set-up
(serial, firmware, calibration slot, counts per unit, units) and one sample (status bits, the
wrench in N and N·m without a bias). The bus: the worst-case load of the configured cycle and
the frames from ids nobody listens to. The host's side is :mod:`realtime.host`.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from typing import Any

import can

from .codecs.netft import critical_conditions, status_conditions
from .codecs.pdo import PdoCodec, decode_mapping_entry
from .config import resolve
from .drive import PDO_INVALID, TRANSMISSION_EVENT, TRANSMISSION_SYNC, Cia402Drive
from .drive_errors import DriveConfigError, DriveError
from .heartbeat import nmt_state_name

#: CiA 402 0x6502 supported drive modes: bit 9 = cyclic synchronous torque
CST_BIT = 1 << 9


@dataclass
class Problem:
    """One thing that is not ready: what, what to do, and the node (id, ``sensor``, ``bus``, ``host``)."""

    what: str
    fix: str
    node: int | str | None = None


@dataclass
class Preflight:
    problems: list[Problem] = field(default_factory=list)
    nodes: dict[str, dict[str, Any]] = field(default_factory=dict)
    sensor: dict[str, Any] = field(default_factory=dict)
    bus: dict[str, Any] = field(default_factory=dict)
    host: dict[str, Any] = field(default_factory=dict)

    @property
    def ready(self) -> bool:
        return not self.problems

    def add(self, what: str, fix: str, node: int | str | None = None) -> None:
        self.problems.append(Problem(what, fix, node))

    def as_dict(self) -> dict[str, Any]:
        return {
            "ready": self.ready,
            "problems": [asdict(p) for p in self.problems],
            "nodes": self.nodes,
            "sensor": self.sensor,
            "bus": self.bus,
            "host": self.host,
        }


def _hex(v: int | None, width: int = 8) -> str | None:
    return None if v is None else f"0x{v:0{width}X}"


def eds_device_info(drive: Cia402Drive) -> dict[str, int | None]:
    """Vendor and product numbers the EDS's ``[DeviceInfo]`` gives (None where it gives none)."""
    di = drive.node.object_dictionary.device_information
    return {"vendor": di.vendor_number, "product": di.product_number}


def check_identity(drive: Cia402Drive, out: dict[str, Any], pf: Preflight) -> bool:
    """Identity against the EDS; False (a problem added) when the drive is not the EDS's device."""
    ident: dict[str, int | str] = {}
    for sub, key in ((1, "vendor"), (2, "product"), (3, "revision"), (4, "serial")):
        if drive._has(0x1018, sub):
            ident[key] = drive.read(0x1018, sub)
    if drive._has(0x100A):
        ident["software"] = drive.read(0x100A)
    out["identity"] = {k: (_hex(v) if isinstance(v, int) else v) for k, v in ident.items()}
    eds = eds_device_info(drive)
    out["eds"] = {"file": drive.eds_path.name, **{k: _hex(v) for k, v in eds.items()}}
    ok = True
    for key in ("vendor", "product"):
        want, got = eds[key], ident.get(key)
        if want and isinstance(got, int) and got != want:
            ok = False
            pf.add(
                f"node {drive.node_id}: 0x1018 {key} is 0x{got:08X}, the EDS {drive.eds_path.name} "
                f"[DeviceInfo] says 0x{want:08X}",
                "give this node the EDS of the drive on the bus (drives.eds_file or its node's eds_file), "
                "or check that the node id is the drive you mean",
                drive.node_id,
            )
    out["identity_matches_eds"] = ok
    return ok


def read_back_pdos(drive: Cia402Drive, pf: Preflight) -> list[dict[str, Any]]:
    """The configured PDOs as the drive holds them, each difference from ``drives.pdos`` a problem."""
    out = []
    for p in drive.cfg.pdos:
        comm = (0x1400 if p.direction == "rx" else 0x1800) + p.number - 1
        mapping = comm + 0x200
        name = f"{'R' if p.direction == 'rx' else 'T'}PDO {p.number}"
        cob = drive.read(comm, 1)
        entries = [drive.read(mapping, i) for i in range(1, drive.read(mapping, 0) + 1)]
        trans = drive.read(comm, 2)
        got = {
            "pdo": name,
            "cob_id": _hex(cob & 0x7FF, 3),
            "valid": not cob & PDO_INVALID,
            "transmission_type": trans,
            "objects": [f"0x{i:04X}:{s:02X}/{b}" for i, s, b in map(decode_mapping_entry, entries)],
        }
        out.append(got)
        want_entries = PdoCodec(p.objects).mapping_entries()
        want_trans = TRANSMISSION_SYNC if p.transmission == "sync" else TRANSMISSION_EVENT
        diffs = []
        if cob & PDO_INVALID:
            diffs.append("it is switched off (COB-ID bit 31)")
        if cob & 0x7FF != p.cob_id_for(drive.node_id):
            diffs.append(f"COB-ID 0x{cob & 0x7FF:03X}, config 0x{p.cob_id_for(drive.node_id):03X}")
        if trans != want_trans:
            diffs.append(f"transmission type {trans}, config {want_trans} ({p.transmission})")
        if entries != want_entries:
            shown = ", ".join(got["objects"]) or "nothing"
            wanted = ", ".join(
                f"0x{i:04X}:{s:02X}/{b}" for i, s, b in map(decode_mapping_entry, want_entries)
            )
            diffs.append(f"maps {shown}, config {wanted}")
        for d in diffs:
            pf.add(
                f"node {drive.node_id} {name}: {d}",
                "the drive did not keep the mapping written at set-up: check its firmware's PDO limits "
                "and that nothing else (a second master, a stored configuration) rewrites it",
                drive.node_id,
            )
    return out


@contextlib.contextmanager
def quiet_sdo_aborts() -> Iterator[None]:
    """canopen logs an ERROR line for the SDO it aborts on a timeout; a node that does not answer
    is what the preflight asks about, and it says so as a problem, not as a log line."""
    logger = logging.getLogger("canopen.sdo.client")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        logger.setLevel(level)


def check_drive(drive: Cia402Drive, wait_s: float, pf: Preflight) -> dict[str, Any]:
    """One drive, as far as it answers."""
    n = drive.node_id
    out: dict[str, Any] = {"name": drive.name, "node_id": n}
    try:
        with quiet_sdo_aborts():
            device_type = drive.read(0x1000)
    except can.CanError as exc:  # our own send refused: the bus, not the node
        out.update(answering=None)
        send_failed(exc, pf)
        return out
    except DriveError:
        hb = drive.heartbeat_state(0.0)  # heard while the SDO timed out?
        out.update(
            answering=False, heartbeat_seen=hb is not None, nmt_state=nmt_state_name(hb) if hb else None
        )
        pf.add(
            f"node {n} ({drive.name}) does not answer (no SDO reply to 0x1000"
            + (", no heartbeat" if hb is None else "")
            + ")",
            "check its power, wiring and termination, its node id (config drives.nodes) and bit rate; "
            "watch the bus with candump",
            n,
        )
        return out
    out["answering"] = True
    out["device_type"] = _hex(device_type)
    if device_type & 0xFFFF != 402:
        pf.add(
            f"node {n}: device type 0x{device_type:08X} is not a CiA 402 drive",
            "check the node id: another device answers there",
            n,
        )
        return out
    if not check_identity(drive, out, pf):
        return out  # not the EDS's device: do not write a configuration into it
    if drive._has(0x6502):
        out["cst_supported"] = bool(drive.read(0x6502) & CST_BIT)
    else:
        out["cst_supported"] = None  # the EDS has no 0x6502: unknown until 0x6061 confirms CST
    if out["cst_supported"] is False:
        pf.add(
            f"node {n}: 0x6502 does not list cyclic synchronous torque (bit 9)",
            "use a drive or firmware with CST",
            n,
        )
        return out
    try:
        drive.configure()
    except can.CanError as exc:
        send_failed(exc, pf)
        return out
    except DriveConfigError as exc:  # the EDS lacks what the stack needs: found before any SDO write
        pf.add(
            f"node {n}: set-up refused: {exc}",
            "give the node the EDS of the drive on the bus (drives.eds_file or its node's eds_file), or a "
            "drive that has the object (docs/architecture.md, 'Drives from their own EDS')",
            n,
        )
        return out
    except DriveError as exc:
        pf.add(
            f"node {n}: set-up refused: {exc}",
            "the drive refused a configuration write (the SDO abort code is in the message): check its "
            "firmware and that no other master or stored configuration holds it",
            n,
        )
        return out
    out["skipped"] = [str(s) for s in drive.skipped]
    out["pdos"] = read_back_pdos(drive, pf)
    hb = drive.heartbeat_state(wait_s)  # its producer time 0x1017 was written by configure()
    out["heartbeat_seen"] = hb is not None
    out["nmt_state"] = None if hb is None else nmt_state_name(hb)
    if hb is None:
        pf.add(
            f"node {n}: no heartbeat within {wait_s:g} s of writing its producer time 0x1017 = "
            f"{drive.cfg.heartbeat_producer_ms} ms",
            "the master must receive 0x700 + node id: check the drive's heartbeat support and the bus filters",
            n,
        )
    return out


def check_sensor(robot: Any, pf: Preflight) -> dict[str, Any]:
    """The board's set-up and one sample (the bus handed to this thread: robot.begin_cyclic())."""
    out: dict[str, Any] = {"name": robot.netft.name()}
    try:
        robot.setup_force_sensor()
    except (TimeoutError, ValueError, RuntimeError) as exc:
        pf.add(
            f"force sensor: set-up failed: {exc}",
            "check its power and CAN wiring, force_sensor.base_id and the board's bit rate "
            "(ATI opcodes 0xD/0xE, effective after power-up)",
            "sensor",
        )
        return out
    info = robot.netft.info
    out.update(
        serial=info.serial,
        firmware=str(info.firmware),
        calibration_slot=info.calibration_slot,
        counts_per_force=info.counts_per_force,
        counts_per_torque=info.counts_per_torque,
        force_unit=info.force_unit,
        torque_unit=info.torque_unit,
    )
    robot.sync()
    st = robot.read(time.perf_counter() + max(0.05, robot.cfg.force_sensor.response_timeout_s))
    w = st.wrench
    if w is None:
        pf.add(
            "force sensor: no sample in reply to a request",
            "check force_sensor.base_id and the wiring",
            "sensor",
        )
        return out
    out["status"] = _hex(w.status, 4)
    out["status_bits"] = list(status_conditions(w.status))
    out["sample"] = {"force_n": [w.fx, w.fy, w.fz], "torque_nm": [w.tx, w.ty, w.tz], "biased": False}
    for cond in status_conditions(w.status):
        if cond == "any_error":
            continue
        critical = cond in critical_conditions(w.status)
        bit = next(b for b in range(16) if status_conditions(1 << b) == (cond,))
        pf.add(
            f"force sensor: status bit {bit} {cond}"
            + (" (critical: the loop refuses the wrench)" if critical else ""),
            "see the ATI manual's status word table (docs/force-sensor.md); power-cycle the sensor if it stays",
            "sensor",
        )
    return out


def check_drives_and_sensor(robot: Any, wait_s: float | None = None) -> Preflight:
    """Every configured drive, then the sensor and the bus figures; ``robot`` not set up."""
    pf = Preflight()
    cfg = robot.cfg
    wait = wait_s if wait_s is not None else max(0.1, 3 * cfg.drives.heartbeat_producer_ms * 1e-3)
    robot._start_notifier()
    for node in cfg.drives.nodes:
        drive = Cia402Drive(
            robot.network, node, cfg.drives, resolve(robot.config_path, cfg.drives.eds_file_for(node))
        )
        robot.drives.append(drive)
        pf.nodes[str(node.node_id)] = check_drive(drive, wait, pf)
    robot.unreachable = frozenset(int(n) for n, d in pf.nodes.items() if not d["answering"])
    robot.begin_cyclic()
    try:
        pf.sensor = check_sensor(robot, pf)
    except can.CanError as exc:
        pf.sensor = {"name": robot.netft.name()}
        send_failed(exc, pf)
    s = robot.stats
    pf.bus = {
        "bitrate_bit_per_s": cfg.can.bitrate_bit_per_s,
        "load_worst_case": round(robot.budget.load, 4),
        "max_load": cfg.loop.max_bus_load,
        "frames_rx": s.frames_rx,
        "unknown_ids": s.unknown_id,
        "can_errors": list(robot.can_errors),
    }
    if s.unknown_id:
        pf.add(
            f"bus: {s.unknown_id} frame(s) from ids the stack does not use",
            "another device or master is on the bus: find it with candump; a node id may be set wrong",
            "bus",
        )
    check_error_frames(robot.can_errors, pf)
    return pf


def send_failed(exc: can.CanError, pf: Preflight) -> None:
    """A send the CAN controller refused (bus-off, ENOBUFS): a bus problem, never a traceback."""
    what = f"bus: a send failed: {exc}"
    if any(p.what == what for p in pf.problems):
        return
    pf.add(
        what,
        "the controller is bus-off or its transmit queue is full: check wiring, termination and the "
        "nodes' bit rate, restart-ms and txqueuelen (docs/deploy.md, section 1)",
        "bus",
    )


def check_error_frames(kinds: list[str], pf: Preflight) -> None:
    """The CAN error frames the master received (``codecs.can_error.classify``), one problem per kind."""
    for kind in dict.fromkeys(kinds):  # each kind once, in the order first seen
        n = f"{kinds.count(kind)} error frame(s)"
        what = {
            "bus-off": f"bus: the CAN controller went bus-off ({n})",
            "error-passive": f"bus: the CAN controller is error-passive ({n})",
        }.get(kind, f"bus: {n} ({kind})")
        pf.add(
            what,
            "error counters are rising: check termination (120 Ω at both ends), wiring and that every "
            "node runs at can.bitrate_bit_per_s; watch candump -e",
            "bus",
        )
