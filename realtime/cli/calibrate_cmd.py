"""``hman calibrate NAME``: measure one calibration on the robot (or the emulator) and merge what
it found into a config overlay the user reviews (``realtime/calibrate*.py``, docs/deploy.md)."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hman_driver.config import HManConfig, load_config
from hman_driver.config.loader import to_plain

from ..calibrate import CalibrationError
from ..calibrate_overlay import (
    OverlayError,
    Setting,
    describe,
    merge_settings,
    read_existing,
    render,
    value_at,
)
from .common import UsageError, add_bus_args, add_overlay_args, check_output_file, is_real_bus, load, target


@dataclass(frozen=True)
class Calibration:
    help: str
    moves: str  # what the robot will do, for the confirmation ("" if it holds zero torque)
    run: Callable[[Any, HManConfig, str, argparse.Namespace], Any]  # (robot set up, cfg, pace, args)
    report: Callable[[Any, HManConfig], tuple[list[Setting], list[str], str]]  # settings, lines, head
    bias_at_setup: bool = True


# ------------------------------------------------------------------ sensor-sign
def _sensor_sign_run(robot: Any, cfg: HManConfig, pace: str, args: argparse.Namespace) -> Any:
    from ..calibrate import probe_sensor_sign

    return probe_sensor_sign(robot, cfg, pace)  # type: ignore[arg-type]


def _sensor_sign_report(found: Any, cfg: HManConfig) -> tuple[list[Setting], list[str], str]:
    was = cfg.force_sensor.normal_axis
    verdict = f"wrong sign: {was} → {found.normal_axis}" if found.flipped else f"{was} confirmed"
    line = f"{verdict} (f⊥ = {found.force_n:+.3f} N after {found.travel_m * 1e3:.2f} mm along +⊥)"
    return [Setting("force_sensor.normal_axis", found.normal_axis, was)], [line], line


# ------------------------------------------------------------------ encoder-zero
def _encoder_run(robot: Any, cfg: HManConfig, pace: str, args: argparse.Namespace) -> Any:
    from ..calibrate_encoder import measure_encoder_zero

    return measure_encoder_zero(robot, cfg, pace)  # type: ignore[arg-type]


def _encoder_report(found: Any, cfg: HManConfig) -> tuple[list[Setting], list[str], str]:
    settings, lines = [], []
    for d, node in enumerate(cfg.drives.nodes):
        settings.append(Setting(f"drives.nodes[{d}].encoder_home_rad", found.home_rad[d], found.configured_rad[d]))
        lines.append(
            f"{node.name} (node {node.node_id}): position actual at home {found.home_increments[d]} increments "
            f"= {found.home_rad[d]:.6f} rad"
        )
    xn, xt = found.home_reads_m
    zero = "a saved zero" if found.configured_rad[0] is not None else "the zero taken at set-up"
    lines.append(f"with {zero} the home pose read x⊥ = {xn * 1e3:+.3f} mm, x∥ = {xt * 1e3:+.3f} mm")
    head = "home at " + ", ".join(f"{i} increments" for i in found.home_increments)
    return settings, lines, head


# ------------------------------------------------------------------ axes
def _terminal_operator(direction: tuple[str, int]) -> tuple[str, int]:
    from ..calibrate_axes import NORMAL, TANGENTIAL

    meant = "toward the object (+⊥)" if direction[0] == NORMAL else "sideways, the way sliding should go (+∥)"
    choices = {"t": (NORMAL, 1), "a": (NORMAL, -1), "s": (TANGENTIAL, 1), "o": (TANGENTIAL, -1)}
    prompt = (
        f"The finger should have moved {meant}. Where did it go? t = toward the object, a = away from it, "
        "s = sideways, the way sliding should go, o = sideways, the other way, q = stop: "
    )
    while True:
        answer = input(prompt).strip().lower()
        if answer == "q":
            raise CalibrationError("stopped by the operator; nothing saved")
        if answer in choices:
            return choices[answer]


def _axes_run(robot: Any, cfg: HManConfig, pace: str, args: argparse.Namespace) -> Any:
    from ..calibrate_axes import calibrate_axes

    return calibrate_axes(robot, cfg, None if args.yes else args.operator, pace)  # type: ignore[arg-type]


def _axes_report(found: Any, cfg: HManConfig) -> tuple[list[Setting], list[str], str]:
    from ..calibrate_axes import SYMBOL

    settings, lines = [], []
    for p in found.pulses:
        lines.append(
            f"push along +{SYMBOL[p.axis]} ({p.force_n:.2f} N): motors moved {p.moved_increments[0]:+d}, "
            f"{p.moved_increments[1]:+d} increments under torques of sign {p.torque_sign[0]:+d}, {p.torque_sign[1]:+d}"
        )
    for d, node in enumerate(cfg.drives.nodes):
        ok = found.torque_sign[d] == node.torque_sign
        lines.append(
            f"{node.name} (node {node.node_id}): "
            + ("torque and encoder agree" if ok else "turns against its torque: reversed polarity")
        )
        settings.append(Setting(f"drives.nodes[{d}].torque_sign", found.torque_sign[d], node.torque_sign))
    kin = cfg.kinematics
    if found.answers is None:
        lines.append(
            "world direction NOT checked (--yes): the kinematics' axes are kept as configured; only a person "
            "watching the finger can tell whether +⊥ goes toward the object"
        )
        head = "torque signs " + ", ".join(f"{s:+d}" for s in found.torque_sign) + "; world direction not checked (--yes)"
        return settings, lines, head
    seen = ", ".join(f"+{SYMBOL[c]} went {'+' if s > 0 else '-'}{SYMBOL[a]}" for c, (a, s) in zip(("normal", "tangential"), found.answers, strict=True))
    lines.append(f"operator: {seen}")
    settings.append(Setting("kinematics.normal_axis", found.normal_axis, kin.normal_axis))
    settings.append(Setting("kinematics.tangential_axis", found.tangential_axis, kin.tangential_axis))
    if (found.normal_axis, found.tangential_axis) != (kin.normal_axis, kin.tangential_axis):
        lines.append(
            "the kinematics' axes are corrected; a motor mounted the other way round (motor_sign) shows the same "
            "way and is corrected by the same axes"
        )
    head = (
        "torque signs " + ", ".join(f"{s:+d}" for s in found.torque_sign)
        + f"; operator confirmed axes ⊥ {found.normal_axis}, ∥ {found.tangential_axis}"
    )
    return settings, lines, head


# ------------------------------------------------------------------ sensor-bias, sensor-rotation
def _bias_run(robot: Any, cfg: HManConfig, pace: str, args: argparse.Namespace) -> Any:
    from ..calibrate_sensor import measure_sensor_bias

    return measure_sensor_bias(robot, cfg, pace, args.samples or 500)  # type: ignore[arg-type]


def _bias_report(found: Any, cfg: HManConfig) -> tuple[list[Setting], list[str], str]:
    fs = cfg.force_sensor
    bias = [float(f"{v:.6g}") for v in found.bias]
    lines = [
        f"bias over {found.samples} samples at rest (moved {found.travel_m * 1e3:.3f} mm): "
        f"F = ({bias[0]:+.4f}, {bias[1]:+.4f}, {bias[2]:+.4f}) N, T = ({bias[3]:+.5f}, {bias[4]:+.5f}, {bias[5]:+.5f}) N·m "
        f"in the sensor's axes; spread (std) F {max(found.std[:3]):.4f} N, T {max(found.std[3:]):.5f} N·m",
    ]
    if fs.bias == "saved":
        drift = [b - s for b, s in zip(bias, fs.saved_bias, strict=True)]
        lines.append(f"drift since the saved bias: F = ({drift[0]:+.4f}, {drift[1]:+.4f}, {drift[2]:+.4f}) N")
    settings = [Setting("force_sensor.bias", "saved", fs.bias), Setting("force_sensor.saved_bias", bias, list(fs.saved_bias))]
    head = f"bias F = ({bias[0]:+.4f}, {bias[1]:+.4f}, {bias[2]:+.4f}) N over {found.samples} samples"
    return settings, lines, head


def _rotation_run(robot: Any, cfg: HManConfig, pace: str, args: argparse.Namespace) -> Any:
    from ..calibrate_sensor import measure_sensor_rotation

    return measure_sensor_rotation(robot, cfg, pace, args.samples or 300)  # type: ignore[arg-type]


def _rotation_report(found: Any, cfg: HManConfig) -> tuple[list[Setting], list[str], str]:
    rot = cfg.force_sensor.rotation
    g, b = float(f"{found.about_vertical_rad:.6g}"), float(f"{found.about_tangential_rad:.6g}")
    d = found.direction
    lines = [
        f"push of {found.force_n:.3f} N over {found.samples} samples after {found.travel_m * 1e3:.2f} mm: "
        f"direction ({d[0]:+.4f}, {d[1]:+.4f}, {d[2]:+.4f}) in the sensor's axes",
        f"about the vertical: {math.degrees(g):+.3f}°, about ∥: {math.degrees(b):+.3f}° "
        f"(± {math.degrees(found.std_rad):.3f}° each, 1 σ from the noise)",
        f"about ⊥: not measurable by a push along ⊥; kept at {math.degrees(rot.about_normal_rad):+.3f}°",
    ]
    settings = [
        Setting("force_sensor.rotation.about_vertical_rad", g, rot.about_vertical_rad),
        Setting("force_sensor.rotation.about_tangential_rad", b, rot.about_tangential_rad),
    ]
    head = f"about the vertical {math.degrees(g):+.3f}°, about ∥ {math.degrees(b):+.3f}° (about ⊥ not measured)"
    return settings, lines, head


CALIBRATIONS: dict[str, Calibration] = {
    "sensor-sign": Calibration(
        "move slowly along +⊥ until the sensor reads the surface search's threshold; the normal axis sign "
        "that makes pressing read f⊥ > 0",
        "move along +⊥ at the surface search's speed until it touches: the object in front of it?",
        _sensor_sign_run,
        _sensor_sign_report,
    ),
    "encoder-zero": Calibration(
        "at the home pose (finger held still there, zero torque), each drive's position actual: "
        "drives.nodes[].encoder_home_rad",
        "",
        _encoder_run,
        _encoder_report,
    ),
    "axes": Calibration(
        "short force-limited pushes along +⊥ and +∥: each motor's torque polarity (torque_sign), then "
        "5 mm moves you confirm: the kinematics' axes",
        "push open-loop (at most 5 N) and move 5 mm along +⊥ and +∥ and back: the way clear?",
        _axes_run,
        _axes_report,
    ),
    "sensor-bias": Calibration(
        "at rest off the object, zero torque: the gauges' mean as force_sensor.saved_bias (bias: saved)",
        "",
        _bias_run,
        _bias_report,
        bias_at_setup=False,
    ),
    "sensor-rotation": Calibration(
        "press into the object with twice the surface probe's force: the force's direction gives "
        "force_sensor.rotation about the vertical and about ∥",
        "move along +⊥ until it touches and press with twice the probe force: a flat object square in front of it?",
        _rotation_run,
        _rotation_report,
    ),
}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate",
        help="calibration into a config overlay you review (" + ", ".join(CALIBRATIONS) + ")",
        description="Measure one calibration and merge what it found into --out (a config overlay: review "
        "it, then load it with --config-overlay). Other keys in --out are kept. "
        + " ".join(f"{name}: {c.help}." for name, c in CALIBRATIONS.items()),
    )
    p.add_argument("what", choices=list(CALIBRATIONS))
    add_bus_args(p)
    add_overlay_args(p)
    p.add_argument("--out", required=True, metavar="YAML", help="overlay to write or merge into")
    p.add_argument("--force", action="store_true", help="merge into --out even if hman calibrate did not write it")
    p.add_argument("--preview", action="store_true", help="measure and print the overlay, write nothing")
    p.add_argument(
        "--pace", choices=["realtime", "flat-out"], default="realtime", help="flat-out only with the emulator"
    )
    p.add_argument("--yes", action="store_true", help="do not ask before moving; axes: do not ask where it went (scripts)")
    p.add_argument("--samples", type=_samples, help="sensor-bias (500), sensor-rotation (300): samples averaged")
    p.add_argument(
        "--sim-overlay",
        metavar="YAML",
        help="built-in emulator only: the emulated robot differs from the config by this overlay (e.g. "
        "plant.encoder_offset_rad, drives.nodes[].torque_sign, force_sensor.rotation): a wrong value to recover",
    )
    p.set_defaults(func=run, operator=_terminal_operator)


def _samples(text: str) -> int:
    from .common import positive_int

    return positive_int(text)


def confirm(question: str, yes: bool) -> bool:
    """``yes``, or the operator's ``y`` on a terminal; a non-terminal without ``--yes`` is refused."""
    if yes:
        return True
    if not sys.stdin.isatty():
        raise UsageError("the robot will move: confirm on a terminal, or give --yes")
    return input(f"{question} [y/N] ").strip().lower() == "y"


