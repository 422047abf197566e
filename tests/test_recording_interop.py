"""Recordings open in readers no one here wrote: the `mcap` Python package's indexed API, the ROS 2
CDR decoder of `mcap-ros2-support` (its own ros2msg parser and CDR reader), and the TypeScript
reader `@mcap/core` (tests/mcap_ts/read_recording.js, run when node is present; its packages are
installed with npm into tests/mcap_ts/node_modules on first use)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
from mcap.reader import make_reader
from recorded import record_tap

from recognition.recording import CYCLE_TOPICS, TOPICS, load
from recognition.recording.gauges import COLUMNS as GAUGE_COLUMNS

TS = Path(__file__).resolve().parent / "mcap_ts"


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return record_tap(tmp_path_factory.mktemp("interop"), "sponge")


def test_python_mcap_indexed_reader(recording: Path) -> None:
    with recording.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        schemas = {s.name: s for s in summary.schemas.values()}
        for t in TOPICS:
            assert schemas[t.schema_name].encoding == ("ros2msg" if t.batched else "jsonschema")
            if not t.batched:
                json.loads(schemas[t.schema_name].data)
        counts: dict[str, int] = {}
        last = 0
        for _schema, channel, message in reader.iter_messages():  # log-time order across chunks
            if channel.message_encoding == "json":
                json.loads(message.data)
            else:
                assert channel.message_encoding == "cdr" and message.data[:4] == b"\x00\x01\x00\x00"
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            assert message.log_time >= last
            last = message.log_time
        assert sum(counts.values()) == summary.statistics.message_count
        assert {m.name for m in reader.iter_metadata()} >= {"hman.trial", "hman.status"}
        assert {a.name for a in reader.iter_attachments()} >= {"config/hman.yaml", "hman.resolved.json"}


def test_ros2_cdr_decoder_reads_every_per_cycle_field_as_our_reader_does(recording: Path) -> None:
    """mcap-ros2-support parses our ros2msg schemas and decodes the CDR batches by itself; every
    per-cycle field, cycle by cycle, equals what recognition.recording.load returns (bit for bit,
    NaN where NaN). A schema name ROS 2 tools refuse (it once was ``hman.Wrench``) fails here.
    The sensor-frame wrench (fx … tz) is an empty sequence in a batch whose gauge frames give it
    back; where it is written, it equals ours too."""
    import numpy as np
    from mcap_ros2.decoder import DecoderFactory

    rec = load(recording)
    got: dict[str, dict[int, dict[str, float]]] = {t.topic: {} for t in CYCLE_TOPICS}
    left_out = 0
    with recording.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, msg in reader.iter_decoded_messages(topics=list(got)):
            for t in CYCLE_TOPICS:
                if t.topic != channel.topic:
                    continue
                n = len(msg.t)
                fields = [f for f in t.fields if not (f.column in GAUGE_COLUMNS and not len(getattr(msg, f.name)))]
                left_out += len(t.fields) - len(fields)
                for k in range(n):
                    got[t.topic][msg.first_cycle + k] = {f.name: getattr(msg, f.name)[k] for f in fields}
    assert left_out > 0  # the format's point: the gauge frames carry the sensor-frame wrench
    cycles = rec["cycle"].astype(int).tolist()
    for t in CYCLE_TOPICS:
        assert sorted(got[t.topic]) == cycles, t.topic
        for f in t.fields:
            if f.kind == "string":  # the action's name: the reader keeps its index in the sequence
                names = [rec.sequence[int(a)] if a >= 0 else "" for a in rec["action"]]
                assert [got[t.topic][c][f.name] for c in cycles] == names, f"{t.topic}.{f.name}"
                continue
            present = [i for i, c in enumerate(cycles) if f.name in got[t.topic][c]]
            if f.column not in GAUGE_COLUMNS:
                assert len(present) == len(cycles), f"{t.topic}.{f.name}"
            theirs = np.array([float(got[t.topic][cycles[i]][f.name]) for i in present])
            ours = np.asarray(rec[f.column or f.name], dtype=float)[present]
            assert np.array_equal(theirs, ours, equal_nan=True), f"{t.topic}.{f.name}"


def _node_ready() -> str | None:
    """None when the TypeScript reader can run, else why not."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None:
        return "node is not installed"
    need = ("@mcap/core", "fzstd", "@foxglove/rosmsg", "@foxglove/rosmsg2-serialization")
    if all((TS / "node_modules" / n).is_dir() for n in need):
        return None
    if npm is None:
        return "npm is not installed (needed once to install @mcap/core into tests/mcap_ts)"
    try:
        out = subprocess.run(
            [npm, "install", "--no-audit", "--no-fund", "--no-package-lock"],
            cwd=TS,
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )
    except subprocess.TimeoutExpired:
        return "npm install of @mcap/core timed out"
    if out.returncode != 0:
        return f"npm install of @mcap/core failed: {(out.stderr or out.stdout).strip()[-300:]}"
    return None


def test_typescript_mcap_core_reader(recording: Path) -> None:
    why = _node_ready()
    if why is not None:
        pytest.skip(why)
    out = subprocess.run(
        ["node", str(TS / "read_recording.js"), str(recording)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    ts = json.loads(out.stdout)
    rec = load(recording)
    assert ts["counts"] == {t: n for t, n in rec.counts.items() if n}
    assert ts["messageCount"] == sum(rec.counts.values())
    assert ts["ordered"]  # readMessages yields log-time order
    for t in TOPICS:
        ch = ts["channels"][t.topic]
        assert ch == {
            "messageEncoding": t.message_encoding,
            "schemaName": t.schema_name,
            "schemaEncoding": t.schema_encoding,
            "schemaTitle": t.schema_name,
        }
    assert ts["metadata"]["hman.trial"] == rec.trial
    assert ts["metadata"]["hman.status"]["status"] == "completed"
    assert ts["attachments"] == {k: len(v) for k, v in rec.attachments.items()}
    # Foxglove's ROS 2 reader decodes the batches to the values our reader gives
    first = ts["first"]["/hman/robot_state"]
    n = len(first["t"])
    assert first["first_cycle"] == int(rec["cycle"][0])
    assert first["x_normal"] == rec["x_n"][:n].tolist()
    assert first["statusword1"] == rec["sw1"][:n].astype(int).tolist()
    assert first["drives_fresh"] == [bool(v) for v in rec["drives_fresh"][:n]]
    assert ts["first"]["/hman/command"]["action_name"][0] == rec.sequence[int(rec["action"][0])]
    assert ts["first"]["/hman/dekf"]["kappa"] == rec["kappa"][:n].tolist()
    wrench = ts["first"]["/hman/wrench"]  # F⊥ to plot; fx … tz left to the gauge frames
    assert wrench["force_normal"] == rec["f_n"][:n].tolist()
    assert all(wrench[f] == [] for f in ("fx", "fy", "fz", "tx", "ty", "tz"))
    for t in TOPICS:
        if t.per_cycle:
            assert ts["samples"][t.topic] == len(rec)  # every cycle, in the batches
    can = ts["first"]["/hman/can"]
    assert len(can["data"]) == 8 * len(can["id"]) and set(can["rx"]) <= {True, False}
