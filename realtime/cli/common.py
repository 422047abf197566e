"""Options and set-up shared by the commands: config, bus choice, the built-in emulator."""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import shlex
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

from hman_driver.config import (
    ConfigError,
    HManConfig,
    default_config_path,
    default_objects_path,
    load_config,
    load_objects,
    resolve,
)
from hman_driver.config.bounds import check_bus_budget

log = logging.getLogger("hman")


class UsageError(Exception):
    """An option the user gave cannot work; ``str()`` is one line naming the option."""


class Parser(argparse.ArgumentParser):
    """argparse with a one-line error (the option and what it expects), not the usage block."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


# ------------------------------------------------------------------ option types (argparse type=)
def _number(kind: Callable[[str], float], text: str, what: str) -> float:
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    return value


def positive_int(text: str) -> int:
    """A count of at least 1 (``--cycles``, ``--seeds``, ``--trials``, ``--jobs``)."""
    value = int(_number(int, text, "a positive integer"))
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def non_negative_int(text: str) -> int:
    """An index or seed: 0, 1, 2 … (numpy refuses negative seeds)."""
    value = int(_number(int, text, "an integer >= 0"))
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return value


def positive_seconds(text: str) -> float:
    """A duration: finite and above zero (``nan`` or ``inf`` would never end a trial)."""
    value = _number(float, text, "a positive number of seconds")
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive, finite number of seconds, got {text!r}")
    return value


# ------------------------------------------------------------------ paths the command will write
def _name_too_long(path: Path) -> str | None:
    """Why a component of ``path`` is too long a file name (ENAMETOOLONG at open), or None."""
    try:
        limit = os.pathconf(path.anchor or ".", "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255  # NAME_MAX of Linux file systems
    for part in path.parts:
        if len(os.fsencode(part)) > limit:
            return f"the name {part[:20]}… is {len(os.fsencode(part))} bytes, the file system allows {limit}"
    return None


def _writable_dir(path: Path) -> str | None:
    """Why ``path`` cannot be (made into) a writable directory, or None."""
    probe = path
    while not probe.exists():  # the nearest existing ancestor must let us create the rest
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        return f"{probe} is not a directory"
    try:  # create and remove a file: permission bits alone say nothing for root, /proc or a read-only mount
        fd, name = tempfile.mkstemp(dir=probe, prefix=".hman-write-test-")
    except OSError as exc:
        return f"cannot create a file in {probe}: {exc.strerror or exc}"
    os.close(fd)
    os.unlink(name)
    return None


def check_output_file(path: str | Path, option: str) -> Path:
    """``path`` can be written (without creating it), else :class:`UsageError` naming ``option``."""
    p = Path(path)
    why = _name_too_long(p)
    if why is None and p.is_dir():
        why = "it is a directory"
    if why is None and p.exists() and not os.access(p, os.W_OK):
        why = "it is not writable"
    if why is None:
        why = _writable_dir(p.parent)
    if why is not None:
        raise UsageError(f"{option} {shlex.quote(str(p))}: cannot write there ({why})")
    return p


def check_output_dir(path: str | Path, option: str) -> Path:
    """``path`` is or can become a writable directory, else :class:`UsageError` naming ``option``."""
    p = Path(path)
    why = _name_too_long(p) or _writable_dir(p)
    if why is not None:
        raise UsageError(f"{option} {shlex.quote(str(p))}: cannot write there ({why})")
    return p


def add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="YAML", help="config file (default: config/hman.yaml)")


def add_overlay_args(p: argparse.ArgumentParser) -> None:
    """``--config-overlay FILE`` (repeatable): YAML merged on top of the config, in order."""
    p.add_argument(
        "--config-overlay",
        action="append",
        default=[],
        metavar="YAML",
        help="config overlay merged on top of --config (repeatable, applied in order), "
        "e.g. config/first-run.yaml",
    )


def add_bus_args(p: argparse.ArgumentParser, emulator_default: bool = True) -> None:
    add_config_args(p)
    what = "; without it the built-in emulator runs in-process" if emulator_default else ""
    p.add_argument("--interface", help=f"python-can interface, e.g. socketcan{what}")
    p.add_argument("--channel", help="CAN channel, e.g. can0 (robot) or vcan0 (tests)")
    p.add_argument("--object", metavar="NAME", help="object of config/objects.yaml under the emulated finger")
    p.add_argument("--seed", type=non_negative_int, help="emulator seed (default: plant.seed of the config)")
    p.add_argument(
        "--trial",
        type=non_negative_int,
        default=0,
        help="trial index (the object's trial-to-trial variation)",
    )


def check_object(name: str | None) -> None:
    """``--object`` names an object of the library in use (else :class:`UsageError` listing them)."""
    if name is None:
        return
    known = list(load_objects().objects)
    if name not in known:
        raise UsageError(f"--object {name!r} is not in {default_objects_path()}; known: {', '.join(known)}")


def check_bus_args(args: argparse.Namespace) -> None:
    """``--interface`` needs its ``--channel`` (the config's is the emulator's name, not a bus)."""
    if getattr(args, "interface", None) and not getattr(args, "channel", None):
        raise UsageError(
            f"--interface {args.interface} needs --channel (e.g. --channel can0 on the robot, vcan0 for tests)"
        )


def check_eds_files(cfg: HManConfig, path: str | None) -> None:
    """Every drive's EDS (``drives.eds_file`` or its node's own) exists beside the config."""
    for i, node in enumerate(cfg.drives.nodes):
        name = cfg.drives.eds_file_for(node)
        eds = resolve(path, name)
        if not eds.is_file():
            key = f"drives.nodes[{i}].eds_file" if node.eds_file is not None else "drives.eds_file"
            shown = path if path is not None else default_config_path()
            raise ConfigError(
                shown, key, name, f"an existing EDS file ({eds} not found; relative to the config)"
            )


def is_real_bus(args: argparse.Namespace) -> bool:
    """A physical CAN bus (not the built-in emulator, python-can's virtual bus or a vcan)."""
    interface = getattr(args, "interface", None)
    channel = getattr(args, "channel", None) or ""
    return bool(interface) and interface != "virtual" and not channel.startswith("vcan")


def load(args: argparse.Namespace, overrides: dict[str, Any] | None = None) -> HManConfig:
    """The config of ``--config`` with ``overrides``, and the options that pick the bus and the
    object checked against it: everything a command needs is refused here, before anything runs."""
    check_bus_args(args)
    path = getattr(args, "config", None)
    overlays = getattr(args, "config_overlay", None) or ()
    for f in overlays:
        if not Path(f).is_file():
            raise UsageError(f"--config-overlay {shlex.quote(f)}: no such file")
    cfg = load_config(path, overrides, overlays)
    check_bus_budget(cfg, path)
    check_eds_files(cfg, path)
    if getattr(args, "interface", None) is None:  # the object is the built-in emulator's
        check_object(getattr(args, "object", None))
    return cfg


@dataclass
class Target:
    """What the master talks to: the robot/an external emulator, or the built-in emulator."""

    cfg: HManConfig
    interface: str | None
    channel: str | None
    emulator: Any | None = None  # sim_backend.Emulator when built in
    bus: Any | None = None  # the built-in emulator's inline bus

    @property
    def description(self) -> str:
        if self.emulator is not None:
            obj = getattr(self.emulator, "object_name", None) or "free space"
            return f"built-in emulator ({obj})"
        return f"{self.interface} {self.channel}"

    @contextlib.contextmanager
    def robot(self, config_path: str | None = None, dry_run: bool = False) -> Iterator[Any]:
        """The :class:`hman_driver.robot.HMan` for this target (``dry_run``: a
        :class:`hman_driver.dryrun.DryRunHMan`, never enabled), shut down on the way out
        (whatever ended the block); ``-v`` logs that it was, and the drives' states."""
        from hman_driver.dryrun import DryRunHMan
        from hman_driver.robot import HMan

        cls = DryRunHMan if dry_run else HMan
        if self.bus is not None:
            robot = cls(self.cfg, bus=self.bus, config_path=config_path)
        else:
            robot = cls(self.cfg, interface=self.interface, channel=self.channel, config_path=config_path)
        try:
            yield robot
        finally:
            robot.shutdown()
            log.info(
                "drives shut down (zero torque, quick stop, disable voltage, NMT pre-operational) on %s",
                self.description,
            )


@contextlib.contextmanager
def target(
    args: argparse.Namespace, cfg: HManConfig, bilateral: bool = False, emulator_cfg: HManConfig | None = None
) -> Iterator[Target]:
    """Yield the bus target. Without ``--interface`` the built-in emulator answers inline, in the
    loop's own thread (sim_backend.inline): no thread hand-off, so real-time pacing holds.
    ``emulator_cfg``: the emulated robot as it really is, when it differs from ``cfg`` (what the
    master believes; ``hman calibrate --sim-overlay``)."""
    if args.interface:
        check_bus_args(args)
        yield Target(cfg, args.interface, args.channel)
        return
    from hman_driver.transport import exact_filters, master_receive_ids
    from sim_backend import inline_emulator  # lazily: the robot path never loads the emulator

    try:
        bus, emu = inline_emulator(
            emulator_cfg or cfg,
            getattr(args, "object", None),
            seed=getattr(args, "seed", None),
            trial=getattr(args, "trial", 0),
            config_path=getattr(args, "config", None),
            bilateral=bilateral,
        )
    except ValueError as exc:  # the emulated drives refuse what the config gave them (e.g. an EDS)
        raise UsageError(f"the built-in emulator cannot start with this config: {exc}") from None
    bus.set_filters(exact_filters(master_receive_ids(cfg)))
    emu.object_name = getattr(args, "object", None)
    try:
        yield Target(cfg, "inline", "built-in", emu, bus)
    finally:
        bus.shutdown()
