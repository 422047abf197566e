"""The recording format (recording.schema): every loop column recorded, JSON messages valid
against their own JSON Schemas, batched CDR messages laid out as the CDR rules say and round
tripping bit for bit, no NaN in JSON, docs in step."""

from __future__ import annotations

import json
import math
import random
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from estimation.restitution import RestitutionResult
from realtime.record import COLUMNS
from recognition.recording import (
    CONTEXT,
    CYCLE_TOPICS,
    EVENTS,
    RESTITUTION,
    RESTITUTION_FIELDS,
    STATUS,
    TOPICS,
    CycleBatchEncoder,
    can_frames_message,
    context_message,
    decode_batch,
    decode_can_frames,
    event_message,
    from_time,
    json_schema,
    recorded_columns,
    restitution_message,
    schema_bytes,
    status_message,
    to_json,
    to_time,
    wire,
)
from recognition.recording.cdr import Encoder, Member, decode
from recognition.recording.schema import markdown_tables, members

ROOT = Path(__file__).resolve().parents[1]


def derived(n: int) -> dict[str, Any]:
    return {
        "qd1": np.full(n, 0.5),
        "qd2": np.full(n, -0.25),
        "drives_fresh": np.ones(n),
        "force_fresh": np.zeros(n),
        "action_name": ["tap"] * n,
        "overrun": np.zeros(n),
        "overruns": np.arange(n, dtype=float),
    }


def validate(instance: Any, schema: dict[str, Any], path: str = "$") -> None:
    """The part of JSON Schema the recording uses (type, properties, required,
    additionalProperties, items, enum, minimum, maximum): enough to catch a message that does not
    follow its schema."""
    types = schema.get("type")
    if types is not None:
        allowed = types if isinstance(types, list) else [types]
        checks = {
            "object": lambda v: isinstance(v, dict),
            "array": lambda v: isinstance(v, list),
            "string": lambda v: isinstance(v, str),
            "boolean": lambda v: isinstance(v, bool),
            "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
            "number": lambda v: isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v),
            "null": lambda v: v is None,
        }
        assert any(checks[t](instance) for t in allowed), f"{path}: {instance!r} is not {allowed}"
    if "enum" in schema:
        assert instance in schema["enum"], f"{path}: {instance!r} not in {schema['enum']}"
    if isinstance(instance, int | float) and not isinstance(instance, bool):
        if "minimum" in schema:
            assert instance >= schema["minimum"], path
        if "maximum" in schema:
            assert instance <= schema["maximum"], path
    if isinstance(instance, list) and "items" in schema:
        for i, v in enumerate(instance):
            validate(v, schema["items"], f"{path}[{i}]")
    if isinstance(instance, dict):
        props = schema.get("properties", {})
        for k in schema.get("required", []):
            assert k in instance, f"{path}: missing {k}"
        extra = schema.get("additionalProperties", True)
        for k, v in instance.items():
            if k in props:
                validate(v, props[k], f"{path}.{k}")
            elif extra is False:
                raise AssertionError(f"{path}: unexpected field {k}")
            elif isinstance(extra, dict):
                validate(v, extra, f"{path}.{k}")


def random_row(rng: random.Random, nan_every: int = 7) -> tuple[float, ...]:
    row = []
    for i, name in enumerate(COLUMNS):
        if name in ("sat_n", "sat_t", "contact", "healthy", "fresh"):
            row.append(float(rng.random() < 0.5))
        elif name in ("sw1", "sw2"):
            row.append(float(rng.randrange(0, 0xFFFF)))
        elif name == "action":
            row.append(float(rng.randrange(0, 3)))
        elif name == "t":
            row.append(rng.randrange(0, 10**6) * 1e-3)
        elif name == "wall":
            row.append(1.7e9 + rng.random() * 1e6)
        elif i % nan_every == 3 and name not in ("lateness", "compute"):
            row.append(math.nan)
        else:
            row.append(rng.uniform(-1e4, 1e4) * 10 ** rng.randrange(-12, 3))
    return tuple(row)


def test_every_loop_column_is_recorded() -> None:
    """A column added to the loop record without a field here would silently not be recorded."""
    assert recorded_columns() == set(COLUMNS), (
        f"not recorded: {sorted(set(COLUMNS) - recorded_columns())}; "
        f"unknown: {sorted(recorded_columns() - set(COLUMNS))} — add them to recognition/recording/schema.py"
    )


def test_schemas_have_names_titles_and_unique_topics() -> None:
    assert len({t.topic for t in TOPICS}) == len(TOPICS)
    assert len({t.schema_name for t in TOPICS}) == len(TOPICS)
    for t in TOPICS:
        assert t.topic.startswith("/hman/")
        if t.batched:  # ros2msg text: one "type name" per line, comments after '#'
            lines = [ln.split("#")[0].split() for ln in schema_bytes(t).decode().splitlines()]
            assert [ln for ln in lines if ln] == [
                [f"{m.type}{'[]' if m.sequence else ''}", m.name] for m in members(t)
            ]
            continue
        s = json.loads(schema_bytes(t))
        assert s["title"] == t.schema_name
        assert s["type"] == "object"
        assert set(s["required"]) <= set(s["properties"])
        # Foxglove: times are {sec, nsec}
        assert s["properties"]["timestamp"]["required"] == ["sec", "nsec"]


