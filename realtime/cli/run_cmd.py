"""``hman run``: one trial (a sequence of exploration actions on one object)."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from hman_driver.config import HManConfig

from ..actions import ACTION_NAMES, Action, Hold, Home
from ..trial import Trial, TrialResult
from .common import (
    Target,
    UsageError,
    add_bus_args,
    add_overlay_args,
    check_output_file,
    is_real_bus,
    load,
    positive_seconds,
    target,
)

if TYPE_CHECKING:
    # The recorder (and the recording format under it) is imported when a run records.
    from recognition.model import Model
    from recognition.recording import Recorder, RecorderReport

    from ..live import LiveView


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="run a trial: surface search, then the given actions, on the emulator or the robot",
        description="Bias the force sensor, zero the encoders, find the surface, then run the actions "
        "(tap, indentation, sliding) while the DEKF estimates the object's properties. Without "
        "--interface the built-in emulator is the robot; with --interface socketcan --channel can0 the real one.",
    )
    add_bus_args(p)
    add_overlay_args(p)
    p.add_argument(
        "--actions",
        type=actions_arg,
        default=",".join(ACTION_NAMES),
        help="comma-separated, default: %(default)s",
    )
    p.add_argument(
        "--pace",
        choices=["realtime", "flat-out"],
        default="realtime",
        help="realtime (default) paces at loop.rate_hz; flat-out only with the emulator",
    )
    add_duration_args(p)
    rec = p.add_mutually_exclusive_group()
    rec.add_argument(
        "--record",
        metavar="PATH",
        help="MCAP file to record the trial to (default: recordings/<object>-<UTC time>.mcap)",
    )
    rec.add_argument("--no-record", action="store_true", help="do not record the trial")
    p.add_argument("--force", action="store_true", help="overwrite the --record file if it exists")
    p.add_argument(
        "--record-in-process",
        action="store_true",
        help="with --pace flat-out: write the recording in this process, without a recorder process "
        "(what the campaign's workers may use; a SIGKILL then leaves a file for `hman recover`)",
    )
    p.add_argument(
        "--model",
        metavar="MODEL",
        help="end the trial with the object a `hman recognise fit` model predicts from its estimates "
        "(printed and recorded as an event); MP features only",
    )
    p.add_argument(
        "--live",
        action="store_true",
        help="serve the trial to Foxglove over WebSocket while it runs (decimated, off the loop's path)",
    )
    p.add_argument(
        "--live-port", type=int, default=8765, metavar="N", help="live view port (default: %(default)s)"
    )
    p.add_argument(
        "--live-host", default="127.0.0.1", help="live view address (default: %(default)s; no authentication)"
    )
    p.add_argument(
        "--home",
        action="store_true",
        help="after the actions, lift off the object and go back to the home pose (actions.home: "
        "speed-limited, force-watched, the supervisor on), where the next trial's set-up starts",
    )
    add_fault_args(p)
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="everything but torque: drives configured but never enabled, zero torque sent, the loop, "
        "sensor, supervisor and recording running; the actions are not run, the home pose is held",
    )
    p.add_argument(
        "--dry-run-s",
        type=positive_seconds,
        default=DRY_RUN_S,
        metavar="S",
        help="length of a dry run (default: %(default)s s)",
    )
    p.add_argument(
        "--progress",
        type=positive_seconds,
        metavar="S",
        help="print 'progress t=<robot s> wall=<epoch s>' every S s of wall time (for scripts; I/O on the loop)",
    )
    p.set_defaults(func=run)


DRY_RUN_S = 5.0  # s of loop in a dry run: long enough to see the timing and the sensor settle


def trial_actions(args: argparse.Namespace, actions: list[str]) -> list[str]:
    """The action names this run records: ``hold`` for a dry run, else ``actions`` (and ``home``
    with ``--home``)."""
    if getattr(args, "dry_run", False):
        return [Hold.name]
    return [*actions, Home.name] if getattr(args, "home", False) else actions


def trial_sequence(args: argparse.Namespace, cfg: HManConfig, actions: list[str]) -> list[str | Action]:
    """What :class:`Trial` runs after the surface search: the hold of a dry run, or the actions
    and, with ``--home``, the way back to the home pose."""
    if getattr(args, "dry_run", False):
        return [Hold(args.dry_run_s)]
    if getattr(args, "home", False):
        return [*actions, Home(cfg.actions.home, cfg.actions.surface_search.force_threshold_n)]
    return list(actions)


def add_fault_args(p: argparse.ArgumentParser) -> None:
    """``--fault KIND[:ARGS][@T]`` (repeatable; ``hman run``, ``sim``, ``check``): emulator only."""
    from sim_backend.faults import fault_arg, fault_help

    p.add_argument(
        "--fault",
        action="append",
        type=fault_arg,
        default=[],
        metavar="KIND[:ARGS][@T]",
        help="inject a fault into the emulator, T s after the trial starts (repeatable); ARGS key=value,...; "
        "kinds: " + fault_help().replace("%", "%%"),
    )


def check_faults(args: argparse.Namespace, preflight: bool = False) -> None:
    """``--fault`` acts on the emulator: refuse it on a real bus, before anything runs; a
    preflight-only kind (a node missing) only for ``hman check`` (``preflight``)."""
    if getattr(args, "fault", None) and is_real_bus(args):
        raise UsageError(
            f"--fault is injected by the emulator; on {args.interface} {args.channel} there is none "
            "(run without --interface, or inject in `hman sim`)"
        )
    if not preflight:
        refuse_preflight_faults(args)


def refuse_preflight_faults(args: argparse.Namespace) -> None:
    """A preflight-only ``--fault`` kind is for ``hman check``: refused by ``run`` and ``sim``."""
    for f in getattr(args, "fault", None) or ():
        if f.kind.preflight_only:
            raise UsageError(f"--fault {f.spec or f.name}: a preflight fault, played by `hman check` only")


def add_duration_args(p: argparse.ArgumentParser) -> None:
    """``--indentation-s`` / ``--sliding-s`` (``hman run`` and ``hman campaign``): positive, finite."""
    p.add_argument("--indentation-s", type=positive_seconds, help="override actions.indentation.duration_s")
    p.add_argument("--sliding-s", type=positive_seconds, help="override actions.sliding.duration_s")


def parse_actions(text: str) -> list[str]:
    """The action names of ``--actions`` (``ValueError`` naming the unknown ones)."""
    names = [a.strip() for a in text.split(",") if a.strip()]
    bad = [a for a in names if a not in ACTION_NAMES]
    if bad or not names:
        raise ValueError(
            f"unknown {', '.join(bad) if bad else repr(text)}; choose from {', '.join(ACTION_NAMES)}"
        )
    return names


def actions_arg(text: str) -> str:
    """argparse type of ``--actions``: checked at parse time, kept as written (campaign specs)."""
    try:
        parse_actions(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def overrides_from(args: argparse.Namespace) -> dict:
    ov: dict = {}
    if args.indentation_s is not None:
        ov.setdefault("actions", {})["indentation"] = {"duration_s": args.indentation_s}
    if args.sliding_s is not None:
        ov.setdefault("actions", {})["sliding"] = {"duration_s": args.sliding_s}
    return ov


def recording_path(args: argparse.Namespace) -> Path | None:
    """--record PATH, or the default name; None with --no-record."""
    if args.no_record:
        return None
    if args.record:
        return Path(args.record)
    from ..trial_meta import default_path

    path = default_path(args.object)
    k = 1
    while path.exists():  # two runs within a second
        path = path.with_name(f"{path.stem.rsplit('~', 1)[0]}~{k}.mcap")
        k += 1
    return path


def make_recorder(
    args: argparse.Namespace, cfg: HManConfig, tgt: Target, actions: list[str], path: Path
) -> Recorder:
    """The recorder for this run, started (its process spawns while the robot is set up)."""
    from recognition.recording import Recorder, recorder_priority

    from ..record import COLUMNS
    from ..trial_meta import config_attachments, trial_metadata

    emulated = tgt.emulator is not None
    seed = args.seed if args.seed is not None else (cfg.plant.seed if emulated else None)
    dry = getattr(args, "dry_run", False)
    overlays = [str(Path(f).resolve()) for f in getattr(args, "config_overlay", None) or ()]
    meta = trial_metadata(
        obj=args.object,
        trial=args.trial,
        actions=trial_actions(args, actions),
        seed=seed,
        target=tgt.description,
        emulated=emulated,
        pace=args.pace,
        cfg=cfg,
        config_path=args.config,
        extra={"dry_run": "true" if dry else "false", "config_overlays": ",".join(overlays)},
    )
    if path.exists() and not getattr(args, "force", False):
        raise RunError(f"{path} exists: refusing to overwrite a recording; give another --record path or add --force")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.open("wb").close()  # fail here, before the robot moves, if the file cannot be written
    rec = Recorder(
        path,
        columns=COLUMNS,
        metadata=meta,
        attachments=config_attachments(cfg, args.config, emulated, overlays),
        blocking=args.pace == "flat-out",  # nobody waits on a deadline: back-pressure, never drop
        loop_cpu=cfg.loop.cpu,
        rt_priority=recorder_priority(cfg) if args.pace == "realtime" else 0,
        in_process=args.pace == "flat-out" and getattr(args, "record_in_process", False),
    )
    return rec.start()


def with_progress(on_cycle: Callable[[tuple[float, ...]], None] | None, every_s: float):  # type: ignore[no-untyped-def]
    """Wrap ``on_cycle`` to print a progress line every ``every_s`` seconds of wall time."""
    state = {"next": 0.0}

    def cycle(row: tuple[float, ...]) -> None:
        if on_cycle is not None:
            on_cycle(row)
        if row[1] >= state["next"]:  # row[1]: the cycle's wall-clock time
            state["next"] = row[1] + every_s
            print(f"progress t={row[0]:.6f} wall={row[1]:.6f}", flush=True)

    return cycle


@contextlib.contextmanager
def stop_signals() -> Iterator[dict[str, bool]]:
    """Ctrl-C and SIGTERM stop the trial once: the first raises KeyboardInterrupt in the main
    thread, so the trial stops, the robot is shut down and the recording is closed with the
    trial's result; later ones are ignored while that clean-up runs (a second quick Ctrl-C used
    to cut it short and lose the report, the timing and the estimates). The trial also checks
    ``state["stopping"]`` every cycle (``Trial(stop_requested=…)``): a KeyboardInterrupt that lands
    in a finalizer is swallowed there, and the trial must stop all the same. SIGKILL remains for a hung
    process; the drives then stop on their own (their master-heartbeat watch)."""
    state = {"terminated": False, "stopping": False}

    def handler(signum: int, frame: object) -> None:
        if state["stopping"]:
            print(
                "hman run: already stopping: the robot is being shut down and the recording closed",
                file=sys.stderr,
            )
            return
        state["stopping"] = True
        state["terminated"] = signum == signal.SIGTERM
        raise KeyboardInterrupt

    # a campaign worker ignores SIGINT (its parent decides and sends SIGTERM): keep it so
    sigs = [signal.SIGTERM] + ([signal.SIGINT] if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN else [])
    try:
        old = {sig: signal.signal(sig, handler) for sig in sigs}
    except ValueError:  # not the main thread (run in-process by a test): leave it alone
        yield state
        return
    try:
        yield state
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


class RunError(RuntimeError):
    """The trial could not start (recording file, recorder process); ``str()`` is one line."""


@dataclass
class TrialRun:
    """What :func:`run_trial` made: the trial's result, its wall time and the recorder's report."""

    result: TrialResult
    wall_s: float
    recording: RecorderReport | None
    path: Path | None
    truth: dict[str, float] | None = None  # the emulated object's drawn properties (emulator only)
    prediction: str = ""  # with a model: the predicted object, posterior and runner-up (one line)
    fault: str = ""  # the supervisor condition that stopped the trial ("" if none did)
    injector: Any = None  # sim_backend.faults.FaultInjector with --fault (the emulator is its .emulator)
    reaction: str = ""  # the reaction used: quick_stop, retract, retract→quick_stop ("" if none)

    @property
    def exit_code(self) -> int:
        """``hman run``'s exit status: 0 done, 1 stopped (the report names the fault), 3 recording incomplete."""
        if not self.result.completed:
            return 1
        return 0 if self.recording is None or self.recording.complete else 3


