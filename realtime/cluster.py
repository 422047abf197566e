"""Campaign trials on a Dask distributed cluster (``hman campaign --scheduler ADDRESS``).

A campaign's trials are independent, so any executor that runs ``runner(spec)`` somewhere and
hands back the :class:`~realtime.campaign.TrialOutcome` will do. :func:`dask_scheduler` is that
executor for a ``distributed`` scheduler: one task per trial, submitted in the campaign's
trial-major order (as priorities, so a stopped campaign has every object about equally far), the
outcomes reported as they complete. Resume stays where it was (``run_campaign`` skips completed
files before anything is submitted), and so does the progress (its ``on_outcome``).

The workers import the runner by name (``realtime.cli.campaign_cmd.run_one``): every worker needs
this package and the config files at the same paths, and the recordings are written to the
spec's path *on the worker* — a folder shared by all (NFS), or the campaign resumes and reads
nothing of what a worker kept locally. docs/recognition.md says how to start one on lab PCs.

``dask`` and ``distributed`` are the optional ``cluster`` extra: imported here only.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Sequence
from typing import Any

from .campaign import Scheduler, TrialOutcome, TrialSpec

CONNECT_TIMEOUT_S = 10.0


class ClusterError(RuntimeError):
    """The cluster cannot be used (no ``distributed``, scheduler unreachable); one line."""


def guarded(runner: Callable[[TrialSpec], TrialOutcome], spec: TrialSpec) -> TrialOutcome:
    """``runner(spec)`` on a worker; an exception becomes a ``failed`` outcome (a trial never
    takes the campaign down), as the local pool's workers do."""
    try:
        return runner(spec)
    except Exception as exc:
        return TrialOutcome(spec, "failed", f"{type(exc).__name__}: {exc}")


def connect(address: Any) -> Any:
    """A ``distributed.Client`` on ``address`` (a ``tcp://host:8786`` string or a cluster object)."""
    try:
        from distributed import Client
    except ImportError:
        raise ClusterError(
            "--scheduler needs dask and distributed: install the stack with its `cluster` extra "
            "(pip install -e '.[cluster]'; ./dev installs it)"
        ) from None
    try:
        return Client(address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ClusterError(f"cannot reach the Dask scheduler at {address}: {exc}") from None


def dask_scheduler(address: Any, client: Any = None) -> Scheduler:
    """A :data:`~realtime.campaign.Scheduler` running each trial as a task on the cluster at
    ``address`` (or on an existing ``client``, which it then leaves open)."""

    def schedule(
        todo: Sequence[TrialSpec],
        runner: Callable[[TrialSpec], TrialOutcome],
        report: Callable[[TrialOutcome], None],
    ) -> bool:
        from distributed import as_completed

        own = client is None
        c = connect(address) if own else client
        run = uuid.uuid4().hex[:8]  # task keys unique per campaign run (a re-run is new work)
        futures = {}
        try:
            for i, spec in enumerate(todo):
                key = f"hman-trial-{spec.object}-t{spec.trial:02d}-{run}"
                fut = c.submit(guarded, runner, spec, key=key, pure=False, priority=len(todo) - i)
                futures[fut] = spec
            try:
                for fut in as_completed(futures):
                    try:
                        outcome = fut.result()
                    except Exception as exc:  # the worker died (KilledWorker) or the task was lost
                        outcome = TrialOutcome(
                            futures[fut], "failed", f"on the cluster: {type(exc).__name__}: {exc}"
                        )
                    report(outcome)
            except KeyboardInterrupt:
                # Pending trials are cancelled; a trial already running on a worker cannot be
                # interrupted through Dask and finishes (its file closes as completed, or a resume
                # records it again).
                c.cancel(list(futures))
                return True
        finally:
            if own:
                c.close()
        return False

    return schedule