def _emulator_config(args: argparse.Namespace) -> HManConfig | None:
    if not args.sim_overlay:
        return None
    if args.interface:
        raise UsageError("--sim-overlay is for the built-in emulator (no --interface)")
    if not Path(args.sim_overlay).is_file():
        raise UsageError(f"--sim-overlay {args.sim_overlay}: no such file")
    return load_config(args.config, None, [*args.config_overlay, args.sim_overlay])


def run(args: argparse.Namespace) -> int:
    name = f"hman calibrate {args.what}"
    if args.pace == "flat-out" and is_real_bus(args):
        raise UsageError("--pace flat-out is for the emulator")
    out = check_output_file(args.out, "--out")
    try:
        head, existing = read_existing(out, args.force)
    except OverlayError as exc:
        raise UsageError(f"--out {exc}") from None
    cfg = load(args)
    emulator_cfg = _emulator_config(args)
    spec = CALIBRATIONS[args.what]
    if spec.moves and not confirm(f"the finger will {spec.moves}", args.yes):
        print(f"{name}: not confirmed; nothing moved")
        return 1
    from hman_driver.netft import SensorSetupError

    with target(args, cfg, emulator_cfg=emulator_cfg) as tgt, tgt.robot(args.config) as robot:
        try:
            robot.setup(bias=spec.bias_at_setup)
            found = spec.run(robot, cfg, args.pace, args)
        except (CalibrationError, SensorSetupError) as exc:
            print(f"{name}: {exc}", file=sys.stderr)
            return 1
    settings, lines, summary = spec.report(found, cfg)
    data = merge_settings(existing, settings, cfg)
    text = render(head, args.what, f"{summary} (via {tgt.description})", data)
    for line in lines:
        print(f"{name}: {line}")
    print(f"{name}: {'would change' if args.preview else 'changed'} in {out}:")
    print("\n".join(describe(settings)))
    kept = _other_keys(existing, settings, cfg)
    if kept:
        print(f"{name}: kept from {out}: {', '.join(kept)}")
    if not args.preview:
        Path(out).write_text(text, encoding="utf-8")
        print(f"{name}: wrote {out}:")
    else:
        print(f"{name}: --preview: {out} not written; it would read:")
    print(text, end="")
    return 0


def _other_keys(existing: dict[str, Any], settings: list[Setting], cfg: HManConfig) -> list[str]:
    """The leaf keys of ``existing`` that this calibration does not set, less a list item's keys
    that only repeat the config in use (``drives.nodes`` is written whole: name, node_id …)."""
    mine = {s.key for s in settings}
    plain = to_plain(cfg)
    out: list[str] = []

    def scaffolding(path: str, value: Any) -> bool:
        try:
            return "[" in path and value_at(plain, path) == value
        except (KeyError, IndexError, TypeError):
            return False

    def walk(node: Any, path: str) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                walk(v, f"{path}.{k}" if path else str(k))
        elif isinstance(node, list) and node and all(isinstance(i, dict) for i in node):
            for i, item in enumerate(node):
                walk(item, f"{path}[{i}]")
        elif path not in mine and not scaffolding(path, node):
            out.append(path)

    walk(existing, "")
    return out
