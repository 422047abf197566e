"""What a config value must be beyond its type: per-key bounds and the cross-field rules.

:data:`BOUNDS` is the one table of numeric ranges of ``config/hman.yaml`` (and of a scenario's
``config:`` block), keyed by dotted key path; ``[]`` stands for any list index, so
``estimator.p_theta0[]`` bounds each of the three entries. The loader checks every numeric value
against it while converting (:func:`check_bound`), before any constructor runs, so an error names
the key, not the block. Every float is also checked to be finite, whatever its key.

:func:`check_config` holds the rules that need more than one key (the period against ``spin_s``,
a workspace's order, the PDO mapping's frame size); :func:`check_bus_budget` the one that needs
the whole bus (the CLI asks it before anything runs).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .schema import HManConfig, PdoConfig


@dataclass(frozen=True)
class Bound:
    """``low <= value <= high`` (``open_low``: ``low < value``); ``expected`` says it in words."""

    low: float = -math.inf
    high: float = math.inf
    open_low: bool = False
    expected: str = ""

    def admits(self, value: float) -> bool:
        above = value > self.low if self.open_low else value >= self.low
        return above and value <= self.high


def _of(unit: str) -> str:
    return f" {unit}" if unit.startswith("(") else f" of {unit}"


def positive(unit: str) -> Bound:
    return Bound(0.0, open_low=True, expected=f"a positive number{_of(unit)}")


def non_negative(unit: str) -> Bound:
    return Bound(0.0, expected=f"a number >= 0{_of(unit)}")


def within(low: float, high: float, what: str) -> Bound:
    return Bound(low, high, expected=f"{what} in {low:g}..{high:g}")


_U16 = 0xFFFF  # CiA 301 times in 0x1016, 0x1017, 0x1800:05 are UNSIGNED16

BOUNDS: dict[str, Bound] = {
    "can.bitrate_bit_per_s": positive("bit/s"),
    "drives.rated_torque_nm": positive("N·m"),
    "drives.max_torque_permille": within(1, _U16, "per-mille of the rated torque (0x6072, UNSIGNED16)"),
    "drives.encoder_increments_per_rev": positive("increments"),
    "drives.heartbeat_producer_ms": within(1, _U16, "a heartbeat period in ms (0x1017, UNSIGNED16)"),
    "drives.heartbeat_timeout_s": positive("seconds"),
    "drives.master_heartbeat_ms": within(0, _U16, "ms (0: no master heartbeat)"),
    "drives.master_heartbeat_timeout_ms": within(1, _U16, "ms (0x1016:01 holds 16 bits)"),
    "drives.sdo_timeout_s": positive("seconds"),
    "drives.boot_timeout_s": positive("seconds"),
    "drives.torque_constant_nm_per_a": positive("N·m/A"),
    "drives.nodes[].rated_torque_nm": positive("N·m"),
    "drives.nodes[].torque_constant_nm_per_a": positive("N·m/A"),
    # a CiA 402 position actual (0x6064) is INTEGER32: |increments| < 2^31; at the finest
    # resolution the schema admits that is no more than 2π·2^31 rad, check_config checks it per drive
    "drives.nodes[].encoder_home_rad": within(-2 * math.pi * 2**31, 2 * math.pi * 2**31, "radians of the motor"),
    "drives.state_timeout_s": positive("seconds"),
    "drives.pdos[].inhibit_time_ms": within(0, 6553.5, "ms (0x180x:03, 100 µs steps in 16 bits)"),
    "drives.pdos[].event_timer_ms": within(0, _U16, "ms (0x180x:05, UNSIGNED16)"),
    "force_sensor.base_id": within(0, 0x7F, "a 7-bit base identifier (ids base << 4 | opcode)"),
    "force_sensor.calibration_slot": within(0, 15, "a calibration slot (ATI board: 0..15)"),
    "force_sensor.setup_timeout_s": positive("seconds"),
    "force_sensor.bias_samples": within(1, 100_000, "gauge samples averaged at rest"),
    "force_sensor.response_timeout_s": positive("seconds"),
    "force_sensor.bias_timeout_s": positive("seconds"),
    # a wrench within any ATI transducer's range (the largest, an Omega250, is 16 kN / 1.8 kN·m)
    "force_sensor.saved_bias[]": within(-20_000, 20_000, "N or N·m (a bias in the sensor's axes)"),
    "force_sensor.rotation.about_normal_rad": within(-math.pi, math.pi, "radians"),
    "force_sensor.rotation.about_tangential_rad": within(-math.pi, math.pi, "radians"),
    "force_sensor.rotation.about_vertical_rad": within(-math.pi, math.pi, "radians"),
    "kinematics.pulley_radius_m": positive("metres"),
    "plant.mass_normal_kg": positive("kg"),
    "plant.mass_tangential_kg": positive("kg"),
    "plant.viscous_drag_ns_per_m": non_negative("N·s/m"),
    "plant.motor_noise_std_n": non_negative("N (a standard deviation)"),
    "plant.force_noise_std_n": non_negative("N (a standard deviation)"),
    "plant.torque_noise_std_nm": non_negative("N·m (a standard deviation)"),
    "plant.surface_distance_m": positive("metres"),
    "plant.substeps": within(1, 10_000, "integration steps per period"),
    "plant.seed": Bound(0, expected="a seed >= 0"),
    "plant.stiction_velocity_m_per_s": positive("m/s"),
    "plant.sensor_bias_n[]": within(-1000, 1000, "N (the emulated gauges' offset)"),
    "plant.encoder_offset_rad[]": within(-1e5, 1e5, "radians of the motor"),
    "loop.rate_hz": within(1, 10_000, "Hz"),
    "loop.cycle_timeout_s": positive("seconds"),
    "loop.spin_s": non_negative("seconds"),
    "loop.realtime_priority": within(0, 99, "a SCHED_FIFO priority (0: do not ask)"),
    "loop.cpu": Bound(0, expected="a CPU number >= 0 (null: the last CPU)"),
    "loop.max_bus_load": Bound(0, 1, open_low=True, expected="a fraction of the bus in (0, 1]"),
    "loop.actuation_delay_cycles": within(0, 10, "periods"),
    "controller.kp_n_per_m[]": non_negative("N/m"),
    "controller.kd_ns_per_m[]": non_negative("N·s/m"),
    "controller.saturation_n[]": positive("N"),
    "controller.force_mode_damping_ns_per_m": non_negative("N·s/m"),
    # Diagonal covariances: positive entries make P positive definite; noise variances >= 0.
    "estimator.p_xi0[]": positive("(a variance: the diagonal of a positive-definite P_ξ0)"),
    "estimator.p_theta0[]": positive("(a variance: the diagonal of a positive-definite P_θ0)"),
    "estimator.q_xi[]": non_negative("(a variance)"),
    "estimator.r_xi[]": positive("m² (a measurement variance)"),
    "estimator.q_theta[]": non_negative("(a variance)"),
    "estimator.r_theta": positive("N² (a measurement variance)"),
    "estimator.mu0": non_negative("(a friction coefficient)"),
    "estimator.friction_velocity_eps_m_per_s": positive("m/s"),
    "estimator.contact_force_n": non_negative("N"),
    "estimator.rebase_kappa_std": positive("(a relative standard deviation)"),
    "estimator.friction_sliding_speed_m_per_s": non_negative("m/s (0: friction model whenever in contact)"),
    "estimator.reopen_friction_variance": positive("(a variance of μ)"),
    "actions.surface_search.speed_m_per_s": positive("m/s"),
    "actions.surface_search.force_threshold_n": positive("N"),
    "actions.surface_search.max_travel_m": positive("metres"),
    "actions.surface_search.probe_force_n": positive("N"),
    "actions.surface_search.max_probe_depth_m": positive("metres"),
    "actions.surface_search.probe_hold_s": positive("seconds"),
    "actions.tap.approach_speed_m_per_s": positive("m/s"),
    "actions.tap.start_distance_m": positive("metres"),
    "actions.tap.retract_distance_m": non_negative("metres"),
    "actions.tap.dwell_s": non_negative("seconds"),
    "actions.tap.timeout_s": positive("seconds"),
    "actions.tap.coast_distance_m": non_negative("metres"),
    "actions.indentation.amplitude_m": positive("metres"),
    "actions.indentation.angular_frequency_rad_per_s": positive("rad/s"),
    "actions.indentation.offset_m": non_negative("metres"),
    "actions.indentation.duration_s": positive("seconds"),
    "actions.indentation.max_force_n": positive("N"),
    "actions.indentation.min_force_n": non_negative("N"),
    "actions.indentation.approach_s": non_negative("seconds"),
    "actions.indentation.max_entry_travel_m": positive("metres"),
    "actions.indentation.max_entry_s": positive("seconds"),
    "actions.indentation.force_frequency_kappa_n_per_m": non_negative("N/m (0: the paper's ω)"),
    "actions.indentation.max_force_angular_frequency_rad_per_s": positive("rad/s"),
    "actions.sliding.speed_m_per_s": positive("m/s"),
    "actions.sliding.normal_force_n": positive("N"),
    "actions.sliding.duration_s": positive("seconds"),
    "actions.home.speed_m_per_s": positive("m/s"),
    "actions.home.tolerance_m": positive("metres"),
    "actions.home.settle_s": positive("seconds"),
    "safety.max_normal_force_n": positive("N"),
    "safety.max_speed_m_per_s": positive("m/s"),
    "safety.max_missed_cycles": within(1, 1_000_000, "cycles"),
    "safety.max_tangential_force_n": positive("N"),
    "safety.max_frozen_samples": within(0, 1_000_000, "samples (0: off)"),
    "safety.max_overrun_cycles": within(1, 1_000_000, "cycles"),
    "safety.max_error_frames": within(0, 1_000_000, "frames"),
    "safety.max_torque_error_nm": positive("N·m"),
    "safety.max_torque_error_cycles": within(1, 1_000_000, "cycles"),
    "safety.torque_readback_cycles": within(0, 1_000_000, "cycles (0: off)"),
    "safety.retract_clearance_m": Bound(0.0, 0.1, open_low=True, expected="a distance in metres in (0, 0.1]"),
    "safety.retract_speed_m_per_s": positive("m/s"),
    "safety.retract_max_force_n": positive("N"),
    "safety.retract_timeout_s": Bound(0.0, 10.0, open_low=True, expected="seconds in (0, 10]"),
}

_INDEX = re.compile(r"\[\d+\]")


def bound_for(path: str) -> Bound | None:
    """The bound of the value at dotted ``path`` (list indices match ``[]``), if any."""
    return BOUNDS.get(_INDEX.sub("[]", path))


class BoundError(ValueError):
    """A value outside its bound or a cross-field rule broken: ``key`` names it (dotted path)."""

    def __init__(self, key: str, value: Any, expected: str) -> None:
        self.key, self.value, self.expected = key, value, expected
        super().__init__(f"{key} = {value!r}: expected {expected}")


def check_bound(path: str, value: Any) -> None:
    """Raise :class:`BoundError` if the number at ``path`` is outside its bound (tuples: each item)."""
    if isinstance(value, tuple):
        for i, v in enumerate(value):
            check_bound(f"{path}[{i}]", v)
        return
    if not isinstance(value, int | float) or isinstance(value, bool):
        return
    bound = bound_for(path)
    if bound is not None and not bound.admits(value):
        raise BoundError(path, value, bound.expected)


def _interval(key: str, pair: tuple[float, float], what: str) -> None:
    lo, hi = pair
    if not lo <= 0.0 <= hi or not lo < hi:
        raise BoundError(key, list(pair), f"[low, high] with low < high and the home pose (0) inside: {what}")


def check_config(cfg: HManConfig) -> None:
    """The rules between keys; :class:`BoundError` names the key to change."""
    period = cfg.period_s
    loop = cfg.loop
    if loop.spin_s >= period:
        raise BoundError("loop.spin_s", loop.spin_s, f"less than the period 1/loop.rate_hz = {period:g} s")
    if loop.cycle_timeout_s >= period:
        raise BoundError(
            "loop.cycle_timeout_s",
            loop.cycle_timeout_s,
            f"less than the period 1/loop.rate_hz = {period:g} s",
        )
    _interval("safety.workspace_normal_m", cfg.safety.workspace_normal_m, "allowed x⊥ relative to home")
    _interval(
        "safety.workspace_tangential_m", cfg.safety.workspace_tangential_m, "allowed x∥ relative to home"
    )
    ind = cfg.actions.indentation
    if ind.min_force_n >= ind.max_force_n:
        raise BoundError(
            "actions.indentation.min_force_n", ind.min_force_n, f"below max_force_n = {ind.max_force_n:g} N"
        )
    if ind.max_entry_s <= ind.approach_s:  # every entry takes approach_s at least
        raise BoundError(
            "actions.indentation.max_entry_s", ind.max_entry_s, f"above approach_s = {ind.approach_s:g} s"
        )
    home = cfg.actions.home
    if home.speed_m_per_s >= cfg.safety.max_speed_m_per_s:  # the way home would stop the trial
        raise BoundError(
            "actions.home.speed_m_per_s",
            home.speed_m_per_s,
            f"below safety.max_speed_m_per_s = {cfg.safety.max_speed_m_per_s:g} m/s",
        )
    _check_pdos(cfg)
    _check_encoder_home(cfg)
    _check_reactions(cfg)


def _check_encoder_home(cfg: HManConfig) -> None:
    """Both drives have a saved home or neither (a half-saved zero would mix two home poses), and
    each one fits the drive's INTEGER32 position actual."""
    nodes = cfg.drives.nodes
    homes = [n.encoder_home_rad for n in nodes]
    limit = 2 * math.pi * 2**31 / cfg.drives.encoder_increments_per_rev
    for i, h in enumerate(homes):
        key = f"drives.nodes[{i}].encoder_home_rad"
        if (h is None) != (homes[0] is None):
            raise BoundError(key, h, "a value on every drive or on none (hman calibrate encoder-zero saves both)")
        if h is not None and abs(h) >= limit:
            raise BoundError(key, h, f"|value| below 2^31 increments = {limit:.6g} rad (0x6064 is INTEGER32)")


