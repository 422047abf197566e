"""A live view of a running trial over the Foxglove WebSocket protocol (``hman run --live``).

The loop's only cost is :meth:`LiveView.on_cycle`: every ``decimate``-th cycle it keeps a
reference to the row (no copy, no I/O, no lock). A daemon thread wakes ``rate_hz`` times a second,
encodes the newest kept row into the per-cycle topics of the recording format (the same topic
names and schema names, ``recognition.recording.CYCLE_TOPICS``) and hands them to the
``foxglove-sdk`` WebSocket server, which runs its own threads. A viewer needs tens of samples a
second, not a thousand; the full-rate data is in the recording.

The live schemas are the file's per-cycle schemas without the fields the recorder derives in its
own process (motor velocities, fresh flags, the action's name, overrun counts: the ``derived``
fields of the format table); everything that comes from the loop's record is there.

``foxglove-sdk`` is the optional ``live`` extra, imported only when a live view starts. The
server binds 127.0.0.1 unless told otherwise: it has no authentication.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from typing import Any

from recognition.recording import CYCLE_TOPICS, Topic, num, row_json_schema, to_time

DEFAULT_PORT = 8765  # Foxglove's default
DEFAULT_HOST = "127.0.0.1"
RATE_HZ = 25.0  # messages per topic per second sent to viewers


class LiveError(RuntimeError):
    """The live view cannot start (no foxglove-sdk, port taken); one line."""


def live_schema(t: Topic) -> dict[str, Any]:
    """A per-cycle topic's fields as one JSON message per row (the file batches the same fields
    into CDR arrays), less the fields the recorder derives."""
    s = row_json_schema(t)
    derived = {f.name for f in t.fields if not f.column}
    props = {k: v for k, v in s["properties"].items() if k not in derived}
    return {**s, "properties": props, "required": [k for k in s["required"] if k in props]}


class LiveView:
    """The WebSocket server, one channel per per-cycle topic, and the publishing thread."""

    def __init__(
        self,
        columns: Sequence[str],
        *,
        port: int = DEFAULT_PORT,
        host: str = DEFAULT_HOST,
        rate_hz: float = RATE_HZ,
        period_s: float = 1e-3,
    ) -> None:
        try:
            import foxglove
        except ImportError:
            raise LiveError(
                "--live needs foxglove-sdk: install the stack with its `live` extra (pip install -e '.[live]')"
            ) from None
        index = {c: i for i, c in enumerate(columns)}
        missing = sorted({f.column for t in CYCLE_TOPICS for f in t.fields if f.column} - set(index))
        if missing or "t" not in index:
            raise LiveError(
                f"the loop record lacks columns the live topics need: {', '.join(missing or ['t'])}"
            )
        self.i_t = index["t"]
        self.plan = [
            (t, [(f.name, index[f.column], f.kind) for f in t.fields if f.column]) for t in CYCLE_TOPICS
        ]
        self.decimate = max(1, round(1.0 / (rate_hz * period_s)))
        self.interval_s = 1.0 / rate_hz
        self.period_s = period_s
        self.ctx = foxglove.Context()
        try:
            self.server = foxglove.start_server(name="hman", host=host, port=port, context=self.ctx)
        except Exception as exc:  # the SDK raises its own error types (port in use, bad host)
            raise LiveError(f"cannot serve the live view on {host}:{port}: {exc}") from None
        self.channels = {
            t.topic: foxglove.Channel(t.topic, schema=live_schema(t), context=self.ctx) for t, _ in self.plan
        }
        self._latest: Sequence[float] | None = None
        self._n = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish_loop, name="hman-live", daemon=True)
        self.sent = 0  # messages handed to the server (all topics)

    @property
    def port(self) -> int:
        return int(self.server.port)

    def start(self) -> LiveView:
        self._thread.start()
        return self

    def on_cycle(self, row: Sequence[float]) -> None:
        """The loop's hook: keep every ``decimate``-th row (a reference; the publisher copies)."""
        self._n += 1
        if self._n >= self.decimate:
            self._n = 0
            self._latest = row

    def messages(self, row: Sequence[float]) -> list[tuple[str, dict[str, Any]]]:
        """The live messages of one loop row (topic, JSON-ready dict): numbers as the file
        writes them (NaN → null; integers and booleans as such)."""
        t = float(row[self.i_t])
        ts = to_time(t)
        cycle = round(t / self.period_s) if t == t else 0
        out = []
        for topic, cols in self.plan:
            msg: dict[str, Any] = {"timestamp": ts, "cycle": cycle}
            for name, i, kind in cols:
                v = float(row[i])
                if kind == "integer":
                    msg[name] = int(v) if v - v == 0.0 else 0
                elif kind == "boolean":
                    msg[name] = bool(v) and v == v  # NaN → False, as the file
                else:
                    msg[name] = num(v)
            out.append((topic.topic, msg))
        return out

    def publish(self, row: Sequence[float]) -> None:
        for topic, msg in self.messages(row):
            self.channels[topic].log(msg)
            self.sent += 1

    def _publish_loop(self) -> None:
        last: Sequence[float] | None = None
        while not self._stop.wait(self.interval_s):
            row = self._latest
            if row is not None and row is not last:
                last = row
                self.publish(row)

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for ch in self.channels.values():
            ch.close()
        self.server.stop()

    def __enter__(self) -> LiveView:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def chain(*hooks: Callable[[Sequence[float]], None] | None) -> Callable[[Sequence[float]], None] | None:
    """One ``on_cycle`` calling each of ``hooks`` (None ones left out)."""
    live = [h for h in hooks if h is not None]
    if not live:
        return None
    if len(live) == 1:
        return live[0]

    def cycle(row: Sequence[float]) -> None:
        for h in live:
            h(row)

    return cycle
