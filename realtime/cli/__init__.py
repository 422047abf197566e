"""The ``hman`` command: the stack's composition root.

This is the one place where the loop side meets the emulator: when no ``--interface`` is given,
commands start :class:`sim_backend.Emulator` on an in-process virtual bus (imported lazily, so
running on the robot never loads the emulator).

Each command lives in its own module, imported only when that command runs (or for ``hman
--help`` and unknown commands, which need them all): ``hman sim`` does not pay for the imports
of ``hman campaign`` or ``hman bench`` (seconds each under the vcan tests' TCG VM).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

#: command → (module of this package, its function that adds the command's parser), in the
#: order of ``hman --help``. ``record_cmd.add_parsers`` adds inspect, replay and recover.
COMMANDS: dict[str, tuple[str, str]] = {
    "check": ("check_cmd", "add_parser"),
    "sim": ("sim_cmd", "add_parser"),
    "run": ("run_cmd", "add_parser"),
    "bench": ("bench_cmd", "add_parser"),
    "inspect": ("record_cmd", "add_parsers"),
    "replay": ("record_cmd", "add_parsers"),
    "recover": ("record_cmd", "add_parsers"),
    "campaign": ("campaign_cmd", "add_parser"),
    "session": ("session_cmd", "add_parser"),
    "calibrate": ("calibrate_cmd", "add_parser"),
    "recognise": ("recognise_cmd", "add_parser"),
}


def command_of(argv: Sequence[str]) -> str | None:
    """The command named on the command line, if it is one of :data:`COMMANDS` (the only
    top-level options, ``-v``/``--verbose``/``-h``, take no value, so it is the first word
    that is not an option)."""
    for arg in argv:
        if arg == "--":
            return None
        if not arg.startswith("-"):
            return arg if arg in COMMANDS else None
    return None


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``hman`` parser: with ``command``, only that command's sub-parser (and only its
    module imported); without, all of them."""
    from .common import Parser  # one-line option errors, in every sub-parser too

    p = Parser(prog="hman", description="HMan haptic-exploration stack")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    wanted = [COMMANDS[command]] if command in COMMANDS else list(COMMANDS.values())
    done: set[tuple[str, str]] = set()
    for entry in wanted:
        if entry in done:
            continue
        done.add(entry)
        module, adder = entry
        getattr(importlib.import_module(f"{__name__}.{module}"), adder)(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run one ``hman`` command; every error the user can cause is one line on stderr and an
    exit code (2: bad option or config, 1: the bus or the robot, 130: Ctrl-C), never a traceback."""
    argv = sys.argv[1:] if argv is None else argv
    command = command_of(argv)
    name = f"hman {command}" if command else "hman"
    try:
        return _main(argv, name)
    except KeyboardInterrupt:  # also during the imports: the stack's modules load in _main
        print(f"{name}: interrupted", file=sys.stderr)
        return 130


def _main(argv: list[str], name: str) -> int:
    from hman_driver.config import ConfigError

    from .common import UsageError

    try:
        args = build_parser(command_of(argv)).parse_args(argv)
    except SystemExit as exc:  # argparse has printed its one line (or --help)
        return exc.code if isinstance(exc.code, int) else 2
    logging.basicConfig(
        level=[logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)],
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"{name}: config error: {exc}", file=sys.stderr)
        return 2
    except UsageError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    except (ConnectionError, TimeoutError, KeyError, OSError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"{name}: {msg}", file=sys.stderr)
        return 1
    except Exception as exc:
        if not _robot_error(exc):
            raise  # a bug: its traceback is the report
        print(f"{name}: {exc}", file=sys.stderr)
        return 1


def _robot_error(exc: Exception) -> bool:
    """A drive refusing, faulting or lost (hman_driver.drive_errors.DriveError, robot.DriveLost):
    the robot's answer, said in one line. DriveLost is looked up in sys.modules: a command that
    never loaded the robot (hman sim, recognise) cannot raise it, and need not import canopen."""
    from hman_driver.drive_errors import DriveError  # no canopen behind it

    robot = sys.modules.get("hman_driver.robot")
    return isinstance(exc, DriveError) or (robot is not None and isinstance(exc, robot.DriveLost))

if __name__ == "__main__":
    sys.exit(main())