#: the retract reaches its speed over this (s): a step in the reference would jolt the finger
RETRACT_ACCEL_S = 0.05


def retract_move_s(clearance_m: float, speed_m_per_s: float) -> float:
    """How long the retract's reference takes to go ``clearance_m`` back (its speed reached over
    :data:`RETRACT_ACCEL_S`)."""
    return clearance_m / speed_m_per_s + 0.5 * RETRACT_ACCEL_S


def _check_reactions(cfg: HManConfig) -> None:
    """Each configured reaction one its condition may have; the retract's move within its
    timeout and below the speed limit (a retract that trips the speed check would quick-stop)."""
    from .reactions import CONDITIONS, RETRACT, reaction_problem

    s = cfg.safety
    for condition, reaction in s.reactions.items():
        problem = reaction_problem(condition, reaction)
        if problem:
            raise BoundError(f"safety.reactions.{condition}", reaction, problem)
    given = s.reactions.get("estimator", s.estimator_reaction)
    if given != s.estimator_reaction and s.estimator_reaction != CONDITIONS["estimator"].default:
        raise BoundError(
            "safety.reactions.estimator",
            s.reactions["estimator"],
            f"the same as safety.estimator_reaction = {s.estimator_reaction!r} (the same setting twice)",
        )
    retracts = [c for c in (*s.reactions, "estimator") if s.reaction(c) == RETRACT]
    if not retracts:
        return
    if s.retract_speed_m_per_s >= s.max_speed_m_per_s:
        raise BoundError(
            "safety.retract_speed_m_per_s",
            s.retract_speed_m_per_s,
            f"below safety.max_speed_m_per_s = {s.max_speed_m_per_s:g} (the retract must not trip the speed check)",
        )
    move = retract_move_s(s.retract_clearance_m, s.retract_speed_m_per_s)
    if s.retract_timeout_s <= move:
        raise BoundError(
            "safety.retract_timeout_s",
            s.retract_timeout_s,
            f"more than the retract's move: retract_clearance_m / retract_speed_m_per_s + {RETRACT_ACCEL_S / 2:g} s = {move:.3g} s",
        )


