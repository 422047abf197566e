"""The recording format: topics, their JSON Schemas, and records ↔ JSON messages.

Every message is JSON (``json`` message encoding) with a JSON Schema (``jsonschema`` schema
encoding), following Foxglove's conventions: times are ``{"sec", "nsec"}`` objects, bytes are
base64 strings, and a value that is not a finite number is ``null`` (JSON has no NaN).

The per-cycle topics are defined field by field against the loop's record columns (the names of
``realtime/record.py: COLUMNS``; this package may not import ``realtime``, so the mapping is by
name, and a test checks that every column is covered). One table drives the encoder, the decoder,
the schemas and docs/recording.md.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

FORMAT_VERSION = "1"
SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"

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
    extra_schema: Mapping[str, Any] | None = None  # full schema for the non-cycle topics


def _f(name: str, column: str | None, unit: str, doc: str, kind: Kind = "number", derived: str = "") -> Field:
    return Field(name, kind, column, unit, doc, derived)


ROBOT_STATE = Topic(
    "/hman/robot_state",
    "hman.RobotState",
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

WRENCH = Topic(
    "/hman/wrench",
    "hman.Wrench",
    "Measured wrench: the raw (biased) sensor-frame sample and the contact force in the finger frame.",
    (
        _f("fx", "fx", "N", "sensor-frame force x (null if no sample arrived this cycle)"),
        _f("fy", "fy", "N", "sensor-frame force y"),
        _f("fz", "fz", "N", "sensor-frame force z"),
        _f("tx", "tx", "N·m", "sensor-frame torque x"),
        _f("ty", "ty", "N·m", "sensor-frame torque y"),
        _f("tz", "tz", "N·m", "sensor-frame torque z"),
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
    "hman.Command",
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
    "hman.DekfEstimate",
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
    "hman.CycleTiming",
    "Per-cycle timing of the loop.",
    (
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


def _cycle_schema(t: Topic) -> dict[str, Any]:
    props: dict[str, Any] = {
        "timestamp": {**TIME_SCHEMA, "description": _TIMESTAMP_DOC},
        "cycle": {"type": "integer", "description": "cycle number (timestamp / period)"},
    }
    for f in t.fields:
        props[f.name] = {**_kind_schema(f.kind), "description": f"{f.doc}{f' [{f.unit}]' if f.unit else ''}"}
    return _object(t.schema_name, t.doc, props, list(props))


_QUANTILES = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("median", "p99", "p999", "max")},
    "required": ["median", "p99", "p999", "max"],
}

_FRAME_ITEM: dict[str, Any] = {
    "type": "object",
    "properties": {
        "time": {**TIME_SCHEMA, "description": "the frame's own wall-clock time (python-can timestamp)"},
        "id": {"type": "integer", "minimum": 0, "description": "arbitration id (11-bit)"},
        "direction": {"type": "string", "enum": ["rx", "tx"], "description": "rx: received by the master"},
        "dlc": {"type": "integer", "minimum": 0, "maximum": 8},
        "data": {"type": "string", "contentEncoding": "base64", "description": "payload bytes"},
    },
    "required": ["time", "id", "direction", "dlc", "data"],
    "additionalProperties": False,
}

CAN_FRAME = Topic(
    "/hman/can",
    "hman.CanFrames",
    "Every cyclic CAN frame both ways, as the master sent or received them: one message per cycle "
    "with that cycle's frames in order (SYNC, force request, TPDOs and force data received, RPDOs); "
    "the frames sent after the last cycle (zero torque) come in one more message.",
    extra_schema=_object(
        "hman.CanFrames",
        "The classic CAN frames of one cycle",
        {
            "timestamp": {**TIME_SCHEMA, "description": "robot time of the cycle the frames belong to"},
            "cycle": {"type": "integer"},
            "frames": {"type": "array", "items": _FRAME_ITEM},
        },
        ["timestamp", "cycle", "frames"],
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

_REST_NUMBERS = (
    "psi",
    "impulse_ratio",
    "contact_time",
    "separation_time",
    "t_minus",
    "t0",
    "t_plus",
    "impact_velocity",
    "velocity_at_t0",
    "restoration_impulse",
    "deformation_momentum",
)
RESTITUTION = Topic(
    "/hman/restitution",
    "hman.Restitution",
    "The tap's restitution estimate (estimation.RestitutionResult), once per trial with a tap.",
    extra_schema=_object(
        "hman.Restitution",
        "Coefficient of restitution from the tap (paper eq. 3); times are robot time in s",
        {
            "timestamp": {**TIME_SCHEMA, "description": "robot time of first contact"},
            **{k: dict(NUMBER_OR_NULL) for k in _REST_NUMBERS},
            "ok": {"type": "boolean"},
            "reason": {"type": "string", "description": "empty on success, else why no ψ"},
        },
        ["timestamp", *_REST_NUMBERS, "ok", "reason"],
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


def json_schema(t: Topic) -> dict[str, Any]:
    """The JSON Schema of topic ``t``."""
    return dict(t.extra_schema) if t.extra_schema is not None else _cycle_schema(t)


def schema_bytes(t: Topic) -> bytes:
    return json.dumps(json_schema(t), ensure_ascii=False, separators=(",", ":")).encode()


def recorded_columns() -> set[str]:
    """Loop-record columns the per-cycle topics carry (plus ``t`` → timestamp, ``wall`` → log time)."""
    return {"t", "wall"} | {f.column for t in CYCLE_TOPICS for f in t.fields if f.column}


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


# ---------------------------------------------------------------------------- per-cycle encode/decode
def _conv(kind: Kind):  # type: ignore[no-untyped-def]
    if kind == "number":
        return num
    if kind == "boolean":
        return lambda v: bool(v) and v == v  # NaN → False
    if kind == "integer":
        return lambda v: int(v) if v - v == 0.0 else 0
    return str


class CycleEncoder:
    """Loop record (a tuple in ``columns`` order) + the recorder's derived values → one JSON
    message per per-cycle topic."""

    def __init__(self, columns: Sequence[str]) -> None:
        index = {c: i for i, c in enumerate(columns)}
        missing = sorted(recorded_columns() - set(index))
        if missing:
            raise ValueError(f"loop record lacks columns the recording format needs: {', '.join(missing)}")
        self.i_t = index["t"]
        self.i_wall = index["wall"]
        self.plan: list[tuple[str, list[tuple[str, int, Any]], list[tuple[str, Any]]]] = []
        for t in CYCLE_TOPICS:
            cols = [(f.name, index[f.column], _conv(f.kind)) for f in t.fields if f.column]
            derived = [(f.name, _conv(f.kind)) for f in t.fields if not f.column]
            self.plan.append((t.topic, cols, derived))

    def encode(
        self, row: Sequence[float], cycle: int, extra: Mapping[str, Any]
    ) -> list[tuple[str, dict[str, Any]]]:
        """Messages (topic, dict) for one cycle; ``extra`` holds the derived fields by name."""
        ts = to_time(row[self.i_t])
        out = []
        for topic, cols, derived in self.plan:
            msg: dict[str, Any] = {"timestamp": ts, "cycle": cycle}
            for name, i, conv in cols:
                msg[name] = conv(row[i])
            for name, conv in derived:
                msg[name] = conv(extra[name])
            out.append((topic, msg))
        return out


def decode_cycle(topic: str, msg: Mapping[str, Any]) -> dict[str, float]:
    """A per-cycle message → values by column name (derived fields by field name); null → NaN.
    String fields are left out."""
    t = TOPIC_BY_NAME[topic]
    out: dict[str, float] = {"t": from_time(msg["timestamp"]), "cycle": float(msg["cycle"])}
    for f in t.fields:
        if f.kind == "string":
            continue
        v = msg.get(f.name)
        out[f.column or f.name] = float("nan") if v is None else float(v)
    return out


# ---------------------------------------------------------------------------- other messages
def can_frames_message(
    t: float, cycle: int, frames: Sequence[tuple[float, int, bool, bytes]]
) -> dict[str, Any]:
    """One cycle's frames, each (wall-clock time, CAN id, received?, data)."""
    return {
        "timestamp": to_time(t),
        "cycle": cycle,
        "frames": [
            {
                "time": to_time(ft),
                "id": can_id,
                "direction": "rx" if rx else "tx",
                "dlc": len(data),
                "data": b64(data),
            }
            for ft, can_id, rx, data in frames
        ],
    }


