"""Read-back of a drive's target torque 0x6071 by SDO, between cycles: did it take its RPDOs?

A drive that no longer takes its torque RPDOs keeps its last target torque (CiA 402 0x6071) and
applies it. Comparing its torque actual 0x6077 with the command finds that only once the command
moves ``safety.max_torque_error_nm`` away from the kept value (~4000 cycles in the fault matrix,
never in 3 of 187 soak trials). Reading 0x6071 back and comparing it with the per-mille counts
sent is exact: a drive that took the RPDO holds that very count, so any command that differs from
the kept value by one count (0.2 mN·m at a rated 0.2 N·m) tells the two apart.

Why an SDO upload and not 0x6071 mapped into TPDO1 next to 0x6064 and 0x6077: both vendor EDS
files (/work/shared/fixtures/eds: maxon EPOS4 50/5, Nanotec C5-E-2-09) declare 0x6071
``AccessType=rww``, which CiA 306 reads as mappable into an RPDO only (CANopenNode's EDS editor,
libEDSsharp ``ODentry.AccessPDO``: rww → RPDO, rwr → TPDO, rw → both), so a TPDO mapping of it
cannot be relied on with a real drive; and 8 bytes of TPDO1 per drive put the worst-case cycle at
805 bits, 80.5 % of 1 Mbit/s at 1 kHz, above ``loop.max_bus_load`` (80 %). Why not a dither: it
moves the finger (a force on the object that the estimator sees), and it still needs a read-back
to be exact. The SDO upload needs nothing mapped, works in every NMT state but STOPPED, and costs
two 8-byte frames per read (270 bits worst case) every ``safety.torque_readback_cycles``, in the
gap while the master computes; ``hman_driver.busload`` counts it.

Frames (CiA 301, SDO expedited upload; :func:`upload_request`, :func:`upload_value`): to
0x600 + node ``40 71 60 00 00 00 00 00`` (initiate upload 0x6071:00); the answer on 0x580 + node
``4B 71 60 00 lo hi 00 00`` (initiate upload response, expedited, 2 bytes indicated: the
INTEGER16) or an abort ``80 71 60 00 <abort code, 4 bytes LE>``. The command specifier bits
come from canopen (``canopen.sdo.constants``); canopen's own SDO client cannot be used here: it
blocks until the answer and reads the bus through a notifier, and the cyclic loop owns the bus.
"""

from __future__ import annotations

from canopen.sdo.constants import (
    EXPEDITED,
    REQUEST_UPLOAD,
    RESPONSE_ABORTED,
    RESPONSE_UPLOAD,
    SDO_STRUCT,
    SIZE_SPECIFIED,
)
from canopen.sdo.exceptions import SdoAbortedError

TARGET_TORQUE = (0x6071, 0)  # INTEGER16, ‰ of the torque reference (CiA 402)
SDO_REQUEST_BASE = 0x600  # + node id: client → server (CiA 301 default COB-IDs)
_PAD = bytes(4)


class ReadbackError(ValueError):
    """The answer is an abort, or not an expedited upload of the object asked for; ``str()``
    says which."""


def upload_request(index: int, subindex: int) -> bytes:
    """The initiate-upload request of ``index``:``subindex`` (8 bytes)."""
    return SDO_STRUCT.pack(REQUEST_UPLOAD, index, subindex) + _PAD


def upload_value(data: bytes, index: int, subindex: int) -> int | None:
    """The INTEGER16 an expedited upload answer of ``index``:``subindex`` carries; None when
    ``data`` is no answer to that request (another object, another service, a short frame);
    :class:`ReadbackError` for an abort of it or a transfer that is not expedited."""
    if len(data) != 8:
        return None
    command, got_index, got_sub = SDO_STRUCT.unpack_from(data)
    if (got_index, got_sub) != (index, subindex):
        return None
    if command == RESPONSE_ABORTED:
        code = int.from_bytes(data[4:8], "little")
        raise ReadbackError(f"SDO abort 0x{code:08X} ({SdoAbortedError(code)})")
    if command & 0xE0 != RESPONSE_UPLOAD:
        return None
    if not command & EXPEDITED:
        raise ReadbackError(f"a segmented upload (command 0x{command:02X}) for a 2-byte object")
    # size indicated: 4 − n bytes (n in bits 3-2); not indicated: the object's own 2 bytes
    size = 4 - (command >> 2 & 0x3) if command & SIZE_SPECIFIED else 2
    if size != 2:
        raise ReadbackError(f"{size} data bytes for INTEGER16 0x{index:04X}:{subindex:02X}")
    return int.from_bytes(data[4:6], "little", signed=True)
