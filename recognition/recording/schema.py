"""The recording format (version 2): topics, their schemas, and records ↔ messages.

The per-cycle topics and the CAN frames are **batched**: one message holds up to
``BATCH_CYCLES`` consecutive cycles, every field a sequence over them, encoded as ROS 2 CDR
(``cdr`` message encoding) with a ``ros2msg`` schema (:mod:`.cdr`): Foxglove and any ROS 2
decoder read them, and :func:`decode_batch` reads a field as one ``numpy`` view. The rare
messages (events, context, restitution, status) are JSON (``json``) with a JSON Schema
(``jsonschema``), following Foxglove's conventions: times are ``{"sec", "nsec"}`` objects, and a
value that is not a finite number is ``null``.

The per-cycle topics are defined field by field against the loop's record columns (the names of
``realtime/record.py: COLUMNS``; this package may not import ``realtime``, so the mapping is by
name, and a test checks that every column is covered). One table drives the encoder, the decoder,
the schemas and docs/recording.md.
"""

from __future__ import annotations

import base64
import dataclasses
import json
import struct
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from estimation.restitution import RestitutionResult

from .cdr import DTYPES as CDR_DTYPES
from .cdr import Encoder as CdrEncoder
from .cdr import Member, decode, msg_definition
from .gauges import COLUMNS as GAUGE_COLUMNS

FORMAT_VERSION = "3"
#: the formats this package reads (version 1, per-cycle JSON, is refused with that said; version 2
#: is version 3 with the sensor-frame wrench always written out)
READABLE_VERSIONS = ("2", "3")
SCHEMA_ENCODING = "jsonschema"  # the JSON topics
MESSAGE_ENCODING = "json"
BATCH_SCHEMA_ENCODING = "ros2msg"  # the batched topics
BATCH_MESSAGE_ENCODING = "cdr"
#: the most cycles in one batched message; the recorder also ends a batch whenever it finishes
#: a chunk (every FLUSH_INTERVAL_S) and at a gap in the cycle numbers, so a batch never holds
#: data a SIGKILL would otherwise have kept, and its cycles are consecutive
BATCH_CYCLES = 100

#: Metadata record names: the trial description at the start, the closing status at the end,
#: and the note ``hman recover`` adds to a rewritten file.
META_TRIAL = "hman.trial"
META_STATUS = "hman.status"
META_RECOVERED = "hman.recovered"
#: The effective config (files + command-line overrides) as JSON: what ``hman replay`` reloads.
RESOLVED_CONFIG = "hman.resolved.json"

Kind = Literal["number", "integer", "boolean", "string"]


@dataclass(frozen=True)
class Field:
    """One message field. ``column`` is the loop-record column it comes from; ``None`` for a
    value the recorder derives (see ``derived``)."""

    name: str
    kind: Kind
    column: str | None
    unit: str
    doc: str
    derived: str = ""  # how the recorder computes a field that is not a column


@dataclass(frozen=True)
class Topic:
    topic: str
    schema_name: str
    doc: str
    fields: tuple[Field, ...] = ()
    per_cycle: bool = False
    extra_schema: Mapping[str, Any] | None = None  # full JSON Schema of a JSON topic
    batch_members: tuple[Member, ...] = ()  # the CDR members of a batched topic that is not per cycle

    @property
    def batched(self) -> bool:
        """CDR messages of many cycles (the per-cycle topics and the CAN frames), else JSON."""
        return self.per_cycle or bool(self.batch_members)

    @property
    def schema_encoding(self) -> str:
        return BATCH_SCHEMA_ENCODING if self.batched else SCHEMA_ENCODING

    @property
    def message_encoding(self) -> str:
        return BATCH_MESSAGE_ENCODING if self.batched else MESSAGE_ENCODING


def _f(name: str, column: str | None, unit: str, doc: str, kind: Kind = "number", derived: str = "") -> Field:
    return Field(name, kind, column, unit, doc, derived)


ROBOT_STATE = Topic(
    "/hman/robot_state",
    "hman/msg/RobotState",  # a ROS 2 type name (package/msg/Type): the CDR schema is ros2msg
    "Measured finger state (finger frame) and motor space, one per cycle.",
    (
        _f("x_normal", "x_n", "m", "finger position x⊥ (+ into the object)"),
        _f("x_tangential", "x_t", "m", "finger position x∥"),
        _f("v_normal", "v_n", "m/s", "finger velocity ẋ⊥ (drive velocity if mapped, else finite difference)"),
        _f("v_tangential", "v_t", "m/s", "finger velocity ẋ∥"),
        _f("q1", "q1", "rad", "motor 1 angle (drive direction, zeroed at home)"),
        _f("q2", "q2", "rad", "motor 2 angle"),
        _f(
            "qd1",
            None,
            "rad/s",
            "motor 1 velocity",
            derived="inverse kinematics of (ẋ⊥, ẋ∥): the same source as the finger velocity",
        ),
        _f("qd2", None, "rad/s", "motor 2 velocity", derived="as qd1"),
        _f("tau1", "tau1", "N·m", "motor 1 torque actual (0x6077)"),
        _f("tau2", "tau2", "N·m", "motor 2 torque actual"),
        _f("statusword1", "sw1", "", "drive 1 CiA 402 statusword (0x6041)", "integer"),
        _f("statusword2", "sw2", "", "drive 2 CiA 402 statusword", "integer"),
        _f(
            "drives_fresh",
            None,
            "",
            "both drives' cyclic TPDOs arrived this cycle (the DEKF stepped)",
            "boolean",
            derived="HMan.stats.missed_drive_cycles did not grow this cycle",
        ),
    ),
    per_cycle=True,
)

