"""Heartbeat consumer: which drives are alive, and in which NMT state.

canopen's ``NmtMaster`` records the last heartbeat of a node but never supervises it; the loop
needs "has any drive gone silent?" every cycle, so a call compares one float while no node can be
overdue (the earliest reference time is kept) and looks at each node only past that. The
monitor is clock-agnostic: ``feed`` and ``check`` must use the same clock (e.g. the frames'
``msg.timestamp`` and ``time.time()``, or the simulated time in lockstep).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from canopen.nmt import NMT_STATES

HEARTBEAT_BASE = 0x700
# The CiA 301 NMT state bytes a heartbeat carries, by canopen's names: the one declaration the
# master, the supervisor and the emulated drives use.
NMT_CODES = {name: code for code, name in NMT_STATES.items()}
NMT_INITIALISING = NMT_CODES["INITIALISING"]  # 0
NMT_BOOT_UP = NMT_INITIALISING  # a boot-up message is the heartbeat frame with state 0
NMT_STOPPED = NMT_CODES["STOPPED"]  # 4
NMT_OPERATIONAL = NMT_CODES["OPERATIONAL"]  # 5
NMT_PRE_OPERATIONAL = NMT_CODES["PRE-OPERATIONAL"]  # 127


def nmt_state_name(code: int) -> str:
    """The NMT state a heartbeat byte reports, by canopen's names (e.g. 127 → PRE-OPERATIONAL)."""
    return NMT_STATES.get(code, f"UNKNOWN STATE {code}")


class HeartbeatMonitor:
    """Supervises the heartbeats (0x700 + id) of ``node_ids``."""

    __slots__ = (
        "_boots",
        "_by_cob",
        "_due",
        "_last",
        "_listen_from",
        "_start",
        "_state",
        "codes",
        "malformed",
        "node_ids",
        "timeout_s",
    )

    def __init__(self, node_ids: Iterable[int], timeout_s: float) -> None:
        self.node_ids = tuple(node_ids)
        if not self.node_ids or any(not 1 <= n <= 127 for n in self.node_ids):
            raise ValueError(f"node ids in 1..127, got {self.node_ids}")
        if timeout_s <= 0:
            raise ValueError(f"timeout_s > 0, got {timeout_s}")
        self.timeout_s = float(timeout_s)
        self._by_cob = {HEARTBEAT_BASE + n: n for n in self.node_ids}
        self._last: dict[int, float | None] = dict.fromkeys(self.node_ids)
        self._state: dict[int, int | None] = dict.fromkeys(self.node_ids)
        #: each watched node's :meth:`state_code`, in ``node_ids`` order: kept up to date by
        #: :meth:`feed` (a new tuple only when a state changes), read every cycle by the façade
        self.codes: tuple[int | None, ...] = (None,) * len(self.node_ids)
        self._boots: dict[int, int] = dict.fromkeys(self.node_ids, 0)
        self._start: float | None = None
        self._listen_from = -math.inf
        # A lower bound of every node's reference time (last heartbeat, start or resume): while
        # ``now - _due <= timeout_s`` nobody can be overdue and check() compares one float (the
        # loop calls it every cycle). Stale only downwards (feed and resume raise the references);
        # -inf: work it out at the next check.
        self._due = -math.inf
        self.malformed = 0  # heartbeat frames of watched nodes without a state byte

    def start(self, now: float) -> None:
        """Start supervision: a node never heard from is lost ``timeout_s`` after ``now``."""
        self._start = now
        self._due = -math.inf  # a never-heard node's reference moved, maybe back

    def resume(self, now: float) -> None:
        """The master was not reading the bus until ``now`` (between set-up and a trial, say):
        count silence from here, not from the last heartbeat it happened to read. A node that is
        really gone is still declared lost ``timeout_s`` after ``now``."""
        self._listen_from = now

    def feed(self, can_id: int, data: bytes | bytearray, t: float) -> bool:
        """Record a frame if it is a heartbeat of a watched node; returns whether it was."""
        node = self._by_cob.get(can_id)
        if node is None:
            return False
        if not data:
            self.malformed += 1
            return False
        state = data[0] & 0x7F  # bit 7 is the node-guarding toggle bit
        if state == NMT_BOOT_UP:
            # A boot-up after start means the drive reset: its PDO mapping and 402 state are gone.
            self._boots[node] += 1
        if self._state[node] != state:
            self._state[node] = state
            self.codes = tuple(self._state[n] for n in self.node_ids)
        self._last[node] = t
        if t < self._due:  # a time before the bound (another clock): keep it a lower bound
            self._due = t
        return True

    def check(self, now: float) -> list[int]:
        """Node ids lost at ``now``: silent for more than ``timeout_s``, or never heard from within
        ``timeout_s`` of :meth:`start` (the first call starts supervision if ``start`` was not)."""
        limit = self.timeout_s
        if now - self._due <= limit:  # every reference is at or after _due: nobody is overdue
            return []
        start = self._start
        if start is None:
            self._start = start = now
        listen = self._listen_from
        lost = []
        due = math.inf
        for node, last in self._last.items():
            ref = start if last is None else last
            if ref < listen:
                ref = listen
            if ref < due:
                due = ref
            if now - ref > limit:
                lost.append(node)
        self._due = due
        return lost

    def state_code(self, node_id: int) -> int | None:
        """The NMT state byte of the last heartbeat (0 boot-up, 4 stopped, 5 operational,
        127 pre-operational), or None if never heard from."""
        return self._state[node_id]

    def state(self, node_id: int) -> str | None:
        """The NMT state of the last heartbeat by name (canopen's names), None if never heard."""
        code = self._state[node_id]
        return None if code is None else nmt_state_name(code)

    def last_seen(self, node_id: int) -> float | None:
        return self._last[node_id]

    def boot_count(self, node_id: int) -> int:
        """How many boot-up messages (state byte 0) the node has sent since construction."""
        return self._boots[node_id]
