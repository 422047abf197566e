"""CDR, the ``cdr`` message encoding of ROS 2 (OMG CDR, XCDR1, little endian), for flat structs.

The batched per-cycle messages are ``ros2msg`` structs of scalars and sequences of primitives, so
that Foxglove (and ``@foxglove/rosmsg2-serialization``, which tests/mcap_ts uses) decodes them as
it decodes any ROS 2 bag, while this package reads a sequence as one ``numpy.frombuffer`` view.
Written by hand for this one shape (no nested types) because the Python packages that serialise
ROS 2 messages need a ROS installation or generated classes; the rules applied, from the CDR
section of the OMG DDS-XTypes spec as ROS 2 uses it:

* a 4-byte encapsulation header ``00 01 00 00`` (CDR, little endian), then the payload;
* every primitive is aligned to its own size (8 for float64), counted from the payload's start;
* a sequence is a uint32 element count (aligned to 4), then its elements;
* a string is a uint32 length that counts a terminating NUL, the UTF-8 bytes and the NUL.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

HEADER = b"\x00\x01\x00\x00"  # encapsulation kind CDR_LE, options 0

#: ros2msg primitive → numpy dtype (little endian); its size is its alignment
DTYPES: dict[str, np.dtype] = {
    "float64": np.dtype("<f8"),
    "int64": np.dtype("<i8"),
    "uint32": np.dtype("<u4"),
    "int32": np.dtype("<i4"),
    "uint16": np.dtype("<u2"),
    "uint8": np.dtype("u1"),
    "bool": np.dtype("u1"),
}
_U32 = struct.Struct("<I")


@dataclass(frozen=True)
class Member:
    """One member of a flat struct: ``type`` a primitive or ``string``, ``sequence`` for ``T[]``."""

    name: str
    type: str
    sequence: bool = False
    comment: str = ""

    def msg_line(self) -> str:
        line = f"{self.type}{'[]' if self.sequence else ''} {self.name}"
        return f"{line}  # {self.comment}" if self.comment else line


def msg_definition(members: Sequence[Member], comment: str = "") -> str:
    """The ``ros2msg`` text of a flat struct (what the MCAP schema record holds)."""
    head = [f"# {line}" for line in comment.splitlines()] if comment else []
    return "\n".join([*head, *(m.msg_line() for m in members)]) + "\n"


class Encoder:
    """Appends members in order into one buffer; :meth:`bytes` is the finished message."""

    def __init__(self) -> None:
        self.buf = bytearray(HEADER)

    def _align(self, n: int) -> None:
        pad = -(len(self.buf) - len(HEADER)) % n
        if pad:
            self.buf += b"\0" * pad

    def scalar(self, type_: str, value: Any) -> None:
        dt = DTYPES[type_]
        self._align(dt.itemsize)
        self.buf += np.asarray(value, dtype=dt).tobytes()

    def array(self, type_: str, values: np.ndarray) -> None:
        dt = DTYPES[type_]
        a = np.ascontiguousarray(values, dtype=dt)
        self._align(4)
        self.buf += _U32.pack(a.size)
        if a.size:
            self._align(dt.itemsize)
            self.buf += a.tobytes()

    def strings(self, values: Sequence[str]) -> None:
        self._align(4)
        self.buf += _U32.pack(len(values))
        if not values:
            return
        # Each string starts aligned (after the count, or padded after the one before), so a
        # string is always the same bytes: its length, UTF-8, NUL, padding to 4 (the last one's
        # padding belongs to nothing and is cut). A batch repeats a few names 100 times.
        done: dict[str, bytes] = {}
        parts = []
        for s in values:
            p = done.get(s)
            if p is None:
                data = s.encode("utf-8") + b"\0"
                p = done[s] = _U32.pack(len(data)) + data + b"\0" * (-len(data) % 4)
            parts.append(p)
        self.buf += b"".join(parts)
        pad = -(len(values[-1].encode("utf-8")) + 1) % 4
        if pad:
            del self.buf[-pad:]

    def bytes(self) -> bytes:
        return bytes(self.buf)


def _length(data: bytes | memoryview, pos: int, end: int) -> tuple[int, int]:
    """The uint32 length at ``pos`` (aligned to 4 from the payload's start) and the position after it."""
    pos += -(pos - len(HEADER)) % 4
    if pos + 4 > end:
        raise ValueError("CDR message ends inside a length")
    return _U32.unpack_from(data, pos)[0], pos + 4


def decode(
    data: bytes | memoryview, members: Sequence[Member], want: frozenset[str] | None = None
) -> dict[str, Any]:
    """A message of the flat struct ``members`` → name → scalar, numpy array (a view into
    ``data``) or list of str; with ``want``, only those members (the others are walked over, not
    built). Raises ValueError on a message that does not fit the layout."""
    if len(data) < len(HEADER) or bytes(data[:2]) != HEADER[:2]:
        raise ValueError("not a little-endian CDR message (encapsulation header)")
    head = len(HEADER)
    pos, end = head, len(data)
    out: dict[str, Any] = {}
    frombuffer = np.frombuffer
    left = len(want) if want is not None else -1
    for m in members:
        if left == 0:  # every wanted member read: the rest is not walked
            break
        if m.type == "string":
            texts = []
            n = 1
            if m.sequence:
                n, pos = _length(data, pos, end)
            for _ in range(n):
                length, pos = _length(data, pos, end)
                if length < 1 or pos + length > end:
                    raise ValueError(f"CDR string of {m.name} out of bounds")
                texts.append(bytes(data[pos : pos + length - 1]).decode("utf-8", "replace"))
                pos += length
            if want is None or m.name in want:
                out[m.name] = texts if m.sequence else texts[0]
                left -= 1
            continue
        dt = DTYPES[m.type]
        size = dt.itemsize
        n = 1
        if m.sequence:
            n, pos = _length(data, pos, end)
        if n:
            pos += -(pos - head) % size
        if pos + n * size > end:
            raise ValueError(f"CDR member {m.name} ({n} × {m.type}) runs past the message's end")
        if want is None or m.name in want:
            arr = frombuffer(data, dtype=dt, count=n, offset=pos)
            out[m.name] = arr if m.sequence else arr[0].item()
            left -= 1
        pos += n * size
    return out
