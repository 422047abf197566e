"""Soft-real-time measures for the loop thread, each applied where the OS allows and reported
when refused: SCHED_FIFO, CPU affinity, locked memory, and the garbage collector kept out of
the cycle."""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
from dataclasses import dataclass, field

MCL_CURRENT, MCL_FUTURE = 1, 2


@dataclass
class RtReport:
    applied: list[str] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)
    # What apply() changed, for release() to put back. The affinity matters beyond the loop:
    # every process started afterwards inherits it (a QEMU VM started by the same test session
    # ran its two vCPUs on the one core the trial had pinned).
    previous_affinity: set[int] | None = None
    previous_policy: tuple[int, int] | None = None  # (policy, priority)
    memory_locked: bool = False

    def lines(self) -> list[str]:
        return [f"rt: {a}" for a in self.applied] + [f"rt: refused: {r}" for r in self.refused]


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def apply(priority: int = 80, cpu: int | None = None, lock_memory: bool = True) -> RtReport:
    """Apply the measures to the calling thread/process. Never raises; see the report."""
    rep = RtReport()
    ncpu = os.cpu_count() or 1
    if hasattr(os, "sched_setaffinity") and ncpu > 1:
        target = (ncpu - 1) if cpu is None else cpu
        try:
            before = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {target})
            rep.previous_affinity = before
            rep.applied.append(f"pinned to CPU {target} of {ncpu}")
        except OSError as exc:
            rep.refused.append(f"CPU affinity {target}: {exc.strerror}")
    if priority > 0 and hasattr(os, "sched_setscheduler"):
        try:
            before_policy = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            rep.previous_policy = before_policy
            rep.applied.append(f"SCHED_FIFO priority {priority}")
        except (OSError, PermissionError) as exc:
            rep.refused.append(
                f"SCHED_FIFO {priority}: {getattr(exc, 'strerror', exc)} (needs CAP_SYS_NICE or rtprio limit)"
            )
    if lock_memory:
        try:
            if _libc().mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
                rep.memory_locked = True
                rep.applied.append("memory locked (mlockall)")
            else:
                rep.refused.append(
                    f"mlockall: {os.strerror(ctypes.get_errno())} (needs CAP_IPC_LOCK or memlock limit)"
                )
        except OSError as exc:
            rep.refused.append(f"mlockall: {exc}")
    pause_gc()
    rep.applied.append("gc frozen and disabled during the run")
    return rep


def pause_gc() -> None:
    """Collect now, freeze what exists (never scanned again) and stop automatic collections.

    A trial's per-cycle records grow to millions of objects; a generation-2 pass over them costs
    tens of milliseconds, long enough to miss heartbeats even when running flat out."""
    gc.collect()
    gc.freeze()
    gc.disable()


def resume_gc() -> None:
    gc.enable()
    gc.unfreeze()


def release(report: RtReport | None = None) -> None:
    """Undo the measures: the gc always; with ``report`` (what :func:`apply` returned) the CPU
    affinity, scheduling policy and memory lock as they were before, else SCHED_OTHER."""
    resume_gc()
    # without a report nothing says what was there before: at least leave SCHED_FIFO
    policy = (os.SCHED_OTHER, 0) if report is None else report.previous_policy
    if policy is not None and hasattr(os, "sched_setscheduler"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, policy[0], os.sched_param(policy[1]))
    if report is None:
        return
    if report.previous_affinity is not None:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, report.previous_affinity)
    if report.memory_locked:
        with contextlib.suppress(OSError):
            _libc().munlockall()