#: estimate name → SurfaceParams field of the emulated object (rest_force depends on the pose)
TRUTH_FIELDS = {
    "restitution": "restitution",
    "stiffness": "stiffness_n_per_m",
    "viscosity": "viscosity_ns_per_m",
    "friction": "friction",
}


def emulated_truth(tgt: Target) -> dict[str, float] | None:
    """What the built-in emulator drew for this trial's object, by estimate name."""
    surface = getattr(tgt.emulator, "surface", None)
    if surface is None:
        return None
    return {k: float(getattr(surface, f)) for k, f in TRUTH_FIELDS.items()}


def run_trial(
    args: argparse.Namespace,
    cfg: HManConfig,
    actions: list[str],
    *,
    status: TextIO | None = None,
    say: Callable[[str], None] | None = print,
    model: Model | None = None,
    live: LiveView | None = None,
    tgt: Target | None = None,
) -> TrialRun:
    """One trial exactly as ``hman run`` makes it (target, recorder, set-up, trial, shut-down,
    closing the recording); ``hman campaign`` workers call it too. ``status``: the live status
    line's stream (a terminal), ``say``: the progress lines; ``model``: predict the object at the
    end (recorded as an event before the file closes); ``live``: a started live view fed every
    cycle; ``tgt``: a target that outlives the trial (``hman bench soak``: one emulator for many
    trials), else one is made from ``args`` for it. Raises :class:`RunError`."""
    dry = getattr(args, "dry_run", False)
    given = contextlib.nullcontext(tgt) if tgt is not None else None
    with stop_signals() as sig, given or target(args, cfg) as tgt:
        if say is not None and dry:
            say(
                f"hman run: dry run via {tgt.description}: drives configured but not enabled, zero torque, "
                f"{args.dry_run_s:g} s holding the home pose"
            )
        elif say is not None:
            say(
                f"hman run: {', '.join(actions)} on {args.object or 'the object under the finger'} via {tgt.description}"
            )
        path = recording_path(args)
        try:
            recorder = make_recorder(args, cfg, tgt, actions, path) if path is not None else None
        except OSError as exc:
            raise RunError(f"cannot record to {path}: {exc.strerror or exc}") from None
        if recorder is not None and say is not None:
            say(f"recording to {path}")
        rec_report = None
        with recorder if recorder is not None else contextlib.nullcontext():
            with lockstep_scope(tgt), tgt.robot(args.config, dry_run=dry) as robot:
                robot.setup(enable=not dry)
                if tgt.emulator is not None and args.pace == "flat-out":
                    # heartbeats both ways on the emulator's time: flat out outpaces the wall clock,
                    # and a heartbeat timeout is a time on the robot's scale, not the host's
                    robot.clock = tgt.emulator.lockstep()
                t0 = time.perf_counter()
                on_cycle = recorder.on_cycle if recorder is not None else None
                if live is not None:
                    from ..live import chain

                    on_cycle = chain(on_cycle, live.on_cycle)
                if args.progress:
                    on_cycle = with_progress(on_cycle, args.progress)
                trial = Trial(
                    robot,
                    cfg,
                    trial_sequence(args, cfg, actions),
                    pace=args.pace,
                    search_surface=not dry,
                    status=status,
                    on_cycle=on_cycle,
                    stop_requested=lambda: sig["stopping"],
                )
                if recorder is not None:
                    from recognition.recording import RecorderError

                    try:
                        recorder.begin(robot, trial)
                    except RecorderError as exc:
                        raise RunError(f"recorder: {exc}") from None
                injector = None
                if tgt.emulator is not None and getattr(args, "fault", None):
                    from sim_backend.faults import install

                    injector = install(tgt.emulator, args.fault, seed=getattr(args, "seed", None) or 0)
                    injector.arm()  # @T counts from the trial's first SYNC
                result = trial.run()
                wall = time.perf_counter() - t0
                if injector is not None:
                    injector.note_stop()  # the emulated robot as the trial left it, before the shutdown
                prediction = predict_event(model, result, trial.ctx.events) if model is not None else ""
                if sig["terminated"] and result.reason.startswith("interrupted"):
                    result.reason = "interrupted (SIGTERM)"
                if recorder is not None:
                    recorder.detach()  # the shutdown's frames are not part of the trial
            # the robot is shut down first; then the recording is closed
            if recorder is not None:
                rec_report = recorder.finish(result)
    truth = emulated_truth(tgt)
    return TrialRun(result, wall, rec_report, path, truth, prediction, trial.fault, injector, trial.reaction)


