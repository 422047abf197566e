"""What a drive's own EDS declares, asked the way the set-up needs it.

:class:`hman_driver.drive.Cia402Drive` loads each node's EDS (``drives.eds_file_for(node)``) and,
before any SDO, asks :func:`plan_configuration` which objects it may write: a *required* object the
EDS lacks (or declares without the access / PDO mapping the stack needs) stops the set-up with one
:class:`EdsRefusal` naming the object and what it is needed for; an *optional* one that is absent
becomes a :class:`Skipped` line saying what is used instead. Only the EDS is consulted here (its
``AccessType`` and ``PDOMapping`` flags, CiA 306); what the drive answers is checked by SDO later.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from canopen.objectdictionary import ObjectDictionary, ODVariable, import_od

from .config import DrivesConfig, PdoConfig, TorqueScaling

# 0x6502 "supported drive modes", bit 9: cyclic synchronous torque (CiA 402-2, 0x6502).
SUPPORTED_MODES_CST_BIT = 1 << 9

# The object holding the rated current (mA) a drive's per-mille torques refer to, by vendor id
# (0x1018:01 / [DeviceInfo] VendorNumber). CiA 402-2 defines 0x6075 "motor rated current" in mA.
# Nanotec (vendor 0x26C) refers its torques to 0x203B:01 "Motor rated current" (mA): the
# tests/fixtures/eds/README.md summary of the C5-E; the EDS itself states no unit, and no Nanotec
# manual text was found in the references available here, so the mA is that summary's word.
RATED_CURRENT_OBJECT_BY_VENDOR: dict[int, tuple[int, int]] = {0x0000026C: (0x203B, 1)}
RATED_CURRENT_OBJECT = (0x6075, 0)


@dataclass(frozen=True)
class Need:
    """An object the set-up cannot do without."""

    index: int
    subindex: int
    purpose: str
    writable: bool = False
    mappable: bool = False


@dataclass(frozen=True)
class Skipped:
    """An optional object the drive's EDS lacks, and what the stack uses instead."""

    index: int
    subindex: int
    what: str
    instead: str
    warn: bool = True  # a lost protection (logged as a warning), not only a lost detail (info)

    def __str__(self) -> str:
        return f"0x{self.index:04X}:{self.subindex:02X} {self.what}: not in the EDS; {self.instead}"


class EdsRefusal(ValueError):
    """The EDS lacks what the stack needs; ``str()`` names each object and its purpose."""


#: :func:`shared_od`'s dictionaries, by (file, mtime, node id); a few drives' worth
_ODS: dict[tuple[str, int, int], ObjectDictionary] = {}
_MAX_ODS = 8


def shared_od(path: str | os.PathLike[str], node_id: int) -> ObjectDictionary:
    """Node ``node_id``'s object dictionary from the EDS at ``path``, parsed once per process and
    version of the file (its mtime), as canopen's ``import_od`` gives it. A campaign trial builds
    four nodes (the master's two ``RemoteNode`` and the emulator's two ``LocalNode``), and parsing
    the EDS cost ~8 ms of CPU each. Nothing writes to an object dictionary (canopen keeps a local
    node's values in its own ``data_store``, a remote one's on the drive), so nodes and trials
    sharing one cannot affect each other. A file that does not parse raises as ``import_od``."""
    p = os.fspath(path)
    try:
        key = (p, os.stat(p).st_mtime_ns, node_id)
    except OSError:
        return import_od(p, node_id)  # canopen's own error for a missing file
    od = _ODS.get(key)
    if od is None:
        if len(_ODS) >= _MAX_ODS:
            _ODS.clear()
        od = _ODS[key] = import_od(p, node_id)
    return od


