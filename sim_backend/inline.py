"""A python-can bus whose other end is an :class:`~sim_backend.Emulator` running in the caller's
thread.

``send()`` hands the frame straight to ``Emulator.handle``; whatever the emulator answers is
queued for the next ``recv()``. No second thread, so no GIL hand-off between the loop and the
emulator: the emulator's answer to a SYNC is there as soon as ``send`` returns, the way a real
drive answers within microseconds. This is what the built-in emulator of ``hman run``/``hman
check`` uses; a threaded ``Emulator(bus).start()`` on python-can's ``virtual`` bus or a separate
``hman sim`` process on vcan are the other two ways to run it.
"""

from __future__ import annotations

import collections
import threading
import time
from typing import Any

import can


class _EmulatorEnd(can.BusABC):
    """The emulator's side: frames it sends land in the master's receive queue."""

    def __init__(self, master: InlineBus) -> None:
        self._master = master
        super().__init__(channel=master.channel_info)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        msg.timestamp = time.time()
        master = self._master
        exact = master._exact
        if exact is None or msg.is_error_frame:  # InlineBus._accepts, the exact case inlined
            if not master._accepts(msg):
                return  # what the master's filters would drop in recv() never enters its queue
        elif msg.is_extended_id or (msg.arbitration_id & exact[0]) not in exact[1]:
            return
        master._rx.append(msg)
        if master._waiting:  # another thread (canopen's notifier during set-up) waits in recv
            with master._cond:
                master._cond.notify_all()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False  # frames are pushed to the emulator, never pulled


class _InlineCyclicTask(can.broadcastmanager.CyclicSendTaskABC):
    """``InlineBus.send_periodic``: sent from the caller's thread whenever the bus is polled and
    the next one is due, like the emulator's own heartbeats. A thread (python-can's default)
    would take the GIL from the loop; hardware timing is not needed when both ends are here."""

    def __init__(self, bus: InlineBus, messages: Any, period: float) -> None:
        super().__init__(messages, period)
        self._bus = bus
        self.next_due = 0.0  # monotonic s; the first one at the next poll

    def stop(self) -> None:
        if self in self._bus._periodic:
            self._bus._periodic.remove(self)