@contextlib.contextmanager
def lockstep_scope(tgt: Target) -> Iterator[None]:
    """The trial's :meth:`~sim_backend.Emulator.lockstep` (flat out) ends with the trial, after
    the robot's shutdown: an emulator that outlives it (``hman bench soak``) goes back to the wall
    clock for the next set-up, which has no SYNCs to advance lockstep time."""
    try:
        yield
    finally:
        if tgt.emulator is not None:
            tgt.emulator.wall_clock()


@contextlib.contextmanager
def start_live(args: argparse.Namespace, cfg: HManConfig) -> Iterator[LiveView | None]:
    """With ``--live``: the Foxglove live view, serving before the robot moves; RunError if not."""
    if not args.live:
        yield None
        return
    from ..live import LiveError, LiveView
    from ..record import COLUMNS

    try:
        view = LiveView(COLUMNS, port=args.live_port, host=args.live_host, period_s=cfg.period_s)
    except LiveError as exc:
        raise RunError(str(exc)) from None
    print(f"hman run: live view on ws://{args.live_host}:{view.port} (Foxglove: open connection)", flush=True)
    with view:
        yield view


def load_model(path: str) -> Model:
    """A ``hman recognise fit`` model whose features a trial's closing estimates give (MP);
    RunError (one line) otherwise — before the robot moves."""
    from recognition import model as rmodel

    try:
        m = rmodel.load(path)
    except rmodel.ModelError as exc:
        raise RunError(f"--model {exc}") from None
    other = [f for f in m.features if f not in rmodel.MP_ESTIMATES]
    if other:
        raise RunError(
            f"--model {path}: uses {', '.join(other)}; a run predicts from its estimates "
            f"({', '.join(rmodel.MP_ESTIMATES)}): fit with --features MP, or use `hman recognise predict` on the recording"
        )
    return m