def _check_pdos(cfg: HManConfig) -> None:
    """Each PDO fits a classic CAN frame, maps known objects, and is listed once."""
    from ..codecs.pdo import PdoCodec  # the codec is what sizes the frame: one rule, not two

    seen: dict[tuple[str, int], int] = {}
    for i, pdo in enumerate(cfg.drives.pdos):
        key = f"drives.pdos[{i}]"
        try:
            PdoCodec(pdo.objects)
        except KeyError as exc:
            raise BoundError(f"{key}.objects", [f"0x{o:04X}" for o in pdo.objects], exc.args[0]) from None
        except ValueError as exc:
            raise BoundError(
                f"{key}.objects", [f"0x{o:04X}" for o in pdo.objects], f"at most 8 bytes ({exc})"
            ) from None
        first = seen.setdefault((pdo.direction, pdo.number), i)
        if first != i:
            raise BoundError(
                f"{key}.number",
                pdo.number,
                f"a {pdo.direction} PDO number not already used (drives.pdos[{first}] is {pdo.direction} {pdo.number})",
            )
    problem = controlword_mapping_problem(cfg.drives.pdos)
    if problem:
        raise BoundError("drives.pdos", [f"{p.direction} {p.number}" for p in cfg.drives.pdos], problem)


CONTROLWORD = 0x6040


