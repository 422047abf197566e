"""``hman session``: record trials object by object on the robot, guided (docs/deploy.md)."""

from __future__ import annotations

import argparse
import getpass
import shlex
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

from hman_driver.config import default_config_path

from .. import campaign
from ..session import MANIFEST_VERSION, Manifest, ManifestError, TrialEntry, load_manifest
from ..trial_meta import utc_iso
from . import run_cmd
from .campaign_cmd import object_list, run_one
from .common import (
    UsageError,
    add_bus_args,
    add_overlay_args,
    check_output_dir,
    is_real_bus,
    load,
    positive_int,
)

PAUSE_S = 5.0  # between two trials on the robot (the finger at home): the object relaxes after the indentation


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "session",
        help="record trials object by object on the robot: mount, trials, next (resumable)",
        description="For each object: ask for it to be mounted (Enter: go on, s: skip it, q: stop), "
        "then record its trials to OUT/<object>/<object>-tNN.mcap (the layout of `hman campaign`, which "
        "`hman recognise` reads), each ending with the finger lifted off the object and back at the home "
        "pose (hman run --home), with a pause between them, and keep OUT/session.json (operator, times, "
        "config, each trial's status, where it left the finger, and note). Run again on the same OUT to resume.",
    )
    add_bus_args(p)
    add_overlay_args(p)
    p.add_argument(
        "--objects", required=True, help="comma-separated object names (on the emulator: of objects.yaml)"
    )
    p.add_argument("--trials", type=positive_int, required=True, help="trials per object")
    p.add_argument("--out", required=True, metavar="DIR", help="session folder")
    p.add_argument("--actions", type=run_cmd.actions_arg, default=",".join(campaign.DEFAULT_ACTIONS))
    run_cmd.add_duration_args(p)
    p.add_argument(
        "--pace", choices=["realtime", "flat-out"], default="realtime", help="flat-out only with the emulator"
    )
    p.add_argument(
        "--pause-s",
        type=float,
        default=None,
        metavar="S",
        help=f"pause between trials, the finger at home (default {PAUSE_S:g} s; 0 flat out)",
    )
    p.add_argument("--operator", default=None, help="who records (default: the login name)")
    p.add_argument(
        "--yes", action="store_true", help="answer every prompt with Enter (scripts, the emulator)"
    )
    p.set_defaults(func=run)


def objects_arg(text: str, emulated: bool) -> list[str]:
    """On the emulator the library's names; on the robot any names usable as folder names."""
    if emulated:
        return object_list(text)
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if not all(c.isalnum() or c in "-_." for c in n) or n in (".", "..")]
    if bad or not names:
        raise UsageError(
            f"--objects: {', '.join(bad) if bad else repr(text)}: expected names of letters, digits, - _ ."
        )
    return names


class Operator:
    """The prompts: answered from ``stdin`` (a terminal or a script), or all Enter with ``yes``.
    End of input is ``q``."""

    def __init__(self, yes: bool, stdin: TextIO, say: Callable[[str], None]) -> None:
        self.yes, self.stdin, self.say = yes, stdin, say

    def ask(self, prompt: str) -> str:
        if self.yes:
            self.say(f"{prompt}(--yes)")
            return ""
        print(prompt, end="", flush=True)
        line = self.stdin.readline()
        return "q" if line == "" else line.strip()


def trial_argv(spec: campaign.TrialSpec, args: argparse.Namespace) -> list[str]:
    """``hman run`` arguments of one session trial: the campaign's, on this session's bus and pace,
    ending at the home pose (``--home``: the next trial's set-up zeroes the encoders there)."""
    argv = [*spec.run_argv(), "--home"]
    i = argv.index("--pace")
    argv[i + 1] = args.pace
    for opt, val in (("--interface", args.interface), ("--channel", args.channel)):
        if val:
            argv += [opt, val]
    for f in args.config_overlay:
        argv += ["--config-overlay", f]
    return argv


def finger_put_home(op: Operator, yes: bool, real: bool, home: dict) -> bool:  # type: ignore[type-arg]
    """A trial that stopped before its way home left the finger where it was, the drives disabled:
    the next set-up would zero the encoders and bias the sensor there. The operator moves it home
    by hand (Enter) or stops (q); with ``yes`` on the robot the session stops, on the emulator
    (every emulated trial starts at home) it goes on. False: stop the session."""
    where = ", ".join(f"{k} = {v:+.4f}" for k, v in home.items() if k != "reached")
    print(f"the finger did not get back home ({where or 'no cycle recorded'}); the drives are disabled", flush=True)
    if yes:
        if real:
            print("hman session: stopped: move the finger home by hand, then run the same command to resume", flush=True)
            return False
        return True
    return op.ask("move it to the home pose by hand and press Enter (q: stop): ") != "q"


