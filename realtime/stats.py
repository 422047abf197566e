"""Per-cycle timing: lateness, compute time, overruns; the summary every run ends with."""

from __future__ import annotations

from array import array
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class Quantiles:
    median: float
    p99: float
    p999: float
    max: float

    @classmethod
    def of_us(cls, seconds: np.ndarray) -> Quantiles:
        if seconds.size == 0:
            return cls(0.0, 0.0, 0.0, 0.0)
        us = seconds * 1e6
        q = np.percentile(us, [50, 99, 99.9])
        return cls(float(q[0]), float(q[1]), float(q[2]), float(us.max()))


@dataclass(frozen=True)
class TimingSummary:
    rate_hz: float
    cycles: int
    lateness_us: Quantiles
    compute_us: Quantiles
    overruns: int  # cycles that ended after the next deadline
    late_500us: int  # cycles that started more than 500 µs late
    skipped: int  # deadlines dropped after stalls

    def as_dict(self) -> dict:
        return asdict(self)

    def line(self) -> str:
        lt, ct = self.lateness_us, self.compute_us
        return (
            f"{self.cycles} cycles at {self.rate_hz:g} Hz: lateness median {lt.median:.1f} µs, p99 {lt.p99:.1f}, "
            f"p99.9 {lt.p999:.1f}, max {lt.max:.0f}; compute median {ct.median:.1f} µs, p99 {ct.p99:.1f}, "
            f"max {ct.max:.0f}; overruns {self.overruns}, >500 µs late {self.late_500us}"
        )


def overran(lateness, compute, period):  # type: ignore[no-untyped-def]
    """A cycle (or an array of them) ended after the next deadline: floats or numpy arrays."""
    return lateness + compute > period


class CycleTimer:
    """Preallocated per-cycle records: the loop writes three numbers, nothing allocates.

    Stored in ``array.array`` (plain C doubles and bytes): a store there is a fraction of a
    numpy scalar store's cost, which at 1 kHz, with numpy's code cold between cycles, was a few
    microseconds per cycle. The summary views them as numpy arrays without copying."""

    __slots__ = ("compute", "lateness", "n", "overrun", "period")

    def __init__(self, period_s: float, capacity: int) -> None:
        self.period = period_s
        self.lateness = array("d", bytes(8 * capacity))
        self.compute = array("d", bytes(8 * capacity))
        self.overrun = array("b", bytes(capacity))
        self.n = 0

    @classmethod
    def of(cls, period_s: float, lateness: np.ndarray, compute: np.ndarray) -> CycleTimer:
        """A timer holding cycles already measured (e.g. many trials' recorded ``lateness`` and
        ``compute`` columns, joined), for one :meth:`summary` over all of them."""
        timer = cls(period_s, max(1, lateness.size))
        n = timer.n = lateness.size
        # written through numpy views of the arrays (an array.array slice takes only arrays)
        np.frombuffer(timer.lateness, dtype=np.float64)[:n] = lateness
        np.frombuffer(timer.compute, dtype=np.float64)[:n] = compute
        np.frombuffer(timer.overrun, dtype=np.int8)[:n] = overran(lateness, compute, period_s)
        return timer

    def record(self, lateness: float, compute: float) -> bool:
        """Store one cycle; returns True if it overran (ended after the next deadline)."""
        i = self.n
        if i >= len(self.lateness):
            self._grow()
        over = overran(lateness, compute, self.period)
        self.lateness[i] = lateness
        self.compute[i] = compute
        self.overrun[i] = over
        self.n = i + 1
        return over

    def _grow(self) -> None:
        for a in (self.lateness, self.compute, self.overrun):
            a.frombytes(bytes(a.itemsize * len(a)))  # twice the size, zero-filled

    def summary(self, skipped: int = 0) -> TimingSummary:
        n = self.n
        lat = np.frombuffer(self.lateness, dtype=np.float64)[:n]
        comp = np.frombuffer(self.compute, dtype=np.float64)[:n]
        overrun = np.frombuffer(self.overrun, dtype=np.int8)[:n]
        return TimingSummary(
            rate_hz=1.0 / self.period,
            cycles=n,
            lateness_us=Quantiles.of_us(lat),
            compute_us=Quantiles.of_us(comp),
            overruns=int(overrun.sum()),
            late_500us=int((lat > 500e-6).sum()),
            skipped=skipped,
        )