def predict_event(model: Model, result: TrialResult, events: list[tuple[float, str, str]]) -> str:
    """The prediction line from the closing estimates, appended to the trial's events (so the
    recorder writes it to /hman/events, source action, action ``recognition``)."""
    from recognition.model import ModelError, mp_from_estimates

    est = dict(result.estimates)
    r = result.restitution
    if r is None or not r.ok:  # as recognition.dataset: a tap without a valid ψ̂ gives none
        est.pop("restitution", None)
    try:
        line = "predicted " + model.predict(mp_from_estimates(est)).line()
    except ModelError as exc:
        line = f"no prediction: {exc}"
    t = float(result.series["t"][-1]) if len(result.series) else 0.0
    events.append((t, "recognition", line))
    return line


def run(args: argparse.Namespace) -> int:
    actions = parse_actions(args.actions)
    if args.pace == "flat-out" and is_real_bus(args):
        raise UsageError(
            f"--pace flat-out is for the emulator (built in, virtual or vcan); on {args.interface} "
            f"{args.channel} the robot runs in real time (--pace realtime)"
        )
    if getattr(args, "record_in_process", False) and args.pace != "flat-out":
        raise UsageError(
            "--record-in-process is for --pace flat-out: at real-time pace the recording is written by "
            "its own process, off the loop's CPU"
        )
    if args.record:
        check_output_file(args.record, "--record")
    check_faults(args)
    cfg = load(args, overrides_from(args))
    try:
        # The live status line (rewritten in place with \r) is for a terminal; piped into a
        # log or a test it is noise, and I/O on the loop (--progress is the scripts' option).
        status = sys.stdout if sys.stdout.isatty() else None
        model = load_model(args.model) if args.model else None
        with start_live(args, cfg) as live:
            done = run_trial(
                args,
                cfg,
                actions,
                status=status,
                say=lambda line: print(line, flush=True),
                model=model,
                live=live,
            )
    except RunError as exc:
        print(f"hman run: {exc}", file=sys.stderr)
        return 1
    result, rec_report = done.result, done.recording
    report(result, done.wall_s, done.truth)
    if args.dry_run:
        print("dry run: the drives were configured but never enabled; every torque RPDO carried 0")
    if done.prediction:
        print(f"recognition: {done.prediction}")
    if rec_report is not None:
        print(rec_report.line())
        for w in rec_report.warnings():
            print(f"hman run: {w}", file=sys.stderr)
    return done.exit_code