#: the sensor-frame wrench columns are left out (empty) of a batch whose gauge frames give them back
_FROM_GAUGES = "empty in a batch where /hman/can's gauge frames give it back bit for bit (recognition.recording.gauges)"

WRENCH = Topic(
    "/hman/wrench",
    "hman/msg/Wrench",  # a ROS 2 type name (package/msg/Type): the CDR schema is ros2msg
    "Measured wrench: the raw (biased) sensor-frame sample and the contact force in the finger frame.",
    (
        _f(
            "fx",
            "fx",
            "N",
            "sensor-frame force x = C·(sg − bias) (NaN if no sample arrived this cycle); "
            f"{_FROM_GAUGES}",
        ),
        _f("fy", "fy", "N", f"sensor-frame force y; {_FROM_GAUGES}"),
        _f("fz", "fz", "N", f"sensor-frame force z; {_FROM_GAUGES}"),
        _f("tx", "tx", "N·m", f"sensor-frame torque x; {_FROM_GAUGES}"),
        _f("ty", "ty", "N·m", f"sensor-frame torque y; {_FROM_GAUGES}"),
        _f("tz", "tz", "N·m", f"sensor-frame torque z; {_FROM_GAUGES}"),
        _f("force_normal", "f_n", "N", "contact force f⊥ on the object (held from the last sample if none)"),
        _f("force_tangential", "f_t", "N", "contact force f∥"),
        _f(
            "force_fresh",
            None,
            "",
            "this cycle's force sample arrived",
            "boolean",
            derived="HMan.stats.missed_force_cycles did not grow this cycle",
        ),
    ),
    per_cycle=True,
)

COMMAND = Topic(
    "/hman/command",
    "hman/msg/Command",  # a ROS 2 type name (package/msg/Type): the CDR schema is ros2msg
    "The controller's output u = ι + φ (applied, after the drives' quantisation) and its reference.",
    (
        _f(
            "u_normal",
            "u_n",
            "N",
            "command u⊥ as sent (after the drives' quantisation); it acts, and the DEKF gets it, "
            "loop.actuation_delay_cycles + 1 cycles later",
        ),
        _f("u_tangential", "u_t", "N", "applied command u∥"),
        _f("iota_normal", "iota_n", "N", "feed-forward ι⊥ = f̂⊥"),
        _f("iota_tangential", "iota_t", "N", "feed-forward ι∥"),
        _f("phi_normal", "phi_n", "N", "feedback φ⊥ = −KP e − KD ė"),
        _f("phi_tangential", "phi_t", "N", "feedback φ∥"),
        _f("saturated_normal", "sat_n", "", "u⊥ clipped at ±M", "boolean"),
        _f("saturated_tangential", "sat_t", "", "u∥ clipped at ±M", "boolean"),
        _f("r_normal", "r_n", "m", "reference x⊥"),
        _f("rd_normal", "rd_n", "m/s", "reference ẋ⊥"),
        _f("r_tangential", "r_t", "m", "reference x∥"),
        _f("rd_tangential", "rd_t", "m/s", "reference ẋ∥"),
        _f("action_index", "action", "", "index of the running action in the trial's sequence", "integer"),
        _f(
            "action_name",
            None,
            "",
            "name of the running action",
            "string",
            derived="metadata hman.trial → sequence[action_index]",
        ),
    ),
    per_cycle=True,
)

