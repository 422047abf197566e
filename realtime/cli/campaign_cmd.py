"""``hman campaign``: record N flat-out trials per object on the built-in emulator (a data set)."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

from hman_driver.config import (
    ConfigError,
    HManConfig,
    default_config_path,
    default_objects_path,
    load_objects,
)

from .. import campaign
from ..campaign import TrialOutcome, TrialSpec
from . import run_cmd
from .common import UsageError, check_output_dir, load, non_negative_int, positive_int


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "campaign",
        help="record N flat-out trials per object on the built-in emulator (recognition data set)",
        description="Run N trials (surface search, tap, indentation, sliding) per object flat out on the "
        "built-in emulator, each recorded to OUT/<object>/<object>-tNN.mcap exactly as `hman run "
        "--pace flat-out --record` would. Trial k is the emulator's trial k (the object's trial-to-trial "
        "variation); seeds come from --seed and the object name, so a campaign is reproducible. Resumable: "
        "trials already recorded as completed are skipped.",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="campaign folder (e.g. recordings/campaign)")
    p.add_argument("--objects", default="all", help="'all' (config/objects.yaml) or a comma-separated list")
    p.add_argument(
        "--trials",
        type=positive_int,
        default=25,
        help="trials per object (default: %(default)s, the paper's)",
    )
    p.add_argument("--jobs", type=positive_int, default=2, help="worker processes (default: %(default)s)")
    run_cmd.add_duration_args(p)
    p.add_argument("--seed", type=non_negative_int, default=0, help="campaign seed (default: %(default)s)")
    p.add_argument("--config", metavar="YAML", help="config file (default: config/hman.yaml)")
    p.add_argument("--no-resume", action="store_true", help="re-record trials that are already there")
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the trials on a Dask distributed cluster (e.g. tcp://lab-pc1:8786) instead of --jobs "
        "local processes; OUT and --config must be at the same paths on every worker (docs/recognition.md)",
    )
    p.set_defaults(func=run)


def object_list(text: str) -> list[str]:
    """``all`` or a comma-separated list, checked against the object library."""
    known = list(load_objects().objects)
    if text.strip() == "all":
        return known
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in known]
    if bad or not names:
        raise UsageError(
            f"--objects: unknown {', '.join(bad) if bad else repr(text)} (not in {default_objects_path()}); "
            f"known: {', '.join(known)}"
        )
    return names


def run_args(argv: Sequence[str]) -> argparse.Namespace:
    """``hman run`` arguments parsed by ``hman run``'s own parser (same defaults, same checks)."""
    p = argparse.ArgumentParser(prog="hman")
    sub = p.add_subparsers(dest="command", required=True)
    run_cmd.add_parser(sub)
    return p.parse_args(["run", *argv])


#: A worker's loaded configs, by what they were loaded from (:func:`trial_config`).
_CONFIGS: dict[tuple[object, ...], HManConfig] = {}
_MAX_CONFIGS = 8


def trial_config(args: argparse.Namespace) -> HManConfig:
    """The config of a trial's ``hman run`` arguments, loaded once per worker process: every
    trial of a campaign gives the same files and overrides, and loading them (YAML, bounds, the
    EDS and object checks) cost ~50 ms of CPU per trial. The config is frozen dataclasses, so
    trials sharing one cannot affect each other; a file changed on disk (mtime) is loaded anew."""
    overrides = run_cmd.overrides_from(args)
    files = [Path(args.config) if args.config else default_config_path(), default_objects_path()]
    files += [Path(f) for f in getattr(args, "config_overlay", None) or ()]
    stamps = tuple((str(f), os.stat(f).st_mtime_ns if f.is_file() else None) for f in files)
    key = (repr(overrides), args.object, getattr(args, "interface", None), getattr(args, "channel", None), stamps)
    cfg = _CONFIGS.get(key)
    if cfg is None:
        cfg = load(args, overrides)
        if len(_CONFIGS) >= _MAX_CONFIGS:
            _CONFIGS.clear()
        _CONFIGS[key] = cfg
    return cfg


@contextlib.contextmanager
def argv_as(argv: list[str]) -> Iterator[None]:
    """The recording's ``command`` metadata names the ``hman run`` that reproduces the trial."""
    old = sys.argv
    sys.argv = argv
    try:
        yield
    finally:
        sys.argv = old


