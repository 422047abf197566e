"""Pre-built PDO codecs for the 1 kHz path.

A PDO's payload is its mapped objects packed little-endian in mapping order (CiA 301 7.2.2). The
``struct.Struct`` is built once per mapping; canopen's ``PdoMap`` objects do the same job but cost
100-200 µs per cycle through their variable objects, too much for a 1 ms period.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence

from .objects import spec


class FrameLengthError(ValueError):
    """A known CAN id arrived with a payload of the wrong length."""

    def __init__(self, can_id: int, got: int, expected: int, what: str) -> None:
        self.can_id, self.got, self.expected = can_id, got, expected
        super().__init__(f"CAN id 0x{can_id:03X} ({what}): {got} data bytes, expected {expected}")


class PdoCodec:
    """Packs and unpacks one PDO mapping (a sequence of object indices)."""

    __slots__ = ("names", "objects", "pack", "size", "unpack")

    def __init__(self, objects: Sequence[int]) -> None:
        specs = [spec(i) for i in objects]
        self.objects = tuple(objects)
        self.names = tuple(s.name for s in specs)
        codec = struct.Struct("<" + "".join(s.fmt for s in specs))
        self.size = codec.size
        # The struct's own bound methods, not wrappers: one Python call less per PDO at 1 kHz.
        #: ``pack(*values) -> bytes``
        self.pack: Callable[..., bytes] = codec.pack
        #: ``unpack(data) -> tuple``; raises :class:`struct.error` on a wrong length (callers check first)
        self.unpack: Callable[[bytes | bytearray], tuple[int, ...]] = codec.unpack
        if self.size > 8:
            raise ValueError(
                f"PDO mapping {[f'0x{i:04X}' for i in objects]} is {self.size} bytes; "
                "a classic CAN frame carries 8"
            )

    def mapping_entries(self) -> list[int]:
        """The 32-bit mapping entries (index << 16 | sub << 8 | bits) for 0x16xx / 0x1Axx."""
        return [(i << 16) | (0 << 8) | spec(i).bits for i in self.objects]

    def __repr__(self) -> str:
        return f"PdoCodec({', '.join(self.names)})"


def decode_mapping_entry(entry: int) -> tuple[int, int, int]:
    """(index, subindex, bit length) of a 32-bit PDO mapping entry."""
    return entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