DEKF = Topic(
    "/hman/dekf",
    "hman/msg/DekfEstimate",  # a ROS 2 type name (package/msg/Type): the CDR schema is ros2msg
    "Dual EKF output after this cycle's step: ξ̂ = [x⊥, ẋ⊥, x∥, ẋ∥, μ], θ̂ = [F0, κ, d], covariance diagonals.",
    (
        _f("x_normal", "xh_n", "m", "ξ̂: x̂⊥"),
        _f("v_normal", "vh_n", "m/s", "ξ̂: ẋ̂⊥"),
        _f("x_tangential", "xh_t", "m", "ξ̂: x̂∥"),
        _f("v_tangential", "vh_t", "m/s", "ξ̂: ẋ̂∥"),
        _f("mu", "mu", "", "ξ̂: μ̂, friction coefficient"),
        _f("f0", "f0", "N", "θ̂: F̂0 (rest force)"),
        _f("kappa", "kappa", "N/m", "θ̂: κ̂ (stiffness)"),
        _f("d", "d", "N·s/m", "θ̂: d̂ (viscosity)"),
        _f("p_x_normal", "p_xn", "m²", "P_ξ diagonal: x⊥"),
        _f("p_v_normal", "p_vn", "(m/s)²", "P_ξ diagonal: ẋ⊥"),
        _f("p_x_tangential", "p_xt", "m²", "P_ξ diagonal: x∥"),
        _f("p_v_tangential", "p_vt", "(m/s)²", "P_ξ diagonal: ẋ∥"),
        _f("p_mu", "p_mu", "", "P_ξ diagonal: μ"),
        _f("p_f0", "p_f0", "N²", "P_θ diagonal: F0"),
        _f("p_kappa", "p_kappa", "(N/m)²", "P_θ diagonal: κ"),
        _f("p_d", "p_d", "(N·s/m)²", "P_θ diagonal: d"),
        _f("force_normal", "fh_n", "N", "estimated contact force f̂⊥ (0 when unhealthy)"),
        _f("force_tangential", "fh_t", "N", "estimated contact force f̂∥"),
        _f(
            "healthy",
            "healthy",
            "",
            "the filter has not diverged (its estimate drives the controller)",
            "boolean",
        ),
        _f(
            "in_contact", "contact", "", "f⊥ > estimator.contact_force_n (the DEKF's contact flag)", "boolean"
        ),
        _f(
            "origin",
            "origin",
            "m",
            "x⊥ origin of the filter (0 = home, then the surface after the re-base): the filter sees "
            "x⊥ − origin and F̂0 is relative to it; x_normal above is absolute",
        ),
    ),
    per_cycle=True,
)

TIMING = Topic(
    "/hman/timing",
    "hman/msg/CycleTiming",  # a ROS 2 type name (package/msg/Type): the CDR schema is ros2msg
    "Per-cycle timing of the loop.",
    (
        _f("wall", "wall", "s", "wall-clock time of the cycle's wake-up, since the Unix epoch (the message's log time is its first)"),
        _f("lateness", "lateness", "s", "how late the cycle started after its deadline"),
        _f("compute", "compute", "s", "wake-up to the command sent and the estimates updated"),
        _f("complete", "fresh", "", "all of the cycle's frames (drives and force) arrived", "boolean"),
        _f(
            "overrun",
            None,
            "",
            "the cycle ended after the next deadline",
            "boolean",
            derived="lateness + compute > period",
        ),
        _f(
            "overruns",
            None,
            "",
            "overruns so far in the trial",
            "integer",
            derived="running count of overrun",
        ),
    ),
    per_cycle=True,
)

CYCLE_TOPICS: tuple[Topic, ...] = (ROBOT_STATE, WRENCH, COMMAND, DEKF, TIMING)

# ---------------------------------------------------------------------------- JSON Schema pieces
TIME_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "time",
    "description": "Timestamp as seconds and nanoseconds (Foxglove convention)",
    "properties": {
        "sec": {"type": "integer"},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
    "required": ["sec", "nsec"],
    "additionalProperties": False,
}
NUMBER_OR_NULL: dict[str, Any] = {"type": ["number", "null"]}
_TIMESTAMP_DOC = "robot time of the cycle (cycle × period since the cyclic phase began)"


def _kind_schema(kind: Kind) -> dict[str, Any]:
    if kind == "number":
        return dict(NUMBER_OR_NULL)
    return {"type": kind}


def _object(title: str, doc: str, props: Mapping[str, Any], required: Sequence[str]) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": doc,
        "type": "object",
        "properties": dict(props),
        "required": list(required),
        "additionalProperties": False,
    }


_QUANTILES = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("median", "p99", "p999", "max")},
    "required": ["median", "p99", "p999", "max"],
}

CAN_FRAME = Topic(
    "/hman/can",
    "hman/msg/CanFrames",  # a ROS 2 type name (package/msg/Type): the CDR schema is ros2msg
    "Every cyclic CAN frame both ways, as the master sent or received them, in order (SYNC, force "
    "request, TPDOs and force data received, RPDOs), batched like the per-cycle topics: frame i of a "
    "message is cycle[i], time[i], id[i], rx[i], dlc[i] and data[8i : 8i + dlc[i]]. The frames sent "
    "after the last cycle (zero torque) belong to the cycle after it.",
    batch_members=(
        Member("cycle", "uint32", True, "the cycle the frame belongs to"),
        Member("time", "float64", True, "the frame's own wall-clock time (python-can timestamp) [s since the Unix epoch]"),
        Member("id", "uint16", True, "arbitration id (11-bit)"),
        Member("rx", "bool", True, "received by the master (else sent by it)"),
        Member("dlc", "uint8", True, "data length"),
        Member("data", "uint8", True, "payload, 8 bytes a frame, zero past its dlc"),
    ),
)

EVENTS = Topic(
    "/hman/events",
    "hman.TrialEvent",
    "Trial events: action start/end and phases, contact, supervisor reactions, driver faults, recorder notes.",
    extra_schema=_object(
        "hman.TrialEvent",
        "Something that happened during the trial",
        {
            "timestamp": {**TIME_SCHEMA, "description": "robot time of the event"},
            "cycle": {"type": "integer"},
            "source": {
                "type": "string",
                "enum": ["trial", "action", "supervisor", "driver", "recorder"],
                "description": "trial: derived action start/end and contact; action: an action's phase; "
                "supervisor: safety stop or interruption; driver: EMCY/error frames; recorder: hand-off notes",
            },
            "action": {"type": "string", "description": "action name (or the driver event kind)"},
            "what": {"type": "string"},
        },
        ["timestamp", "cycle", "source", "action", "what"],
    ),
)