def run(args: argparse.Namespace) -> int:
    real = is_real_bus(args)
    if args.pace == "flat-out" and real:
        raise UsageError("--pace flat-out is for the emulator; on the robot a session runs in real time")
    if args.pause_s is not None and not args.pause_s >= 0:
        raise UsageError(f"--pause-s {args.pause_s}: expected a number of seconds >= 0")
    emulated = args.interface is None
    objects = objects_arg(args.objects, emulated)
    run_cmd.parse_actions(args.actions)
    out = check_output_dir(args.out, "--out")
    load(args, run_cmd.overrides_from(args))  # a bad config fails here, before any prompt
    out.mkdir(parents=True, exist_ok=True)
    if args.config:
        args.config = str(Path(args.config).resolve())
    args.config_overlay = [str(Path(f).resolve()) for f in args.config_overlay]
    target = f"{args.interface} {args.channel}" if args.interface else "built-in emulator"
    try:
        manifest = load_manifest(out)
    except ManifestError as exc:
        raise UsageError(str(exc)) from None
    if manifest is None:
        manifest = Manifest(
            operator=args.operator or getpass.getuser(),
            started=utc_iso(),
            config=args.config or str(default_config_path()),
            config_overlays=args.config_overlay,
            target=target,
            objects=objects,
            trials=args.trials,
        )
    elif (manifest.config, manifest.config_overlays) != (
        args.config or str(default_config_path()),
        args.config_overlay,
    ):
        raise UsageError(
            f"{out}/session.json was recorded with config {manifest.config} and overlays "
            f"{manifest.config_overlays or 'none'}: give the same --config/--config-overlay to resume, or another --out"
        )
    pause = args.pause_s if args.pause_s is not None else (0.0 if args.pace == "flat-out" else PAUSE_S)
    manifest.pause_s, manifest.version = pause, MANIFEST_VERSION
    manifest.runs.append({"time": utc_iso(), "command": shlex.join(["hman", *sys.argv[1:]])})
    manifest.save(out)
    specs = campaign.plan(
        out, objects, args.trials, actions=run_cmd.parse_actions(args.actions),
        indentation_s=args.indentation_s, sliding_s=args.sliding_s, config=args.config,
    )  # fmt: skip
    op = Operator(args.yes, sys.stdin, lambda line: print(line, flush=True))
    print(
        f"hman session: {len(objects)} object(s) × {args.trials} trial(s) via {target} → {out}/", flush=True
    )
    failed = 0
    stopped = False
    wait = threading.Event()  # the pause: wait() on an event nobody sets
    for obj in objects:
        todo = [s for s in specs if s.object == obj and campaign.recorded_status(s.path) != "completed"]
        if not todo:
            print(f"{obj}: all {args.trials} trial(s) recorded", flush=True)
            continue
        answer = op.ask(f"mount {obj} ({len(todo)} trial(s) to record) and press Enter (s: skip, q: stop): ")
        if answer == "q":
            print("hman session: stopped by the operator; run the same command again to resume", flush=True)
            break
        if answer == "s":
            for s in todo:
                manifest.record(
                    TrialEntry(
                        obj,
                        s.trial,
                        str(s.path.relative_to(out)),
                        "skipped",
                        "skipped by the operator",
                        utc_iso(),
                    )
                )
            manifest.save(out)
            continue
        for k, spec in enumerate(todo):
            if k and pause > 0:
                print(f"pause {pause:g} s (the finger at home)", flush=True)
                wait.wait(pause)
            outcome = run_one(spec, trial_argv(spec, args))
            print(outcome.line(), flush=True)
            home = {"reached": outcome.status == "completed", **outcome.end_pose}  # home is the last action
            note = ""
            if not args.yes:
                note = op.ask(f"note for {obj} t{spec.trial:02d} (Enter: none): ")
            manifest.record(
                TrialEntry(
                    obj,
                    spec.trial,
                    str(spec.path.relative_to(out)),
                    outcome.status,
                    outcome.reason,
                    utc_iso(),
                    note,
                    home,
                )
            )
            manifest.save(out)
            failed += not outcome.ok
            if not home["reached"] and not finger_put_home(op, args.yes, real, home):
                stopped = True
                break
        if stopped:
            break
        if home["reached"]:
            print(f"{obj}: done; the finger is at home: swap the object", flush=True)
    done = sum(e.status == "completed" for e in manifest.entries)
    print(
        f"hman session: {done} trial(s) completed in {out}/session.json; {failed} not completed this run",
        flush=True,
    )
    return 1 if failed else 0
