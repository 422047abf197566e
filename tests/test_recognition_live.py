"""`hman run --live`: a Foxglove WebSocket client sees the per-cycle topics advertised,
subscribes and receives a decimated message. The client side follows the protocol spec
(foxglove/ws-protocol, subprotocol ``foxglove.websocket.v1``): JSON text ops ``serverInfo``,
``advertise``, ``subscribe``; binary Message Data = opcode 0x01, subscription id (uint32 LE),
receive timestamp (uint64 LE), payload.

foxglove-sdk 0.30 accepts only the subprotocol's new name ``foxglove.sdk.v1`` (a handshake with
``foxglove.websocket.v1`` alone gets HTTP 400; Foxglove states the two are the same protocol, and
viewers such as Lichtblick added the new name beside the old). The client offers both, as those
viewers do, and the test checks which one the server picked."""

from __future__ import annotations

import asyncio
import json
import struct

import pytest

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")

from realtime import live  # noqa: E402
from realtime.record import COLUMNS  # noqa: E402
from recognition.recording import CYCLE_TOPICS  # noqa: E402

TIMEOUT_S = 10.0
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]


def row(t: float, f_n: float) -> list[float]:
    r = [0.0] * len(COLUMNS)
    r[COLUMNS.index("t")] = t
    r[COLUMNS.index("f_n")] = f_n
    r[COLUMNS.index("sw1")] = 0x0237  # operation enabled
    return r


async def _json_op(ws, op: str) -> dict:  # type: ignore[no-untyped-def]
    while True:
        msg = await asyncio.wait_for(ws.recv(), TIMEOUT_S)
        if isinstance(msg, str) and json.loads(msg).get("op") == op:
            return json.loads(msg)


async def session(view: live.LiveView) -> tuple[dict, dict, tuple[int, int, dict]]:
    uri = f"ws://127.0.0.1:{view.port}"
    async with websockets.connect(uri, subprotocols=SUBPROTOCOLS) as ws:
        assert ws.subprotocol in SUBPROTOCOLS
        info = await _json_op(ws, "serverInfo")
        adv = await _json_op(ws, "advertise")
        chans = {c["topic"]: c for c in adv["channels"]}
        wrench = chans["/hman/wrench"]
        await ws.send(
            json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": wrench["id"]}]})
        )
        # the loop's hook, synchronously: one kept row per `decimate` cycles
        for k in range(view.decimate):
            view.on_cycle(row(1.5 + k * 1e-3, 4.25))
        while True:
            msg = await asyncio.wait_for(ws.recv(), TIMEOUT_S)
            if isinstance(msg, bytes) and msg[0] == 0x01:
                sub_id, _stamp = struct.unpack_from("<IQ", msg, 1)
                return info, chans, (sub_id, msg[0], json.loads(msg[13:]))


def test_a_foxglove_client_sees_the_topics_subscribes_and_receives_a_message() -> None:
    with live.LiveView(COLUMNS, port=0, rate_hz=50.0) as view:
        assert view.decimate == 20  # 1 kHz → 50 Hz
        info, chans, (sub_id, opcode, payload) = asyncio.run(session(view))
    assert info["name"] == "hman"
    assert set(chans) == {t.topic for t in CYCLE_TOPICS}
    w = chans["/hman/wrench"]
    assert w["encoding"] == "json" and w["schemaName"] == "hman/msg/Wrench"
    schema = json.loads(w["schema"])
    assert "force_normal" in schema["properties"] and "force_fresh" not in schema["properties"]  # derived
    assert sub_id == 7 and opcode == 1
    # the last of the 20 rows (t = 1.5 + 19 ms, cycle = t / 1 ms), its F⊥
    assert payload["force_normal"] == 4.25
    assert payload["timestamp"] == {"sec": 1, "nsec": 519_000_000} and payload["cycle"] == 1519


def test_the_server_binds_localhost_by_default_and_a_taken_port_is_one_line() -> None:
    with live.LiveView(COLUMNS, port=0) as view:
        assert live.DEFAULT_HOST == "127.0.0.1"
        with pytest.raises(live.LiveError, match=rf"cannot serve the live view on 127\.0\.0\.1:{view.port}"):
            live.LiveView(COLUMNS, port=view.port)


def test_live_schema_is_the_topic_fields_less_derived_ones() -> None:
    for t in CYCLE_TOPICS:
        s = live.live_schema(t)
        cols = {f.name for f in t.fields if f.column}
        assert set(s["properties"]) == {"timestamp", "cycle", *cols} == set(s["required"])
        assert s["title"] == t.schema_name


def test_hman_run_live_serves_the_running_trial(monkeypatch: pytest.MonkeyPatch, capsys) -> None:  # type: ignore[no-untyped-def]
    """A real `hman run --live` (flat out, tap on steel) with a client subscribed while it runs."""
    import threading

    from realtime.cli import main

    started = threading.Event()
    views: list[live.LiveView] = []
    real_start = live.LiveView.start

    def start(self: live.LiveView) -> live.LiveView:
        views.append(self)
        out = real_start(self)
        started.set()
        return out

    monkeypatch.setattr(live.LiveView, "start", start)
    got: dict[str, object] = {}

    async def client() -> None:
        async with websockets.connect(f"ws://127.0.0.1:{views[0].port}", subprotocols=SUBPROTOCOLS) as ws:
            adv = await _json_op(ws, "advertise")
            cid = next(c["id"] for c in adv["channels"] if c["topic"] == "/hman/robot_state")
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": cid}]}))
            while True:
                msg = await asyncio.wait_for(ws.recv(), TIMEOUT_S)
                if isinstance(msg, bytes) and msg[0] == 0x01:
                    got["msg"] = json.loads(msg[13:])
                    return

    def watch() -> None:
        if started.wait(TIMEOUT_S * 3):
            try:
                asyncio.run(client())
            except Exception as exc:  # reported by the assertion below
                got["error"] = repr(exc)

    th = threading.Thread(target=watch, daemon=True)
    th.start()
    argv = ["run", "--object", "steel", "--actions", "tap", "--pace", "flat-out", "--no-record"]
    assert main([*argv, "--live", "--live-port", "0"]) == 0
    th.join(TIMEOUT_S)
    assert "live view on ws://127.0.0.1:" in capsys.readouterr().out
    assert "msg" in got, got
    msg = got["msg"]
    assert isinstance(msg, dict) and msg["statusword1"] > 0 and msg["cycle"] > 0


def test_hman_run_live_on_a_taken_port_is_refused_before_the_robot_moves(capsys) -> None:  # type: ignore[no-untyped-def]
    from realtime.cli import main

    with live.LiveView(COLUMNS, port=0) as view:
        port = view.port
        argv = ["run", "--object", "steel", "--actions", "tap", "--pace", "flat-out", "--no-record"]
        assert main([*argv, "--live", "--live-port", str(port)]) == 1
    captured = capsys.readouterr()
    assert f"hman run: cannot serve the live view on 127.0.0.1:{port}: " in captured.err
    assert captured.err.count("\n") == 1
    assert "via built-in emulator" not in captured.out  # nothing was started