def _attribute_docs(cls: type) -> dict[str, str]:
    """The docstrings under a dataclass's fields (PEP 257 attribute docstrings), by field name."""
    import ast
    import inspect
    import itertools
    import textwrap

    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError, SyntaxError):  # no source (e.g. frozen): no docs, still the fields
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs: dict[str, str] = {}
    for node, nxt in itertools.pairwise(body):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _annotation_schema(annotation: str) -> dict[str, Any]:
    """JSON Schema of a RestitutionResult field from its annotation (a string: the module uses
    postponed annotations). A new kind of annotation is an error here, not a silent gap."""
    a = annotation.replace(" ", "")
    if a in ("float", "float|None"):
        return dict(NUMBER_OR_NULL)
    if a == "str":
        return {"type": "string"}
    if a in ("tuple[float,float]", "tuple[float,float]|None"):
        return {"type": ["array", "null"], "items": NUMBER_OR_NULL, "minItems": 2, "maxItems": 2}
    raise TypeError(f"RestitutionResult field annotation {annotation!r}: add it to recognition/recording/schema.py")


#: every field of estimation.restitution.RestitutionResult, in order (derived, not listed by hand)
RESTITUTION_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(RestitutionResult))
_REST_DOCS = _attribute_docs(RestitutionResult)
RESTITUTION = Topic(
    "/hman/restitution",
    "hman.Restitution",
    "A tap's restitution estimate (every field of estimation.RestitutionResult, plus ok and the tap's "
    "index), written as soon as the tap is evaluated: one message per tap.",
    extra_schema=_object(
        "hman.Restitution",
        "Coefficient of restitution from one tap (paper eq. 3); times are robot time in s",
        {
            "timestamp": {**TIME_SCHEMA, "description": "robot time of first contact"},
            "tap": {"type": "integer", "description": "0 for the trial's first tap, 1 for the next …"},
            **{
                f.name: {**_annotation_schema(str(f.type)), "description": _REST_DOCS.get(f.name, "")}
                for f in dataclasses.fields(RestitutionResult)
            },
            "ok": {"type": "boolean", "description": "ψ was computed"},
        },
        ["timestamp", "tap", *RESTITUTION_FIELDS, "ok"],
    ),
)

STATUS = Topic(
    "/hman/status",
    "hman.TrialStatus",
    "The closing status: completed / aborted / truncated and why, the loop's timing summary, recorder counts.",
    extra_schema=_object(
        "hman.TrialStatus",
        "How the trial and its recording ended",
        {
            "timestamp": {**TIME_SCHEMA, "description": "robot time of the last cycle"},
            "status": {"type": "string", "enum": ["completed", "aborted", "truncated"]},
            "reason": {"type": "string"},
            "timing": {
                "type": ["object", "null"],
                "description": "realtime.stats.TimingSummary (µs quantiles)",
                "properties": {
                    "rate_hz": {"type": "number"},
                    "cycles": {"type": "integer"},
                    "lateness_us": _QUANTILES,
                    "compute_us": _QUANTILES,
                    "overruns": {"type": "integer"},
                    "late_500us": {"type": "integer"},
                    "skipped": {"type": "integer"},
                },
            },
            "recorder": {
                "type": "object",
                "description": "what the loop handed over vs what the recorder received and wrote",
                "additionalProperties": {"type": ["integer", "number", "boolean", "string", "null"]},
            },
            "estimates": {"type": "object", "additionalProperties": dict(NUMBER_OR_NULL)},
        },
        ["timestamp", "status", "reason", "timing", "recorder", "estimates"],
    ),
)

CONTEXT = Topic(
    "/hman/context",
    "hman.TrialContext",
    "What the actions share that the estimator depends on (the surface found, the probe's stiffness); "
    "written whenever it changes. hman replay re-bases the DEKF from it exactly as the loop did.",
    extra_schema=_object(
        "hman.TrialContext",
        "realtime.actions.Context values after a change",
        {
            "timestamp": {**TIME_SCHEMA, "description": "robot time of the cycle that changed them"},
            "cycle": {"type": "integer"},
            "surface_x": {**NUMBER_OR_NULL, "description": "x⊥ of the surface (null: not found yet) [m]"},
            "kappa_probe": {**NUMBER_OR_NULL, "description": "the surface search's probe stiffness [N/m]"},
        },
        ["timestamp", "cycle", "surface_x", "kappa_probe"],
    ),
)

TOPICS: tuple[Topic, ...] = (*CYCLE_TOPICS, CAN_FRAME, EVENTS, CONTEXT, RESTITUTION, STATUS)
TOPIC_BY_NAME: dict[str, Topic] = {t.topic: t for t in TOPICS}