def report(result: TrialResult, wall: float, truth: dict[str, float] | None = None) -> None:
    print(f"trial {result.status}{': ' + result.reason if result.reason else ''}")
    for _t, src, what in result.events:  # a stop that retracted: where the finger went (docs/faults.md)
        if src == "supervisor" and what.startswith("retract done: "):
            print(f"then retracted: {what.removeprefix('retract done: ')}")
    for line in result.rt:
        print(line)
    print(f"loop: {result.timing.line()}")
    print(
        f"wall time {wall:.2f} s for {result.series['t'][-1] if len(result.series) else 0:.2f} s of robot time"
    )
    r = result.restitution
    if r is not None:
        print(
            f"tap: ψ = {r.psi if r.psi is not None else float('nan'):.4f}"
            + (f" ({r.reason})" if not r.ok else "")
        )
    if not truth:
        print("estimates:")
        for k, v in result.estimates.items():
            print(f"  {k:12s} {v:12.4f}")
        return
    print("estimates vs the emulated object (this trial's draw):")
    print(f"  {'':12s} {'estimate':>12s} {'truth':>12s} {'error':>8s}")
    for k, v in result.estimates.items():
        t = truth.get(k)
        if t is None:
            print(f"  {k:12s} {v:12.4f} {'—':>12s}")
        else:
            err = f"{100 * (v - t) / t:+7.2f}%" if t else ""
            print(f"  {k:12s} {v:12.4f} {t:12.4f} {err:>8s}")