def test_cdr_layout_follows_the_rules_written_by_hand() -> None:
    """uint32 5, float64[] [1.5], bool[] [1, 0], string[] ["ab"]: header, alignment of each
    member to its own size from the payload's start, counts as uint32, strings with their NUL."""
    e = Encoder()
    e.scalar("uint32", 5)
    e.array("float64", np.array([1.5]))
    e.array("bool", np.array([1, 0], dtype=np.uint8))
    e.strings(["ab"])
    expected = bytes.fromhex(
        "00010000"  # CDR_LE encapsulation
        "05000000"  # uint32 at payload offset 0
        "01000000"  # float64[] count at 4
        "000000000000f83f"  # 1.5 at 8 (aligned to 8)
        "02000000"  # bool[] count at 16
        "0100"  # the two bools at 20, 21
        "0000"  # pad to 24
        "01000000"  # string[] count at 24
        "03000000616200"  # "ab" + NUL, length 3
    )
    assert e.bytes() == expected
    ms = (Member("n", "uint32"), Member("x", "float64", True), Member("b", "bool", True), Member("s", "string", True))
    back = decode(expected, ms)
    assert back["n"] == 5 and back["x"].tolist() == [1.5] and back["b"].tolist() == [1, 0] and back["s"] == ["ab"]
    with pytest.raises(ValueError, match="past the message"):
        decode(expected[:12], ms)


@pytest.mark.parametrize("seed", range(10))
def test_batches_round_trip_bit_for_bit(seed: int) -> None:
    rng = random.Random(seed)
    n = rng.randrange(1, 101)
    rows = np.array([random_row(rng) for _ in range(n)])
    rows[0, COLUMNS.index("kappa")] = math.inf  # kept: binary has no null
    msgs = CycleBatchEncoder(COLUMNS).encode(rows, 1234, derived(n))
    assert [t for t, _ in msgs] == [t.topic for t in CYCLE_TOPICS]
    back: dict[str, np.ndarray] = {}
    for topic, data in msgs:
        cycles, vals = decode_batch(topic, data)
        assert cycles.tolist() == list(range(1234, 1234 + n))
        back.update(vals)
    ints = {f.column for t in CYCLE_TOPICS for f in t.fields if f.kind != "number" and f.column}
    for i, name in enumerate(COLUMNS):
        v = rows[:, i]
        if name in ints:  # integers and flags: NaN → 0
            want = np.where(np.isfinite(v), v, 0.0)
            if name in ("sat_n", "sat_t", "contact", "healthy", "fresh"):
                want = (want != 0).astype(float)
            assert back[name].tolist() == want.tolist(), name
        else:  # bit-exact, NaN and inf included: replay depends on it
            assert back[name].tobytes() == np.ascontiguousarray(v).tobytes(), name
    assert back["kappa"][0] == math.inf
    assert back["qd1"].tolist() == [0.5] * n and back["overruns"].tolist() == list(range(n))


def test_restitution_carries_every_field_of_the_result() -> None:
    """The list is derived from estimation.RestitutionResult: a field added there is recorded."""
    names = [f.name for f in __import__("dataclasses").fields(RestitutionResult)]
    assert list(RESTITUTION_FIELDS) == names
    props = json_schema(RESTITUTION)["properties"]
    assert set(names) <= set(props)
    for k in ("poisson_ratio", "rebound_velocity", "rebound_window", "tail_time_constant", "tail_correction"):
        assert k in props  # the five the hand-kept list of format 1 had lost


def test_other_messages_follow_their_schemas() -> None:
    frames = [(1234, 1.7e9 + 0.5, 0x181, True, b"\x01\x02\xff"), (1235, 1.7e9, 0x80, False, b"")]
    data = can_frames_message(frames)
    back = decode_can_frames(data, 1e-3)
    t, cyc, ft, can_id, rx, payload = back[0]
    assert (cyc, ft, can_id, rx, payload) == (1234, 1.7e9 + 0.5, 0x181, True, b"\x01\x02\xff")
    assert t == pytest.approx(1.234)
    assert back[1][1:] == (1235, 1.7e9, 0x80, False, b"")
    validate(event_message(1.0, 1000, "action", "tap", "impact"), json_schema(EVENTS))
    validate(json.loads(to_json(context_message(1.0, 1, 0.03, None))), json_schema(CONTEXT))
    rest = RestitutionResult(
        psi=0.5, impulse_ratio=math.nan, poisson_ratio=0.4, contact_time=3.9, separation_time=None,
        t_minus=3.8, t0=3.95, t_plus=3.99, impact_velocity=0.05, rebound_velocity=-0.02,
        rebound_window=(3.991, 4.01), tail_time_constant=0.01, tail_correction=0.001,
        velocity_at_t0=0.0, restoration_impulse=0.01, deformation_momentum=0.05,
    )
    msg = json.loads(to_json(restitution_message({**__import__("dataclasses").asdict(rest), "ok": rest.ok}, tap=1)))
    validate(msg, json_schema(RESTITUTION))
    assert msg["impulse_ratio"] is None and msg["rebound_window"] == [3.991, 4.01] and msg["tap"] == 1
    timing = {
        "rate_hz": 1000.0,
        "cycles": 5,
        "lateness_us": {"median": 1.0, "p99": 2.0, "p999": 3.0, "max": math.nan},
        "compute_us": {"median": 1.0, "p99": 2.0, "p999": 3.0, "max": 4.0},
        "overruns": 0,
        "late_500us": 0,
        "skipped": 0,
    }
    st = status_message(5.0, "completed", "", timing, {"cycles_sent": 5, "ok": True}, {"stiffness": math.nan})
    assert b"NaN" not in to_json(st)
    parsed = json.loads(to_json(st))
    assert parsed["timing"]["lateness_us"]["max"] is None
    validate(
        {**parsed, "timing": {**parsed["timing"], "lateness_us": timing["compute_us"]}}, json_schema(STATUS)
    )