_ROS_TYPE: dict[str, str] = {"number": "float64", "integer": "int32", "boolean": "bool", "string": "string"}
_FIRST_CYCLE = Member("first_cycle", "uint32", False, "cycle number of the first sample; the others follow one by one")
_T = Member("t", "float64", True, "robot time of each cycle (cycle × period since the cyclic phase began) [s]")


def members(t: Topic) -> tuple[Member, ...]:
    """The CDR members of a batched topic, in order (per-cycle topics: from their field table)."""
    if not t.per_cycle:
        return t.batch_members
    return (
        _FIRST_CYCLE,
        _T,
        *(
            Member(f.name, _ROS_TYPE[f.kind], True, f"{f.doc}{f' [{f.unit}]' if f.unit else ''}")
            for f in t.fields
        ),
    )


def row_json_schema(t: Topic) -> dict[str, Any]:
    """The JSON Schema of one cycle of a per-cycle topic as a single JSON message (``timestamp``,
    ``cycle``, then its fields): what the live view sends, one row at a time, where the file
    batches the same fields into CDR arrays."""
    if not t.per_cycle:
        raise ValueError(f"{t.topic} is not a per-cycle topic")
    props: dict[str, Any] = {
        "timestamp": {**TIME_SCHEMA, "description": _TIMESTAMP_DOC},
        "cycle": {"type": "integer", "description": "cycle number (timestamp / period)"},
    }
    for f in t.fields:
        props[f.name] = {**_kind_schema(f.kind), "description": f"{f.doc}{f' [{f.unit}]' if f.unit else ''}"}
    return _object(t.schema_name, t.doc, props, list(props))


def json_schema(t: Topic) -> dict[str, Any]:
    """The JSON Schema of a JSON topic ``t``."""
    if t.extra_schema is None:
        raise ValueError(f"{t.topic} is a batched CDR topic: its schema is ros2msg text (schema_bytes)")
    return dict(t.extra_schema)


def schema_bytes(t: Topic) -> bytes:
    """The MCAP schema record's data: ros2msg text for a batched topic, else the JSON Schema."""
    if t.batched:
        return msg_definition(members(t), f"{t.schema_name}: {t.doc}").encode()
    return json.dumps(json_schema(t), ensure_ascii=False, separators=(",", ":")).encode()


def recorded_columns() -> set[str]:
    """Loop-record columns the per-cycle topics carry (``t`` in every one of them)."""
    return {"t"} | {f.column for t in CYCLE_TOPICS for f in t.fields if f.column}


# ---------------------------------------------------------------------------- values and times
_dumps = json.JSONEncoder(allow_nan=False, ensure_ascii=False, separators=(",", ":")).encode


def to_json(msg: Mapping[str, Any]) -> bytes:
    """A message as compact JSON; raises ValueError on a NaN that slipped through (never write one)."""
    return _dumps(msg).encode()


def num(v: float | None) -> float | None:
    """A finite float, or None (JSON null) for NaN/±inf/None."""
    if v is None:
        return None
    v = float(v)
    return v if v - v == 0.0 else None


def to_time(seconds: float) -> dict[str, int]:
    """Seconds → ``{"sec", "nsec"}`` (non-finite → zero)."""
    if seconds - seconds != 0.0:
        return {"sec": 0, "nsec": 0}
    ns = round(seconds * 1e9)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def from_time(t: Mapping[str, int]) -> float:
    return t["sec"] + t["nsec"] * 1e-9


def to_ns(seconds: float) -> int:
    """Seconds (e.g. since the Unix epoch) → integer nanoseconds for an MCAP log time."""
    return round(seconds * 1e9) if seconds - seconds == 0.0 else 0


def b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def unb64(text: str) -> bytes:
    return base64.b64decode(text)


# ---------------------------------------------------------------------------- batched encode/decode
def _typed(kind: Kind, v: np.ndarray) -> np.ndarray:
    """A column of the loop's doubles as the field's CDR element type. Numbers stay the loop's
    doubles bit for bit (NaN too: CDR has no null); integers and flags are NaN → 0 / false."""
    if kind == "number":
        return v
    finite = np.isfinite(v)
    if kind == "integer":
        return np.where(finite, v, 0.0).astype(np.int32)
    return (finite & (v != 0.0)).astype(np.uint8)


#: a batch message's layout for ``n`` cycles: its bytes with every sequence zero-filled, where
#: ``first_cycle`` goes, each sequence's (offset, dtype, kind, column index or derived name), and
#: the trailing string field, if any: (field, column index or None)
_Layout = tuple[str, bytes, int, list[tuple[int, np.dtype, Kind, int | str]], tuple[Field, int | None] | None]