def decode_can_frames(msg: Mapping[str, Any]) -> list[tuple[float, int, float, int, bool, bytes]]:
    """→ [(robot time, cycle, frame time, id, rx, data), …]."""
    t, cycle = from_time(msg["timestamp"]), int(msg["cycle"])
    return [
        (t, cycle, from_time(f["time"]), int(f["id"]), f["direction"] == "rx", unb64(f["data"]))
        for f in msg["frames"]
    ]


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


def restitution_message(result: Mapping[str, Any]) -> dict[str, Any]:
    """From ``dataclasses.asdict(RestitutionResult)`` (+ ``ok``)."""
    t = result.get("contact_time")
    msg: dict[str, Any] = {"timestamp": to_time(t if t is not None else 0.0)}
    for k in _REST_NUMBERS:
        msg[k] = num(result.get(k))
    msg["ok"] = bool(result.get("ok", result.get("psi") is not None))
    msg["reason"] = str(result.get("reason", ""))
    return msg


def _clean(v: Any) -> Any:
    """Plain JSON-able data with NaN/inf → null, recursively."""
    if isinstance(v, float):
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


def markdown_tables() -> str:
    """The topic tables of docs/recording.md, generated from the schemas (a test keeps the doc
    in step; regenerate with
    ``python -c "from recognition.recording.schema import markdown_tables as m; print(m())"``)."""
    out = []
    for t in TOPICS:
        s = json_schema(t)
        out.append(f"### `{t.topic}` — `{t.schema_name}`\n\n{t.doc}\n")
        out.append("| field | type | meaning | from |\n|---|---|---|---|")
        by_name = {f.name: f for f in t.fields}
        for name, p in s["properties"].items():
            f = by_name.get(name)
            if f is not None:
                src = f"column `{f.column}`" if f.column else f"derived: {f.derived}"
                doc = f.doc + (f" [{f.unit}]" if f.unit else "")
            else:
                src = "column `t`" if name == "timestamp" and t.per_cycle else ""
                doc = p.get("description", "")
            cell = doc.replace("|", "\\|")
            out.append(f"| `{name}` | {_type_text(p)} | {cell} | {src} |")
        out.append("")
    return "\n".join(out)