@pytest.mark.parametrize("seconds", [0.0, 0.001, 1.999999999, 3.0000000004, 12345.678, 1.7e9 + 0.123456])
def test_time_round_trip(seconds: float) -> None:
    t = to_time(seconds)
    assert 0 <= t["nsec"] <= 999_999_999
    assert from_time(t) == pytest.approx(seconds, abs=1e-6 if seconds > 1e6 else 1e-9)


def test_docs_list_every_topic_and_field() -> None:
    """docs/recording.md is the one place the format is written down: its tables are the
    generated ones."""
    doc = (ROOT / "docs" / "recording.md").read_text(encoding="utf-8")
    assert markdown_tables() in doc, (
        "docs/recording.md is out of step with recognition/recording/schema.py; regenerate the tables with "
        'python -c "from recognition.recording.schema import markdown_tables as m; print(m())"'
    )


def test_the_hand_off_buffer_holds_a_batch_of_cycles_with_their_frames() -> None:
    from recognition.recording.handoff import HANDOFF_CYCLES as BATCH_CYCLES

    cyc = wire.cycle_struct(len(COLUMNS))
    need = BATCH_CYCLES * (cyc.size + 12 * wire.FRAME.size) + wire.EVENT.size + wire.EVENT_TEXT_MAX
    assert need <= wire.BUFFER_SIZE


@pytest.mark.parametrize("seed", range(6))
def test_the_batch_encoder_gives_the_reference_encoders_bytes(seed: int) -> None:
    """encode() fills a layout the field-by-field CDR encoder made (the one the layout test above
    checks by hand); both must give the same bytes for any batch: lengths 1 … 100, the gauge
    columns left out or not, names of every length (each string's padding differs)."""
    rng = random.Random(100 + seed)
    lengths = (1, rng.randrange(2, 100), 100)
    enc = CycleBatchEncoder(COLUMNS, template_lengths=lengths)
    for n in lengths:
        rows = np.array([random_row(rng) for _ in range(n)])
        rows[rng.randrange(n), COLUMNS.index("x_n")] = -0.0
        extra = derived(n)
        extra["action_name"] = [rng.choice(["", "a", "ab", "abc", "tap", "sliding", "ü"]) for _ in range(n)]
        for omit in (frozenset(), frozenset(("fx", "fy", "fz", "tx", "ty", "tz"))):
            first = rng.randrange(0, 1 << 31)
            assert enc.encode(rows, first, extra, omit) == enc.encode(rows, first, extra, omit, reference=True)


def test_both_frame_stores_give_the_same_columns() -> None:
    """The in-process store (the frame hook's tuples) and the hand-off's packed wire.FRAME records
    turn the same frames into the same columns: data zero past each length, 8 bytes of a CAN FD
    payload, the id cut to the CDR field's 16 bits, counted by an absolute index."""
    from recognition.recording.frames import FrameList, PackedFrames

    frames = [
        (1.0, 0x080, b"", False),  # SYNC
        (1.25, 0x680, bytes.fromhex("0000 0064 012c 01f4"), True),
        (1.5, 0x681, bytes.fromhex("ff38 fe70 fda8"), True),
        (1.75, 0x201, b"\x01\x02\x03", False),
        (2.0, 0x18FF1234, bytes(range(12)), True),  # extended id, FD length
    ]
    packed, listed = PackedFrames(), FrameList()
    for f in frames:
        packed.add(*f)
        listed.hook(*f)
    assert len(packed) == len(listed) == 5
    a, b = packed.take(4), listed.take(4)
    for x, y in zip(a, b, strict=True):
        assert x.dtype == y.dtype and x.tolist() == y.tolist()
    assert b[4][3].tolist() == [1, 2, 3, 0, 0, 0, 0, 0] and b[3].tolist() == [0, 8, 6, 3]
    assert packed.base == listed.base == 4 and len(listed) == 1
    a, b = packed.take(1), listed.take(1)
    assert b[1].tolist() == [0x1234] and b[3].tolist() == [12] and b[4][0].tolist() == list(range(8))
    for x, y in zip(a, b, strict=True):
        assert x.tolist() == y.tolist()