def _grouped(slots: list[tuple[int, np.dtype, Kind, Any]], n: int) -> list[tuple[int, np.dtype, Any, Any]]:
    """Runs of float64 sequences of loop columns that follow each other in the message (each
    after its uint32 length and 4 bytes of padding: 8 n + 8 apart) as one ``columns`` slot."""
    f8 = CDR_DTYPES["float64"]
    stride = 8 * n + 8
    out: list[tuple[int, np.dtype, Any, Any]] = []
    run: list[tuple[int, int]] = []  # (offset, column)

    def close() -> None:
        if len(run) > 1:
            out.append((run[0][0], f8, "columns", (np.array([c for _, c in run]), stride)))
        elif run:
            out.append((run[0][0], f8, "number", run[0][1]))
        run.clear()

    for off, dt, kind, src in slots:
        if kind == "number" and dt == f8 and isinstance(src, int):
            if run and off != run[-1][0] + stride:
                close()
            run.append((off, src))
            continue
        close()
        out.append((off, dt, kind, src))
    close()
    return out


class CycleBatchEncoder:
    """Loop records (an ``n × len(columns)`` array) + the recorder's derived fields → one CDR
    message per per-cycle topic for those ``n`` consecutive cycles.

    The per-field work of :class:`.cdr.Encoder` (alignment, lengths, copies into a growing
    buffer) is done once per batch length: it encodes zero-filled columns with that encoder
    (``encode(…, reference=True)`` is that encoding of real values) and notes where each
    sequence's data went; a batch is then that template with the values assigned in place (one
    numpy copy per field, or per run of float64 columns). The layout is the reference encoder's
    own, so the bytes are the same (tests/test_recording_format.py compares the two)."""

    def __init__(self, columns: Sequence[str], template_lengths: Collection[int] = (BATCH_CYCLES,)) -> None:
        """``template_lengths``: the batch lengths worth a layout (a full batch; the partial
        ones a flush or a gap leaves have lengths that rarely repeat: those go field by field)."""
        self.template_lengths = frozenset(template_lengths)
        index = {c: i for i, c in enumerate(columns)}
        missing = sorted(recorded_columns() - set(index))
        if missing:
            raise ValueError(f"loop record lacks columns the recording format needs: {', '.join(missing)}")
        self.i_t = index["t"]
        self.plan = [
            (t.topic, [(f, index[f.column] if f.column else None) for f in t.fields]) for t in CYCLE_TOPICS
        ]
        self._layouts: dict[tuple[int, frozenset[str]], list[_Layout]] = {}

    def encode(
        self,
        rows: np.ndarray,
        first_cycle: int,
        derived: Mapping[str, Any],
        omit: frozenset[str] = frozenset(),
        *,
        reference: bool = False,
    ) -> list[tuple[str, bytes]]:
        """(topic, message) for the batch; ``derived`` holds the derived fields (arrays, or a
        list of str for a string field) by name; the columns in ``omit`` go as empty sequences.
        ``reference``: field by field with :class:`.cdr.Encoder` (what the layouts come from)."""
        n = len(rows)
        if reference or n not in self.template_lengths:
            return self._encode_fields(rows, first_cycle, derived, omit)
        layouts = self._layouts.get((n, omit))
        if layouts is None:
            layouts = self._layouts[(n, omit)] = self._compile(n, omit)
        out = []
        for topic, template, at_first, slots, strings in layouts:
            buf = bytearray(template)
            _U32.pack_into(buf, at_first, first_cycle)
            for off, dt, kind, src in slots:
                if kind == "columns":  # consecutive float64 sequences of loop columns: one copy
                    cols, stride = src
                    dst = np.ndarray((len(cols), n), dtype=dt, buffer=buf, offset=off, strides=(stride, 8))
                    dst[:] = rows[:, cols].T
                    continue
                v = rows[:, src] if isinstance(src, int) else derived[src]
                dst = np.frombuffer(buf, dtype=dt, count=n, offset=off)
                dst[:] = v if kind == "number" else _typed(kind, np.asarray(v, dtype=float))
            dst = None  # (no view may be left on buf: the strings make it grow)
            if strings is not None:
                f, i = strings
                e = CdrEncoder()
                e.buf = buf  # (its alignment counts from the payload's start: the template's)
                e.strings(rows[:, i] if i is not None else derived[f.name])
            out.append((topic, bytes(buf)))
        return out

    def _compile(self, n: int, omit: frozenset[str]) -> list[_Layout]:
        """Each topic's layout for ``n`` cycles, from the reference encoder."""
        out: list[_Layout] = []
        for topic, fields in self.plan:
            e = CdrEncoder()
            at_first = len(e.buf)  # uint32: aligned at the payload's start
            e.scalar("uint32", 0)
            slots: list[tuple[int, np.dtype, Kind, int | str]] = []
            e.array("float64", np.zeros(n))
            slots.append((len(e.buf) - 8 * n, CDR_DTYPES["float64"], "number", self.i_t))
            strings: tuple[Field, int | None] | None = None
            for f, i in fields:
                if strings is not None:  # a field after a string: the template cannot hold it
                    raise ValueError(f"{topic}: string field {strings[0].name} must be the last")
                if f.column in omit:
                    e.array(_ROS_TYPE[f.kind], _EMPTY)
                elif f.kind == "string":
                    strings = (f, i)
                else:
                    dt = CDR_DTYPES[_ROS_TYPE[f.kind]]
                    e.array(_ROS_TYPE[f.kind], np.zeros(n, dt))
                    slots.append((len(e.buf) - dt.itemsize * n, dt, f.kind, i if i is not None else f.name))
            out.append((topic, e.bytes(), at_first, _grouped(slots, n), strings))
        return out

    def _encode_fields(
        self, rows: np.ndarray, first_cycle: int, derived: Mapping[str, Any], omit: frozenset[str]
    ) -> list[tuple[str, bytes]]:
        t = np.ascontiguousarray(rows[:, self.i_t])
        out = []
        for topic, fields in self.plan:
            e = CdrEncoder()
            e.scalar("uint32", first_cycle)
            e.array("float64", t)
            for f, i in fields:
                v = rows[:, i] if i is not None else derived[f.name]
                if f.column in omit:
                    e.array(_ROS_TYPE[f.kind], _EMPTY)
                elif f.kind == "string":
                    e.strings(v)
                else:
                    e.array(_ROS_TYPE[f.kind], _typed(f.kind, np.asarray(v, dtype=float)))
            out.append((topic, e.bytes()))
        return out