def find(od: ObjectDictionary, index: int, subindex: int = 0) -> ODVariable | None:
    """The variable ``index:subindex`` exactly as the EDS declares it, or None. The one look-up
    the master (what the drive has) and the emulated drive (what it answers, 0x06020000 /
    0x06090011 otherwise) share, so the two cannot disagree."""
    entry = od.get(index)
    if entry is None:
        return None
    if isinstance(entry, ODVariable):
        return entry if subindex == 0 else None
    return entry.subindices.get(subindex)  # not entry[sub]: canopen's ODArray invents members


def has(od: ObjectDictionary, index: int, subindex: int = 0) -> bool:
    """True if the EDS declares ``index:subindex``."""
    return find(od, index, subindex) is not None


def rated_current_object(od: ObjectDictionary) -> tuple[int, int]:
    """Where this drive keeps the rated current its per-mille torques refer to (mA)."""
    vendor = od.device_information.vendor_number
    ident = find(od, 0x1018, 1)
    if vendor is None and ident is not None:
        vendor = ident.default
    return RATED_CURRENT_OBJECT_BY_VENDOR.get(vendor or 0, RATED_CURRENT_OBJECT)


def pdo_label(p: PdoConfig) -> str:
    """CiA 301's name of the PDO: RPDO (received by the drive) or TPDO (transmitted), and its number."""
    return f"{'R' if p.direction == 'rx' else 'T'}PDO{p.number}"


def _pdo_needs(p: PdoConfig) -> list[Need]:
    label = f"{pdo_label(p)} of drives.pdos"
    comm = (0x1400 if p.direction == "rx" else 0x1800) + p.number - 1
    needs = [
        Need(comm, 1, f"{label} (COB-ID)", writable=True),
        Need(comm, 2, f"{label} (transmission type)", writable=True),
        Need(comm + 0x200, 0, f"{label} (mapping count)", writable=True),
    ]
    needs += [
        Need(comm + 0x200, k, f"{label} (mapping entry)", writable=True) for k in range(1, len(p.objects) + 1)
    ]
    needs += [Need(obj, 0, f"{label}", writable=p.direction == "rx", mappable=True) for obj in p.objects]
    return needs


def required(od: ObjectDictionary, cfg: DrivesConfig, torque: TorqueScaling) -> list[Need]:
    """Everything the set-up and the cyclic torque loop need from this drive."""
    needs = [
        Need(0x1000, 0, "the device type check"),
        Need(0x6040, 0, "the 402 state machine (controlword)", writable=True),
        Need(0x6041, 0, "the 402 state machine (statusword)"),
        Need(0x6060, 0, "selecting cyclic synchronous torque (modes of operation)", writable=True),
        Need(0x6061, 0, "confirming cyclic synchronous torque (modes of operation display)"),
        Need(
            0x6071, 0, "cyclic synchronous torque: the torque command by RPDO", writable=True, mappable=True
        ),
        Need(0x6064, 0, "cyclic synchronous torque: the position feedback by TPDO", mappable=True),
    ]
    if cfg.heartbeat_producer_ms > 0:
        needs.append(Need(0x1017, 0, "the drive's heartbeat (drives.heartbeat_producer_ms)", writable=True))
    if cfg.master_heartbeat_ms > 0:
        purpose = "the drive watching the master's heartbeat (drives.master_heartbeat_ms; 0 turns it off)"
        needs.append(Need(0x1016, 1, purpose, writable=True))
        needs.append(
            Need(0x6007, 0, "the drive's reaction to a lost master (drives.abort_connection)", writable=True)
        )
    if torque.reference == "rated_torque":
        why = "torque scaling torque_reference: rated_torque (per mille of 0x6076)"
        needs.append(Need(0x6076, 0, why, writable=torque.rated_torque_nm is not None))
    elif torque.reference == "rated_current":
        index, sub = rated_current_object(od)
        needs.append(
            Need(index, sub, "torque scaling torque_reference: rated_current (the rated current, mA)")
        )
    for p in cfg.pdos:
        needs += _pdo_needs(p)
    return needs