def run_one(spec: TrialSpec, argv: list[str] | None = None) -> TrialOutcome:
    """One campaign trial through ``hman run``'s code path (picklable: the workers call it);
    ``argv``: other ``hman run`` arguments for it than ``spec.run_argv()`` (``hman session``).

    A campaign trial writes its recording in the loop's process (``--record-in-process``): on
    the emulator, flat out, a recorder process per worker competes with the loops for the cores
    (−15 % CPU per trial measured, ``hman bench campaign --record-in-process``). Its file is as
    crash-safe (chunks closed every 100 ms); one whose process died is re-recorded on resume."""
    argv = [*spec.run_argv(), "--record-in-process"] if argv is None else argv
    args = run_args(argv)
    try:
        actions = run_cmd.parse_actions(args.actions)
        cfg = trial_config(args)
        with argv_as(["hman", "run", *argv]):
            done = run_cmd.run_trial(args, cfg, actions, status=None, say=None)
    except (run_cmd.RunError, ConfigError, ValueError, OSError) as exc:
        return TrialOutcome(spec, "failed", str(exc))
    except KeyboardInterrupt:
        return TrialOutcome(spec, "aborted", "interrupted")
    r, rep = done.result, done.recording
    s = r.series
    robot_s = float(s["t"][-1]) if len(s) else 0.0
    end = {"x_normal_m": "x_n", "x_tangential_m": "x_t", "force_normal_n": "f_n"}
    out = TrialOutcome(
        spec,
        r.status,
        r.reason,
        wall_s=done.wall_s,
        robot_s=robot_s,
        estimates=dict(r.estimates),
        recording=rep.line() if rep is not None else "",
        end_pose={k: round(float(s[c][-1]), 6) for k, c in end.items()} if len(s) else {},
    )
    if rep is not None and not rep.complete:  # records lost: the file is not a faithful trial
        out.status, out.reason = "failed", f"recording incomplete: {rep.line()}"
    return out


def run(args: argparse.Namespace) -> int:
    if args.trials < 1 or args.jobs < 1:
        print("hman campaign: --trials and --jobs must be ≥ 1", file=sys.stderr)
        return 2
    objects = object_list(args.objects)
    out = check_output_dir(args.out, "--out")
    if args.scheduler:  # workers resolve paths themselves: give them the same absolute ones
        out = Path(out).resolve()
        args.config = str(Path(args.config).resolve()) if args.config else None
    specs = campaign.plan(
        out,
        objects,
        args.trials,
        seed=args.seed,
        indentation_s=args.indentation_s,
        sliding_s=args.sliding_s,
        config=args.config,
    )
    cfg = load(args, run_cmd.overrides_from(args))  # a bad config or override fails here, not in every worker
    print(
        f"hman campaign: {len(objects)} objects × {args.trials} trials → {out}/ with "
        + (f"the Dask cluster at {args.scheduler}" if args.scheduler else f"{args.jobs} worker(s)")
        + (f", indentation {args.indentation_s:g} s" if args.indentation_s is not None else "")
        + (f", sliding {args.sliding_s:g} s" if args.sliding_s is not None else ""),
        flush=True,
    )

    def progress(o: TrialOutcome, done: int, total: int) -> None:
        if o.status != "skipped":
            print(o.line(done, total), flush=True)

    durations = {
        "indentation_s": cfg.actions.indentation.duration_s,
        "sliding_s": cfg.actions.sliding.duration_s,
    }
    scheduler = None
    if args.scheduler:
        from .. import cluster

        try:  # connect now: an unreachable scheduler is one line, before anything is planned to run
            client = cluster.connect(args.scheduler)
        except cluster.ClusterError as exc:
            print(f"hman campaign: {exc}", file=sys.stderr)
            return 2
        scheduler = cluster.dask_scheduler(args.scheduler, client)
    try:
        summary = campaign.run_campaign(
            specs,
            run_one,
            jobs=args.jobs,
            resume=not args.no_resume,
            on_outcome=progress,
            durations=durations,
            scheduler=scheduler,
        )
    except campaign.CampaignMismatch as exc:
        print(f"hman campaign: {exc}", file=sys.stderr)
        return 2
    finally:
        if scheduler is not None:
            client.close()
    for line in summary.lines():
        print(line)
    if summary.interrupted:
        return 130
    return 0 if not summary.failed else 1