def controlword_mapping_problem(pdos: Sequence[PdoConfig]) -> str:
    """What is wrong with where the controlword travels ("" if nothing): it must be in an
    event-driven RPDO. In the cyclic phase the master's quick stop and disable voltage go out by
    that RPDO at once; without it they would go by SDO while the notifier that answers SDO is
    stopped (each request timing out), and in a sync RPDO they would wait for a SYNC."""
    if any(p.direction == "rx" and p.transmission == "event" and CONTROLWORD in p.objects for p in pdos):
        return ""
    return (
        "the controlword 0x6040 mapped in an RPDO with transmission: event (the quick stop and "
        "disable voltage of a stop go out by it at once; by SDO or a sync RPDO they would not)"
    )


def check_bus_budget(cfg: HManConfig, file: str | Path | None) -> None:
    """The worst-case load of one cycle within ``loop.max_bus_load`` (else a one-line
    :class:`~hman_driver.config.ConfigError` naming the bit rate; ``hman bench bus`` shows the frames)."""
    from ..busload import cycle_budget
    from .loader import ConfigError

    budget = cycle_budget(cfg)
    if budget.load > cfg.loop.max_bus_load:
        shown = f" --config {file}" if file is not None else ""
        raise ConfigError(
            file,
            "can.bitrate_bit_per_s",
            cfg.can.bitrate_bit_per_s,
            f"a bit rate that carries one cycle at loop.rate_hz = {cfg.loop.rate_hz:g} within loop.max_bus_load = "
            f"{100 * cfg.loop.max_bus_load:.0f} % (needs {100 * budget.load:.0f} %; lower loop.rate_hz or map fewer "
            f"objects; `hman bench bus{shown}` lists the frames)",
        )