class InlineBus(can.BusABC):
    """The master's side. ``attach(emulator)`` after building the emulator on ``emulator_end``."""

    def __init__(self, channel: str = "inline", can_filters: Any = None, **kwargs: Any) -> None:
        self.channel_info = f"inline:{channel}"
        self._rx: collections.deque[can.Message] = collections.deque()
        self.emulator: Any = None
        self._next_poll = 0.0
        self._cond = threading.Condition()
        self._waiting = 0  # threads blocked in recv; the loop thread never is (frames are queued)
        self._periodic: list[_InlineCyclicTask] = []
        self._exact: tuple[int, frozenset[int]] | None = None  # (mask, ids) of exact 11-bit filters
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)
        self.emulator_end = _EmulatorEnd(self)

    def attach(self, emulator: Any) -> None:
        self.emulator = emulator

    def clock(self) -> float:
        """The time of the time-driven frames: the emulator's clock (``Emulator.lockstep``), else
        the wall clock."""
        emulator = self.emulator
        if emulator is None:
            return time.monotonic()
        now = emulator.lockstep_now  # the lockstep clock's reading, without calling it
        return emulator.clock() if now is None else now

    def shutdown(self) -> None:
        self.emulator_end.shutdown()
        super().shutdown()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        emulator = self.emulator
        if emulator is not None:
            if emulator.faults is not None:
                emulator.faults.master_send()  # an injected bus-off raises here, as a socket would
            emulator.handle(msg)

    def _apply_filters(self, filters: Any) -> None:
        """Filter on the way in (a frame the master would drop is never queued), as a kernel
        does: python-can's software filter loops over every filter for every frame in
        ``recv``, a good part of a flat-out cycle. Filters that are all 11-bit with one mask (what
        ``transport.exact_filters`` makes) become one set lookup; any others use python-can's own
        ``_matches_filters``, so the result is the same frame for frame."""
        self._exact = None
        if filters:
            masks = {f["can_mask"] for f in filters}
            if len(masks) == 1 and all(f.get("extended") is False for f in filters):
                mask = masks.pop()
                self._exact = (mask, frozenset(f["can_id"] & mask for f in filters))
        # frames queued before the filters changed are judged by the new ones, as recv() would
        self._rx = collections.deque(m for m in self._rx if self._accepts(m))

    def _accepts(self, msg: can.Message) -> bool:
        if msg.is_error_frame:  # as python-can's socketcan, which subscribes to every error class
            return True
        exact = self._exact
        if exact is not None:
            return not msg.is_extended_id and (msg.arbitration_id & exact[0]) in exact[1]
        return self._matches_filters(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """python-can's ``recv`` without its per-frame software filter and debug log (the frames
        here are filtered when queued): a queued frame is returned at once, unless time-driven
        frames are due, which the full path below handles. Not waiting (``timeout`` 0, the
        loop's last look at the queue every cycle) is one pass of that path, as python-can's
        ``recv`` would make it, without its bookkeeping."""
        rx = self._rx
        if rx:
            emulator = self.emulator  # self.clock() without its own call: ~5 times a cycle
            if emulator is None:
                return rx.popleft()
            now = emulator.lockstep_now
            if (emulator.clock() if now is None else now) < self._next_poll:
                return rx.popleft()
        if timeout == 0.0 or self.emulator is not None:
            # What python-can's recv loop would come to: with an emulator, _recv_internal
            # returns no frame only once the timeout has run out (it waits for the time-driven
            # frames itself), and its frames are already filtered.
            return self._recv_internal(timeout)[0]
        return super().recv(timeout)

    def _send_periodic_internal(
        self,
        msgs: Any,
        period: float,
        duration: float | None = None,
        autostart: bool = True,
        modifier_callback: Any = None,
    ) -> can.broadcastmanager.CyclicSendTaskABC:
        if duration is not None or modifier_callback is not None:
            raise NotImplementedError("InlineBus.send_periodic: no duration or modifier_callback")
        task = _InlineCyclicTask(self, msgs, period)
        self._periodic.append(task)
        return task

    def _poll(self, now: float) -> None:
        """Time-driven frames both ways: the master's periodic ones first (a drive watching
        them must see the latest before it judges), then the emulator's heartbeats."""
        for task in self._periodic:
            if now >= task.next_due:
                for msg in task.messages:
                    self.send(msg)
                task.next_due = now + task.period
        self.emulator.poll(now)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        rx = self._rx
        clock = self.clock
        now = clock()
        emulator = self.emulator
        polled = emulator is not None and now >= self._next_poll
        if polled:
            # Heartbeats are due by their clock's time, also while frames keep arriving (flat out).
            self._next_poll = now + 0.001
            self._poll(now)
        if not rx and emulator is not None and timeout == 0.0:
            # Not waiting (the loop's last look every cycle): one look at what is due now, which
            # the poll above, if it ran, just took.
            if not polled:
                self._poll(now)
        elif not rx and emulator is not None:
            # Nothing queued: only time-driven frames (heartbeats) can still come; let the
            # emulator produce them while waiting out the timeout (a wall-clock wait).
            deadline = None if timeout is None else time.monotonic() + timeout
            while True:
                self._poll(clock())
                now = time.monotonic()
                if rx or (deadline is not None and now >= deadline):
                    break
                wait = 0.001 if deadline is None else max(0.0, min(0.001, deadline - now))
                with self._cond:
                    self._waiting += 1
                    try:
                        if not rx:  # woken at once by a frame from another thread's send
                            self._cond.wait(wait)
                    finally:
                        self._waiting -= 1
        if rx:
            return rx.popleft(), True  # filtered when queued (_accepts)
        return None, False
