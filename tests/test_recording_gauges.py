"""The sensor-frame wrench from the gauge frames (recognition.recording.gauges): frames written by
hand from the ATI NETCANOEM manual (/work/shared/docs/ati-netcanoem.md: identifier base << 4 |
opcode, big-endian; opcode 0: status, sg0, sg2, sg4; opcode 1: sg1, sg3, sg5), the master's rules
for a cycle (the request forgets a half reply; the last completed sample counts), and the writer
leaving fx … tz out only where the frames give them back bit for bit."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hman_driver.codecs.netft import UNIT_N, UNIT_NM, Calibration
from realtime.record import COLUMNS
from recognition.recording import load
from recognition.recording.gauges import METADATA_KEY, GaugeWrench
from recognition.recording.writer import RecordingWriter

BASE = 0x68
REQUEST = FIRST = 0x680  # opcode 0: the request (sent) and the first reply (received)
SECOND = 0x681  # opcode 1
# status 0, sg0 = 100, sg2 = 300, sg4 = 500 | sg1 = -200, sg3 = -400, sg5 = -600
A = bytes.fromhex("0000 0064 012c 01f4")
B = bytes.fromhex("ff38 fe70 fda8")
# sg0 … sg5 = 1, 2, 3, 4, 5, 6
A2 = bytes.fromhex("0000 0001 0003 0005")
B2 = bytes.fromhex("0002 0004 0006")
BIAS = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)


def gauge() -> GaugeWrench:
    # 2·10⁶ counts per N on the diagonal with 10⁶ counts per unit: wrench = 2 (sg − bias)
    cal = Calibration(np.eye(6) * 2e6, 1_000_000, 1_000_000, UNIT_N, UNIT_NM)
    return GaugeWrench(BASE, cal, np.array(BIAS))


def test_a_cycle_is_its_last_complete_gauge_pair() -> None:
    frames = [
        (10, 0x080, False, b""),  # SYNC
        (10, REQUEST, False, b""),
        (10, FIRST, True, A),
        (10, SECOND, True, B),
        (11, REQUEST, False, b""),
        (11, FIRST, True, A),  # its second half never came
        (12, REQUEST, False, b""),
        (12, SECOND, True, B),  # a second half without a first (cycle 11's was forgotten)
        (13, REQUEST, False, b""),
        (13, FIRST, True, A[:7]),  # wrong length: not a reply
        (13, SECOND, True, B),
        (13, FIRST, True, A),
        (13, SECOND, True, B),
        (13, FIRST, True, A2),
        (13, SECOND, True, B2),  # the last pair of the cycle is its sample
    ]
    w = gauge().cycles(10, 4, frames)
    assert w[0].tolist() == [198.0, -404.0, 594.0, -808.0, 990.0, -1212.0]
    assert np.isnan(w[1]).all() and np.isnan(w[2]).all()
    assert w[3].tolist() == [0.0] * 6


def test_metadata_round_trip_is_exact() -> None:
    cal = Calibration([[0.1 * (i + 1) + j / 3 for j in range(6)] for i in range(6)], 1_000_000, 1000, UNIT_N, 4)
    g = GaugeWrench(BASE, cal, np.array([math.pi * k for k in range(6)]))
    back = GaugeWrench.from_metadata({METADATA_KEY: g.to_json()})
    assert back is not None and back.base_id == BASE
    assert back.calibration.si.tobytes() == cal.si.tobytes()
    assert back.bias.tobytes() == g.bias.tobytes()
    assert GaugeWrench.from_metadata({METADATA_KEY: "{not json"}) is None
    assert GaugeWrench.from_metadata({}) is None


def _write(path: Path, rows: list[tuple[float, ...]], frames: list[list[tuple[int, bytes, bool]]]) -> dict:
    w = RecordingWriter(path)
    info = {
        "period_s": 0.001,
        "columns": list(COLUMNS),
        "sequence": ["tap"],
        "metadata": {"object": "sponge", METADATA_KEY: gauge().to_json()},
    }
    w.begin(info, [])
    for seq, (row, fr) in enumerate(zip(rows, frames, strict=True)):
        for cid, data, rx in fr:
            w.frame(row[COLUMNS.index("wall")], cid, int(rx), data)
        w.cycle(seq, 3, row)
        if seq == 1:
            w.write_batch()  # two batches: cycles 0-1 and 2-3
    msg = w.end({"status": "completed", "reason": "", "handoff": {}})
    w.close()
    return msg["recorder"]


def test_the_writer_leaves_the_wrench_out_only_where_the_frames_give_it_back(tmp_path: Path) -> None:
    def row(cycle: int, wrench: tuple[float, ...]) -> tuple[float, ...]:
        vals = dict.fromkeys(COLUMNS, 0.0)
        vals.update(t=cycle * 0.001, wall=1.7e9 + cycle * 0.001, action=0.0)
        vals.update(zip(("fx", "fy", "fz", "tx", "ty", "tz"), wrench, strict=True))
        return tuple(vals[c] for c in COLUMNS)

    pair = [(REQUEST, b"", False), (FIRST, A, True), (SECOND, B, True)]
    good = (198.0, -404.0, 594.0, -808.0, 990.0, -1212.0)
    other = (198.0, -404.0, 594.0, -808.0, 990.0, -1212.5)  # not what the gauges give: must be written
    rows = [row(0, good), row(1, good), row(2, good), row(3, other)]
    counts = _write(tmp_path / "g.mcap", rows, [pair] * 4)
    assert counts["wrench_batches_from_gauges"] == 1 and counts["wrench_batches_written"] == 1
    rec = load(tmp_path / "g.mcap")
    assert rec.gauge_rows is not None and rec.gauge_rows.tolist() == [0, 1]
    got = np.column_stack([rec[c] for c in ("fx", "fy", "fz", "tx", "ty", "tz")])
    assert got.tolist() == [list(good), list(good), list(good), list(other)]
