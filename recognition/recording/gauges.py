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
:class:`hman_driver.codecs.netft.Calibration` from the rows the board sent, and its
``C · (sg − bias)`` is evaluated in the order ``Calibration.wrench`` uses (vectorised over the
cycles, one IEEE operation at a time), so the doubles are the driver's; the writer checks that
bit for bit on every batch before it leaves a column out.
"""

from __future__ import annotations

import json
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
)

#: The loop-record columns this module recomputes, in the order of ``Calibration.wrench``.
COLUMNS: tuple[str, ...] = ("fx", "fy", "fz", "tx", "ty", "tz")
#: ``hman.trial`` metadata key holding what the recomputation needs (one JSON object).
METADATA_KEY = "force_sensor_wrench"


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
        k = len(frames)
        data = np.zeros((k, 8), dtype=np.uint8)
        for j, (_, _, _, d) in enumerate(frames):
            d = bytes(d[:8])
            data[j, : len(d)] = np.frombuffer(d, dtype=np.uint8)
        return wrench_of_frames(
            self,
            first_cycle,
            n,
            np.fromiter((f[0] for f in frames), dtype=np.int64, count=k),
            np.fromiter((f[1] for f in frames), dtype=np.int64, count=k),
            np.fromiter((bool(f[2]) for f in frames), dtype=bool, count=k),
            np.fromiter((len(f[3]) for f in frames), dtype=np.int64, count=k),
            data,
        )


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
    """:meth:`GaugeWrench.cycles` of frames given as arrays (``data`` k × 8, zero past each
    dlc), in bus order: the writer's check and the reader's recomputation (one implementation).

    Vectorised (the writer runs it on every batch, in the loop's process for the campaign) but
    the master's rules and arithmetic exactly: among the frames that matter (the request: sent on
    the first id; a first half: received there with its length; a second half: received on the
    second id with its length) a second half completes a sample iff the frame that matters just
    before it is a first half (a request or a completion forgets the half; other frames change
    nothing); a cycle's wrench is its last request (NaN) or completion, whichever came later.
    ``C · (sg − bias)`` is summed left to right as :meth:`Calibration.wrench` does, one IEEE
    operation at a time (separate numpy multiplies and adds: no fused or reordered sums), so the
    doubles are bit for bit the driver's."""
    out = np.full((n, 6), np.nan)
    k = len(ids)
    if k == 0 or n == 0:
        return out
    ids = np.asarray(ids)
    rx = np.asarray(rx).astype(bool)
    length = np.minimum(np.asarray(dlc), 8)
    first, second = ids == gauge.first_id, ids == gauge.second_id
    request = first & ~rx
    half_a = first & rx & (length == REPLY_LENGTH[OP_READ_GAUGES])
    half_b = second & rx & (length == REPLY_LENGTH[OP_GAUGES_B])
    rel = np.flatnonzero(request | half_a | half_b)
    if rel.size == 0:
        return out
    done = np.zeros(rel.size, dtype=bool)
    done[1:] = half_b[rel[1:]] & half_a[rel[:-1]]
    b_at = rel[done]  # the completing second halves
    a_at = rel[np.flatnonzero(done) - 1]  # and their first halves
    # what each cycle ends with: its requests (NaN) and completions, in bus order
    events = np.flatnonzero(request[rel] | done)
    ev_frame = rel[events]
    ev_row = np.asarray(cycle)[ev_frame].astype(np.int64) - first_cycle
    inside = (ev_row >= 0) & (ev_row < n)
    ev_row, ev_frame = ev_row[inside], ev_frame[inside]
    if ev_row.size == 0:
        return out
    if ev_row.size == 1 or bool((ev_row[1:] >= ev_row[:-1]).all()):  # bus order is cycle order
        settles = np.flatnonzero(np.append(ev_row[1:] != ev_row[:-1], True))
        rows, last = ev_row[settles], ev_frame[settles]
    else:
        rows, last_rev = np.unique(ev_row[::-1], return_index=True)
        last = ev_frame[::-1][last_rev]  # the frame that settles each cycle
    completed = half_b[last]  # (an event on the second id is a completion)
    if not completed.any():
        return out
    b_idx = last[completed]
    a_idx = a_at[np.searchsorted(b_at, b_idx)]
    raw = np.asarray(data, dtype=np.uint8)
    ga = np.ascontiguousarray(raw[a_idx, :8]).view(">i2")  # status, sg0, sg2, sg4
    gb = np.ascontiguousarray(raw[b_idx, :6]).view(">i2")  # sg1, sg3, sg5
    sg = np.empty((b_idx.size, 6))
    sg[:, 0::2], sg[:, 1::2] = ga[:, 1:], gb
    d = sg - gauge.bias  # (int16 → double exactly, then the subtraction, as in Python)
    cal = gauge.calibration.si
    w = d[:, 0:1] * cal[:, 0]  # w[:, r] = c_r0·d0 + c_r1·d1 + … summed left to right
    for j in range(1, 6):
        w = w + d[:, j : j + 1] * cal[:, j]
    out[rows[completed]] = w
    return out


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal bit for bit (NaN payloads and signed zeros included)."""
    a, b = np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(b, dtype=float)
    return a.shape == b.shape and bool(np.array_equal(a.view(np.int64), b.view(np.int64)))
