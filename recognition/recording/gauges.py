"""The sensor-frame wrench of each cycle, recomputed from the gauge frames in ``/hman/can``.

The raw wrench ``C · (sg − bias)`` the loop records (columns ``fx`` … ``tz``) is a function of the
force sensor's two reply frames, which ``/hman/can`` already holds, and of the calibration and
bias the set-up read. Written out as doubles it is six columns of nearly incompressible mantissas
(~12 % of a file), so the recorder leaves them out of a batch when this module, applied to the
batch's frames, gives back the loop's values bit for bit (checked per batch, in the recorder
process; any other batch carries them). The reader recomputes them the same way.

The rules are those of the master (``hman_driver.robot.HMan.sync/read`` with
``hman_driver.netft.NetFtClient``): a cycle's frames start with its read-gauges request (sent
after the SYNC), which forgets any first half and the cycle's sample; a received opcode-0 frame of
its length is the first half, an opcode-1 frame of its length completes the sample; the cycle's
wrench is the last sample it completed (NaN if none). The calibration is rebuilt with
:class:`hman_driver.codecs.netft.Calibration` from the rows the board sent, so the arithmetic is
the driver's own.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hman_driver.codecs.netft import (
    OP_GAUGES_B,
    OP_READ_GAUGES,
    REPLY_LENGTH,
    Calibration,
    can_id,
    decode_gauges,
)

#: The loop-record columns this module recomputes, in the order of ``Calibration.wrench``.
COLUMNS: tuple[str, ...] = ("fx", "fy", "fz", "tx", "ty", "tz")
#: ``hman.trial`` metadata key holding what the recomputation needs (one JSON object).
METADATA_KEY = "force_sensor_wrench"
_NAN_ROW = (math.nan,) * 6


@dataclass(frozen=True)
class GaugeWrench:
    """What turns a cycle's gauge frames into its wrench: the sensor's ids, calibration, bias."""

    base_id: int
    calibration: Calibration
    bias: np.ndarray

    @property
    def first_id(self) -> int:
        return can_id(self.base_id, OP_READ_GAUGES)  # the request and the first reply

    @property
    def second_id(self) -> int:
        return can_id(self.base_id, OP_GAUGES_B)

    def to_json(self) -> str:
        """The metadata value (doubles as ``repr``: they come back bit for bit)."""
        c = self.calibration
        return json.dumps(
            {
                "base_id": self.base_id,
                "matrix": c.matrix.tolist(),
                "counts_per_force": c.counts_per_force,
                "counts_per_torque": c.counts_per_torque,
                "force_unit": c.force_unit,
                "torque_unit": c.torque_unit,
                "bias": [float(b) for b in self.bias],
            }
        )

    @classmethod
    def from_metadata(cls, metadata: Mapping[str, str]) -> GaugeWrench | None:
        """From a ``hman.trial`` metadata record; None when it lacks (or garbles) the key."""
        text = metadata.get(METADATA_KEY)
        if not text:
            return None
        try:
            d = json.loads(text)
            cal = Calibration(
                d["matrix"], d["counts_per_force"], d["counts_per_torque"], d["force_unit"], d["torque_unit"]
            )
            return cls(int(d["base_id"]), cal, np.asarray(d["bias"], dtype=float).reshape(6))
        except (ValueError, KeyError, TypeError):
            return None

    @classmethod
    def of_robot(cls, robot: Any) -> GaugeWrench | None:
        """From a set-up robot's force-sensor client; None before set-up or without one."""
        client = getattr(robot, "netft", None)
        cal = getattr(client, "calibration", None)
        if cal is None:
            return None
        return cls(int(client.base), cal, np.asarray(client.bias, dtype=float).reshape(6))

    def cycles(
        self,
        first_cycle: int,
        n: int,
        frames: Sequence[tuple[int, int, bool, bytes]],
    ) -> np.ndarray:
        """The ``n × 6`` wrench of cycles ``first_cycle …`` from their frames, each
        ``(cycle, CAN id, received?, data)`` in bus order (NaN: no sample that cycle)."""
        first_id, second_id = self.first_id, self.second_id
        len_a, len_b = REPLY_LENGTH[OP_READ_GAUGES], REPLY_LENGTH[OP_GAUGES_B]
        cal, bias = self.calibration, self.bias
        out = [_NAN_ROW] * n
        first: bytes | None = None
        for cyc, cid, rx, data in frames:
            if cid == first_id:
                if not rx:  # the cycle's request: HMan.sync forgets the half and the sample
                    first = None
                    i = cyc - first_cycle
                    if 0 <= i < n:
                        out[i] = _NAN_ROW
                elif len(data) == len_a:
                    first = data
            elif cid == second_id and rx and len(data) == len_b and first is not None:
                _, sg = decode_gauges(first, data)
                first = None
                i = cyc - first_cycle
                if 0 <= i < n:
                    w = cal.wrench(sg, bias)
                    out[i] = (w.fx, w.fy, w.fz, w.tx, w.ty, w.tz)
        return np.array(out, dtype=float).reshape(n, 6)


def wrench_of_frames(
    gauge: GaugeWrench,
    first_cycle: int,
    n: int,
    cycle: np.ndarray,
    ids: np.ndarray,
    rx: np.ndarray,
    dlc: np.ndarray,
    data: np.ndarray,
) -> np.ndarray:
    """:meth:`GaugeWrench.cycles` of frames given as arrays (``data`` k × 8), in bus order: only
    the sensor's request and gauge frames become Python objects."""
    sel = np.flatnonzero((ids == gauge.first_id) | (ids == gauge.second_id))
    frames = [
        (c, i, bool(r), data[k, : min(d, 8)].tobytes())
        for k, c, i, r, d in zip(
            sel.tolist(), cycle[sel].tolist(), ids[sel].tolist(), rx[sel].tolist(), dlc[sel].tolist(), strict=True
        )
    ]
    return gauge.cycles(first_cycle, n, frames)


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal bit for bit (NaN payloads and signed zeros included)."""
    a, b = np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(b, dtype=float)
    return a.shape == b.shape and bool(np.array_equal(a.view(np.int64), b.view(np.int64)))
