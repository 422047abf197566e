"""``hman calibrate sensor-sign``: check the force sensor's normal-axis sign, save it to an overlay."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from ..calibrate import CalibrationError, probe_sensor_sign
from .common import UsageError, add_bus_args, add_overlay_args, check_output_file, is_real_bus, load, target


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate",
        help="calibration into a config overlay you review (sensor-sign)",
        description="sensor-sign: move the finger slowly along +⊥ until the sensor reads more than the "
        "surface search's threshold, and write the force_sensor.normal_axis that makes pressing read "
        "f⊥ > 0 into --out (a config overlay; load it with --config-overlay after reviewing it).",
    )
    p.add_argument("what", choices=["sensor-sign"])
    add_bus_args(p)
    add_overlay_args(p)
    p.add_argument("--out", required=True, metavar="YAML", help="overlay file to write")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument(
        "--pace", choices=["realtime", "flat-out"], default="realtime", help="flat-out only with the emulator"
    )
    p.add_argument("--yes", action="store_true", help="do not ask before moving (scripts)")
    p.set_defaults(func=run)


def confirm(question: str, yes: bool) -> bool:
    """``yes``, or the operator's ``y`` on a terminal; a non-terminal without ``--yes`` is refused."""
    if yes:
        return True
    if not sys.stdin.isatty():
        raise UsageError("the robot will move: confirm on a terminal, or give --yes")
    return input(f"{question} [y/N] ").strip().lower() == "y"


def run(args: argparse.Namespace) -> int:
    if args.pace == "flat-out" and is_real_bus(args):
        raise UsageError("--pace flat-out is for the emulator")
    out = check_output_file(args.out, "--out")
    if out.exists() and not args.force:
        raise UsageError(f"--out {out} exists: give another path or add --force")
    cfg = load(args)
    s = cfg.actions.surface_search
    if not confirm(
        f"the finger will move along +⊥ at {s.speed_m_per_s} m/s until it touches (> {s.force_threshold_n} N, "
        f"at most {s.max_travel_m} m): the object in front of it?",
        args.yes,
    ):
        print("hman calibrate: not confirmed; nothing moved")
        return 1
    with target(args, cfg) as tgt, tgt.robot(args.config) as robot:
        robot.setup()
        try:
            found = probe_sensor_sign(robot, cfg, args.pace)
        except CalibrationError as exc:
            print(f"hman calibrate: {exc}", file=sys.stderr)
            return 1
    was = cfg.force_sensor.normal_axis
    verdict = f"wrong sign: {was} → {found.normal_axis}" if found.flipped else f"{was} confirmed"
    header = (
        f"# hman calibrate sensor-sign via {tgt.description}: f⊥ = {found.force_n:+.3f} N after "
        f"{found.travel_m * 1e3:.2f} mm along +⊥ with force_sensor.normal_axis {was!r}: {verdict}.\n"
        "# Review, then load with --config-overlay.\n"
    )
    Path(out).write_text(
        header + yaml.safe_dump({"force_sensor": {"normal_axis": found.normal_axis}}), encoding="utf-8"
    )
    print(f"hman calibrate: {verdict} (f⊥ = {found.force_n:+.3f} N after {found.travel_m * 1e3:.2f} mm)")
    print(f"hman calibrate: wrote {out}")
    return 0