def _missing(od: ObjectDictionary, need: Need) -> str | None:
    var = find(od, need.index, need.subindex)
    if var is None:
        return "is not in the EDS"
    if need.writable and not var.writable:
        return f"is not writable in the EDS (AccessType {var.access_type})"
    if need.mappable and not var.pdo_mappable:
        return "is not PDO-mappable in the EDS (PDOMapping=0)"
    return None


def check_cst_support(od: ObjectDictionary) -> str | None:
    """Why the EDS says the drive has no cyclic synchronous torque (0x6502 bit 9), or None."""
    var = find(od, 0x6502)
    modes = var.default if var is not None else None
    if isinstance(modes, int) and not modes & SUPPORTED_MODES_CST_BIT:
        return (
            f"0x6502:00 supported drive modes is 0x{modes:08X} in the EDS: bit 9 (cyclic synchronous "
            "torque) is clear; cyclic synchronous torque is what the loop runs"
        )
    return None


def plan_configuration(
    od: ObjectDictionary, cfg: DrivesConfig, torque: TorqueScaling, who: str
) -> tuple[Skipped, ...]:
    """Refuse an EDS without what the stack needs (:class:`EdsRefusal`, one message naming every
    such object and its purpose); else the optional objects it lacks."""
    problems = []
    seen = set()
    for need in required(od, cfg, torque):
        key = (need.index, need.subindex)
        why = _missing(od, need)
        if why is not None and key not in seen:
            seen.add(key)
            name = f"0x{need.index:04X}:{need.subindex:02X}"
            problems.append(f"{name} {why}; needed for {need.purpose}")
    if (cst := check_cst_support(od)) is not None:
        problems.append(cst)
    if problems:
        raise EdsRefusal(f"{who}: refused before any enable: " + "; ".join(problems))
    return optional_skips(od, cfg)


def optional_skips(od: ObjectDictionary, cfg: DrivesConfig) -> tuple[Skipped, ...]:
    """The optional objects this EDS lacks, each with what the stack uses instead."""
    skips = []
    if not has(od, 0x6072):
        skips.append(
            Skipped(
                0x6072,
                0,
                "max torque",
                f"the software torque limit drives.max_torque_permille = {cfg.max_torque_permille} per mille "
                "(HMan.write clips every command) is the only torque limit",
            )
        )
    if not has(od, 0x608F, 1) or not has(od, 0x608F, 2):
        skips.append(
            Skipped(
                0x608F,
                1,
                "position encoder resolution",
                f"using drives.encoder_increments_per_rev = {cfg.encoder_increments_per_rev} from the config, "
                "unchecked against the drive",
            )
        )
    if not has(od, 0x1029, 1):
        skips.append(
            Skipped(
                0x1029,
                1,
                "error behaviour (communication error)",
                "the drive keeps its own NMT reaction to a communication error (a lost master: its abort "
                "connection option 0x6007 still acts)",
                warn=False,
            )
        )
    if not has(od, 0x603F):
        skips.append(Skipped(0x603F, 0, "error code", "fault messages name the last EMCY only", warn=False))
    if not has(od, 0x6502):
        skips.append(
            Skipped(
                0x6502,
                0,
                "supported drive modes",
                "cyclic synchronous torque is checked by 0x6061 only",
                warn=False,
            )
        )
    for p in cfg.pdos:
        comm = (0x1400 if p.direction == "rx" else 0x1800) + p.number - 1
        label = pdo_label(p)
        if p.direction == "tx" and p.inhibit_time_ms and not has(od, comm, 3):
            skips.append(
                Skipped(
                    comm,
                    3,
                    f"{label} inhibit time",
                    f"{label} is sent without the {p.inhibit_time_ms} ms gap",
                )
            )
        if p.event_timer_ms and not has(od, comm, 5):
            instead = (
                f"{label} is sent on change only (the heartbeat still shows the drive is alive)"
                if p.direction == "tx"
                else f"the drive does not watch {label} for a {p.event_timer_ms} ms deadline"
            )
            skips.append(Skipped(comm, 5, f"{label} event timer", instead))
    return tuple(skips)
