"""CiA 301 heartbeat of the emulated drive: the producer (0x1017) and the consumer (0x1016).

Both run on the time the drive's ``poll(now)`` is given (monotonic seconds): the emulator calls it
between frames, so the heartbeat keeps the NMT state it is told at the moment it goes out.
"""

from __future__ import annotations

import math

import can
from canopen.sdo import SdoAbortedError

from .slave import ABORT_INVALID_VALUE, ABORT_PARAM_INCOMPATIBLE


class HeartbeatProducer:
    """0x1017: a heartbeat ``0x700 + node`` carrying the NMT state every ``period_s``.

    The caller checks ``period_s and now >= next_due`` (two attribute reads on the hot path)
    and then sends :meth:`take`.
    """

    def __init__(self, node_id: int) -> None:
        self.period_s = 0.0
        self.next_due = -math.inf  # monotonic s; -inf: at the next poll
        self._msg = can.Message(arbitration_id=0x700 + node_id, is_extended_id=False, data=b"\0")

    def set_ms(self, ms: int) -> None:
        """New producer time (0: off); the producer restarts with a heartbeat at the next poll."""
        self.period_s = ms * 1e-3
        self.next_due = -math.inf

    def restart(self) -> None:
        """First heartbeat at the next poll (after a boot-up)."""
        self.next_due = -math.inf

    def take(self, now: float, nmt_state: int) -> can.Message:
        """The heartbeat due at ``now``; schedules the next one."""
        due = self.next_due
        # Keep the phase unless we fell a whole period behind (a stalled thread).
        self.next_due = now + self.period_s if now - due >= self.period_s else due + self.period_s
        msg = self._msg
        msg.data = bytes((nmt_state,))
        return msg


class _Watch:
    """One 0x1016 entry: the node watched and for how long it may be silent."""

    __slots__ = ("last", "node", "timeout_s", "tripped")

    def __init__(self, node: int, timeout_s: float) -> None:
        self.node = node
        self.timeout_s = timeout_s
        self.last: float | None = None  # None: not watching yet (CiA 301: from the first heartbeat)
        self.tripped = False


class HeartbeatConsumer:
    """0x1016:01..n: each entry ``node << 16 | ms`` watches ``0x700 + node``; watching starts at
    the first heartbeat received and a timeout is reported once per silence."""

    def __init__(self) -> None:
        self._entries: dict[int, _Watch] = {}
        self._watches: tuple[_Watch, ...] = ()
        #: COB-IDs of the heartbeats watched, for the frame dispatch.
        self.cob_ids: dict[int, tuple[_Watch, ...]] = {}
        self._last_poll: float | None = None

    def configure(self, sub: int, value: int) -> None:
        """A write of 0x1016:``sub``; SdoAbortedError as CiA 301 7.5.2.32 says (reserved bits, a
        node watched twice)."""
        node, ms = (value >> 16) & 0xFF, value & 0xFFFF
        if value & 0xFF000000 or (ms and not 1 <= node <= 127):
            raise SdoAbortedError(ABORT_INVALID_VALUE)
        if ms and any(w.node == node for s, w in self._entries.items() if s != sub):
            raise SdoAbortedError(ABORT_PARAM_INCOMPATIBLE)
        if ms:
            self._entries[sub] = _Watch(node, ms * 1e-3)
        else:
            self._entries.pop(sub, None)
        self._watches = tuple(self._entries.values())
        by_cob: dict[int, list[_Watch]] = {}
        for w in self._watches:
            by_cob.setdefault(0x700 + w.node, []).append(w)
        self.cob_ids = {cob: tuple(ws) for cob, ws in by_cob.items()}

    def received(self, can_id: int, now: float) -> None:
        """The heartbeat on ``can_id`` arrived at ``now``: watching starts or goes on, a tripped
        entry re-arms."""
        for w in self.cob_ids.get(can_id, ()):
            w.last = now
            w.tripped = False

    def age(self, seconds: float) -> None:
        """Move the last poll and every heartbeat seen ``seconds`` into the past: an idle spell
        in which nobody polled (for tests)."""
        if self._last_poll is not None:
            self._last_poll -= seconds
        for w in self._entries.values():
            if w.last is not None:
                w.last -= seconds

    def timed_out(self, now: float) -> tuple[int, ...]:
        """Node ids whose heartbeat has just timed out at ``now`` (each once per silence)."""
        prev, self._last_poll = self._last_poll, now
        lost: tuple[int, ...] = ()
        for w in self._watches:
            last = w.last
            if last is None or w.tripped:
                continue
            if prev is not None and now - prev > 0.5 * w.timeout_s:
                # The emulator itself did not run (its thread starved of the GIL, the host busy,
                # nobody polling an inline bus): a drive's firmware never pauses, so that time is
                # not the master's silence. The heartbeat may also be queued behind this poll.
                last = w.last = last + (now - prev)
            if now - last > w.timeout_s:
                w.tripped = True
                lost += (w.node,)
        return lost