_U32 = struct.Struct("<I")
_PLANS: dict[str, tuple[tuple[Member, ...], list[tuple[Field, str]]]] = {}
GAUGE_SET = frozenset(GAUGE_COLUMNS)
_EMPTY = np.zeros(0)
#: the decoded batch's marker of cycles whose sensor-frame wrench was left out (see .gauges)
FROM_GAUGES = "_wrench_from_gauges"


def decode_batch(
    topic: str, data: bytes | memoryview, columns: frozenset[str] | None = None
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A per-cycle topic's message → (cycle numbers, values by column name — derived fields by
    field name — as float arrays); with ``columns``, only those (``t`` always). String fields are
    left out. Raises ValueError if damaged."""
    t = TOPIC_BY_NAME[topic]
    plan = _PLANS.get(topic)
    if plan is None:
        plan = _PLANS[topic] = (members(t), [(f, f.column or f.name) for f in t.fields if f.kind != "string"])
    ms, fields = plan
    if columns is not None:
        fields = [(f, key) for f, key in fields if key in columns]
        want = frozenset(["first_cycle", "t", *(f.name for f, _ in fields)])
    else:
        want = None
    raw = decode(data, ms, want)
    n = raw["t"].size
    out: dict[str, np.ndarray] = {"t": raw["t"]}
    left_out = False
    for f, key in fields:
        v = raw[f.name]
        if v.size == 0 and n and f.column in GAUGE_COLUMNS:  # left out: the reader recomputes it
            left_out = True
            v = np.full(n, np.nan)
        elif v.size != n:
            raise ValueError(f"{topic}: field {f.name} has {v.size} values for {n} cycles")
        out[key] = v.astype(float) if f.kind != "number" else v
    if t is WRENCH and (columns is None or not GAUGE_SET.isdisjoint(columns)):
        out[FROM_GAUGES] = np.full(n, 1.0 if left_out else 0.0)
    return np.arange(raw["first_cycle"], raw["first_cycle"] + n, dtype=np.int64), out


def topics_for(columns: frozenset[str]) -> list[str]:
    """The per-cycle topics holding any of ``columns`` (loop-record or derived field names)."""
    return [t.topic for t in CYCLE_TOPICS if any((f.column or f.name) in columns for f in t.fields)]


def can_frames_message(frames: Sequence[tuple[int, float, int, bool, bytes]]) -> bytes:
    """Frames, each (cycle, wall-clock time, CAN id, received?, data), as one CDR message."""
    n = len(frames)
    data = np.zeros((n, 8), dtype=np.uint8)
    for i, fr in enumerate(frames):
        d = fr[4][:8]
        data[i, : len(d)] = np.frombuffer(d, dtype=np.uint8)
    return can_frames_arrays(
        np.fromiter((f[0] for f in frames), dtype=np.uint32, count=n),
        np.fromiter((f[1] for f in frames), dtype=float, count=n),
        np.fromiter((f[2] for f in frames), dtype=np.uint16, count=n),
        np.fromiter((bool(f[3]) for f in frames), dtype=np.uint8, count=n),
        np.fromiter((min(len(f[4]), 8) for f in frames), dtype=np.uint8, count=n),
        data,
    )


def can_frames_arrays(
    cycle: np.ndarray, time: np.ndarray, ids: np.ndarray, rx: np.ndarray, dlc: np.ndarray, data: np.ndarray
) -> bytes:
    """Frames as columns (``data``: n × 8 bytes, zero past each dlc) → one CDR message."""
    e = CdrEncoder()
    e.array("uint32", cycle)
    e.array("float64", time)
    e.array("uint16", ids)
    e.array("bool", rx)
    e.array("uint8", np.minimum(dlc, 8))
    e.array("uint8", np.ascontiguousarray(data, dtype=np.uint8).reshape(-1))
    return e.bytes()


def decode_can_frames(data: bytes | memoryview, period_s: float) -> list[tuple[float, int, float, int, bool, bytes]]:
    """A /hman/can message → [(robot time, cycle, frame time, id, rx, data), …]."""
    m = decode(data, CAN_FRAME.batch_members)
    n = m["cycle"].size
    if not all(m[k].size == n for k in ("time", "id", "rx", "dlc")) or m["data"].size != 8 * n:
        raise ValueError("/hman/can: its sequences differ in length")
    payload = m["data"].tobytes()
    return [
        (c * period_s, c, ft, can_id, bool(rx), payload[8 * i : 8 * i + min(dlc, 8)])
        for i, (c, ft, can_id, rx, dlc) in enumerate(
            zip(
                m["cycle"].tolist(),
                m["time"].tolist(),
                m["id"].tolist(),
                m["rx"].tolist(),
                m["dlc"].tolist(),
                strict=True,
            )
        )
    ]


# ---------------------------------------------------------------------------- other messages
def event_message(t: float, cycle: int, source: str, action: str, what: str) -> dict[str, Any]:
    return {"timestamp": to_time(t), "cycle": cycle, "source": source, "action": action, "what": what}


def context_message(
    t: float, cycle: int, surface_x: float | None, kappa_probe: float | None
) -> dict[str, Any]:
    return {
        "timestamp": to_time(t),
        "cycle": cycle,
        "surface_x": num(surface_x),
        "kappa_probe": num(kappa_probe),
    }


def restitution_message(result: Mapping[str, Any], tap: int = 0) -> dict[str, Any]:
    """From ``dataclasses.asdict(RestitutionResult)``: every field, NaN → null, plus ``ok``."""
    t = result.get("contact_time")
    msg: dict[str, Any] = {"timestamp": to_time(t if t is not None else 0.0), "tap": int(tap)}
    for k in RESTITUTION_FIELDS:
        msg[k] = _clean(result.get(k))
    msg["reason"] = str(result.get("reason") or "")
    msg["ok"] = bool(result.get("ok", result.get("psi") is not None))
    return msg


def _clean(v: Any) -> Any:
    """Plain JSON-able data with NaN/inf → null, recursively."""
    if isinstance(v, float | np.floating):
        return num(v)
    if isinstance(v, Mapping):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    return v


def status_message(
    t: float,
    status: str,
    reason: str,
    timing: Mapping[str, Any] | None,
    recorder: Mapping[str, Any],
    estimates: Mapping[str, float],
) -> dict[str, Any]:
    return {
        "timestamp": to_time(t),
        "status": status,
        "reason": reason,
        "timing": _clean(timing) if timing is not None else None,
        "recorder": _clean(recorder),
        "estimates": {k: num(v) for k, v in estimates.items()},
    }


def status_metadata(msg: Mapping[str, Any]) -> dict[str, str]:
    """The closing status as an MCAP metadata record (string → string)."""
    return {
        "status": str(msg["status"]),
        "reason": str(msg["reason"]),
        "timing": json.dumps(msg.get("timing")),
        "recorder": json.dumps(msg.get("recorder")),
        "estimates": json.dumps(msg.get("estimates")),
    }


def clean(v: Any) -> Any:
    """Public alias of the NaN → null cleaner for callers building their own JSON."""
    return _clean(v)


# ---------------------------------------------------------------------------- documentation
def _type_text(s: Mapping[str, Any]) -> str:
    t = s.get("type", "")
    if s.get("title") == "time":
        return "time"
    if isinstance(t, list):
        return " or ".join(t)
    if t == "string" and s.get("contentEncoding") == "base64":
        return "bytes (base64)"
    if "enum" in s:
        return " \\| ".join(f"`{e}`" for e in s["enum"])
    if t == "array":
        return "array of " + ", ".join(
            f"`{k}` ({_type_text(v)})" for k, v in s["items"]["properties"].items()
        )
    return str(t)


def _batched_table(t: Topic) -> list[str]:
    by_name = {f.name: f for f in t.fields}
    rows = []
    for m in members(t):
        f = by_name.get(m.name)
        if f is not None:
            src = f"column `{f.column}`" if f.column else f"derived: {f.derived}"
        else:
            src = "column `t`" if m.name == "t" else ""
        cell = m.comment.replace("|", "\\|")
        rows.append(f"| `{m.name}` | `{m.type}{'[]' if m.sequence else ''}` | {cell} | {src} |")
    return rows


def _json_table(t: Topic) -> list[str]:
    rows = []
    for name, p in json_schema(t)["properties"].items():
        cell = p.get("description", "").replace("|", "\\|")
        rows.append(f"| `{name}` | {_type_text(p)} | {cell} |  |")
    return rows


def markdown_tables() -> str:
    """The topic tables of docs/recording.md, generated from the schemas (a test keeps the doc
    in step; regenerate with
    ``python -c "from recognition.recording.schema import markdown_tables as m; print(m())"``)."""
    out = []
    for t in TOPICS:
        enc = f"{t.message_encoding} / {t.schema_encoding}"
        out.append(f"### `{t.topic}` — `{t.schema_name}` ({enc})\n\n{t.doc}\n")
        out.append("| field | type | meaning | from |\n|---|---|---|---|")
        out.extend(_batched_table(t) if t.batched else _json_table(t))
        out.append("")
    return "\n".join(out)
