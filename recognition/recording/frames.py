"""The CAN frames the writer holds until their cycles' batch is written, in one of two forms.

* :class:`PackedFrames` (the recorder process): runs of ``wire.FRAME`` records as the hand-off
  pipe carried them; a batch's columns are one ``numpy.frombuffer`` view of them.
* :class:`FrameList` (in the loop's process, :mod:`.inline`): the master's ``frame_hook``
  arguments as they came, one tuple a frame (the cheapest thing the hook can do: no packing, no
  parsing); a batch turns them into the same columns.

Both count frames by an absolute index (``base`` + what is held), which is how the writer ties
each cycle to the frames that came before its record. Columns are ``(time, id, rx, dlc, data)``:
float64, uint16, uint8 (0/1), uint8 and ``k × 8`` uint8, zero past each frame's length.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .wire import FL_RX, FRAME, FRAME_DTYPE, K_FRAME

FrameColumns = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
Hook = Callable[[float, int, bytes, bool], None]
_SLOTS = np.arange(8)


def empty_columns() -> FrameColumns:
    return (
        np.zeros(0),
        np.zeros(0, dtype=np.uint16),
        np.zeros(0, dtype=np.uint8),
        np.zeros(0, dtype=np.uint8),
        np.zeros((0, 8), dtype=np.uint8),
    )


class PackedFrames:
    """Pending frames as runs of ``wire.FRAME`` records (the recorder process's form)."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.base = 0  # absolute index of the first frame held

    def __len__(self) -> int:
        return len(self.buf) // FRAME.size

    def add(self, timestamp: float, can_id: int, data: bytes, is_rx: bool) -> None:
        self.buf += FRAME.pack(K_FRAME, timestamp, can_id, len(data), FL_RX if is_rx else 0, data)

    def add_run(self, run: bytes | bytearray | memoryview) -> None:
        """Consecutive ``wire.FRAME`` records, as the hand-off carries them."""
        self.buf += run

    def take(self, k: int) -> FrameColumns:
        """The first ``k`` frames as columns (and no longer held)."""
        size = k * FRAME.size
        f = np.frombuffer(bytes(self.buf[:size]), FRAME_DTYPE)
        del self.buf[:size]
        self.base += k
        return f["time"], f["id"].astype(np.uint16), f["flags"] & FL_RX, f["dlc"], f["data"]

    def clear(self) -> None:
        self.base += len(self)
        self.buf.clear()


class FrameList:
    """Pending frames as the master's frame hook gave them (in the loop's process), flat: four
    list items a frame (``extend`` of the arguments is the cheapest hook measured, ~0.1 µs; a
    batch's columns are then strided slices). ``hook`` is what ``HMan.frame_hook`` is set to: it
    keeps ``data`` by reference (``bytes``, which the master passes) until the batch is written."""

    def __init__(self) -> None:
        self.flat: list[Any] = []
        self.base = 0
        extend = self.flat.extend

        def hook(timestamp: float, can_id: int, data: bytes, is_rx: bool) -> None:
            extend((timestamp, can_id, data, is_rx))

        self.hook: Hook = hook

    def __len__(self) -> int:
        return len(self.flat) >> 2

    def add(self, timestamp: float, can_id: int, data: bytes, is_rx: bool) -> None:
        self.flat.extend((timestamp, can_id, bytes(data), bool(is_rx)))

    def take(self, k: int) -> FrameColumns:
        """The first ``k`` frames as columns (and no longer held): what :class:`PackedFrames`
        gives for the same frames (ids cut to 16 bits as the CDR field is, data to 8 bytes)."""
        part = self.flat[: 4 * k]
        del self.flat[: 4 * k]
        self.base += k
        if not part:
            return empty_columns()
        payloads = part[2::4]
        dlc = np.fromiter(map(len, payloads), dtype=np.int64, count=k)
        if dlc.max() > 8:  # CAN FD: the hand-off record keeps 8 bytes of it
            payloads = [bytes(p[:8]) for p in payloads]
        data = np.zeros((k, 8), dtype=np.uint8)
        data[np.minimum(dlc, 8)[:, None] > _SLOTS] = np.frombuffer(b"".join(payloads), dtype=np.uint8)
        return (
            np.array(part[0::4], dtype=float),
            np.array(part[1::4], dtype=np.int64).astype(np.uint16),
            np.array(part[3::4], dtype=bool).astype(np.uint8),
            dlc.astype(np.uint8),
            data,
        )

    def clear(self) -> None:
        self.base += len(self)
        self.flat.clear()
