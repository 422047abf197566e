"""The hand-off byte stream from the loop to the recorder process (a pipe).

A sequence of self-delimiting little-endian records; the first byte says which:

* FRAME   ``<B d I B B 8s``: frame wall-clock time (s), CAN id, data length, flags (bit 0: rx), data
* CYCLE   ``<B I I {n}d``: sequence number, flags (bit 0 drives fresh, bit 1 force fresh), the
  loop record (``realtime.record.COLUMNS`` order; n given in BEGIN)
* EVENT   ``<B B d H`` + UTF-8 JSON ``[action, what]``: source (0 trial, 1 driver), time, length
* CONTROL ``<B I`` + UTF-8 JSON: BEGIN (metadata, attachments, columns …), END (status …) and
  ``restitution`` (a tap's estimate, in line with the cycle it was measured in)
* CONTEXT ``<B d d``: the trial context changed: surface x⊥, probe κ (NaN: unset); belongs to the
  cycle record just before it

The loop packs several cycles into a buffer of ``BUFFER_SIZE`` bytes and writes it at once. The
stream has one writer, so a partial (non-blocking) write is fine: the rest is written next, in
order; the reader parses records across read boundaries.
"""

from __future__ import annotations

import struct

import numpy as np

K_FRAME, K_CYCLE, K_EVENT, K_CONTROL, K_CONTEXT = 1, 2, 3, 4, 5
SRC_TRIAL, SRC_DRIVER = 0, 1
F_DRIVES_FRESH, F_FORCE_FRESH = 1, 2
FL_RX = 1

FRAME = struct.Struct("<BdIBB8s")
EVENT = struct.Struct("<BBdH")
CONTROL = struct.Struct("<BI")
CYCLE_HEAD = struct.Struct("<BII")
CONTEXT = struct.Struct("<Bdd")
#: FRAME as a numpy record, so the recorder takes a cycle's run of frames in one view
FRAME_DTYPE = np.dtype([("kind", "u1"), ("time", "<f8"), ("id", "<u4"), ("dlc", "u1"), ("flags", "u1"), ("data", "u1", 8)])
assert FRAME_DTYPE.itemsize == FRAME.size
BUFFER_SIZE = 65536  # the loop's preallocated hand-off buffer (≈ 100 cycles with their frames)
EVENT_TEXT_MAX = 1024  # longer event texts are cut


def cycle_struct(n_columns: int) -> struct.Struct:
    return struct.Struct(f"<BII{n_columns}d")


def event_text(action: object, what: object) -> bytes:
    """An EVENT record's text: ``action`` NUL ``what`` in UTF-8, cut at ``EVENT_TEXT_MAX`` bytes."""
    return (str(action) + "\0" + str(what)).encode("utf-8", "replace")[:EVENT_TEXT_MAX]


def event_fields(text: bytes) -> tuple[str, str]:
    """(action, what) of an EVENT record's text (a cut character becomes U+FFFD)."""
    action, _, what = text.decode("utf-8", "replace").partition("\0")
    return action, what
