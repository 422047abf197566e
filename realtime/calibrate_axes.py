"""``hman calibrate axes``: each motor's torque polarity, and the finger's world directions.

Two things can be wrong, and only the first shows in the encoders:

(a) **Torque against encoder** (``drives.nodes[].torque_sign``): a motor wired with reversed
    polarity turns against the torque the drive applies, as its own encoder shows. A short
    open-loop force pulse along +⊥, then +∥ (a ramp until the finger moves at the surface search's
    speed or :data:`PULSE_TRAVEL_M`, then the opposite force until it stops: braking needs no
    sign to be right) and, per motor, the sign of its encoder's motion against the sign of its
    torque. No person needed. The H-bot's motor-space mobility is diagonally dominant, so with
    equal torque magnitudes (every axis move) each motor follows its own torque.
(b) **World direction** (``kinematics.normal_axis`` / ``tangential_axis``): a motor mounted the
    other way round flips its torque *and* its encoder (``motor_sign``), and an axis assigned
    wrongly flips or swaps x and y: the loop stays consistent, the finger just goes elsewhere than
    commanded, and the encoders report exactly what was commanded. Only a person watching can
    tell. The finger moves :data:`MOVE_M` along +⊥, then +∥ (closed loop, force-limited to
    :data:`MOVE_FORCE_N`, at the surface search's speed, back after each), and the operator says
    where it went. The answers give the map from commanded to real finger directions (a signed
    permutation), and the kinematics' axes that undo it; a wrong ``motor_sign`` is undone that way
    too (on an H-bot a reversed motor 2 *is* a swap of x and y, a reversed motor 1 a swap with both
    signs flipped, both reversed a flip of both axes: the encoders cannot tell which it was).

``--yes`` answers (b) "as commanded": a scripted run checks (a) only and cannot check the world
direction.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

from hman_driver.codecs.scaling import rad_to_increments
from hman_driver.config import HManConfig
from hman_driver.kinematics import HManKinematics
from hman_driver.robot import Command, HMan, RobotState

from .calibrate import CalibrationError, Cycles
from .clock import Pace
from .controller import saturate

PULSE_RAMP_N_PER_S = 20.0  # the open-loop force grows this fast until the finger moves
PULSE_MAX_FORCE_N = 5.0  # ... up to this (then: the robot does not move, an error)
PULSE_TRAVEL_M = 5e-4  # the push ends when the finger moved half of this (braking takes the rest)
MIN_INCREMENTS = 10  # a motor that moved less is no evidence of its polarity
MOVE_M = 0.005  # the confirmation moves: far enough to see
MOVE_FORCE_N = 5.0
HOLD_S = 0.2

NORMAL, TANGENTIAL = "normal", "tangential"
SYMBOL = {NORMAL: "⊥", TANGENTIAL: "∥"}
#: a finger direction: (axis, sign), e.g. (NORMAL, 1) = +⊥ (toward the object)
Direction = tuple[str, int]
#: the operator: (the direction commanded) → where the finger really went
Operator = Callable[[Direction], Direction]


@dataclass(frozen=True)
class Pulse:
    axis: str  # NORMAL or TANGENTIAL: the force along +axis
    moved_increments: tuple[int, int]  # each motor's encoder, model direction (motor_sign applied)
    torque_sign: tuple[int, int]  # sign of each motor's model torque during the push
    force_n: float  # open-loop force when the finger reached the pulse speed or travel


@dataclass(frozen=True)
class AxesFound:
    pulses: tuple[Pulse, Pulse]
    torque_sign: tuple[int, int]  # what drives.nodes[].torque_sign should be
    answers: tuple[Direction, Direction] | None  # where +⊥ and +∥ went (None: --yes, not asked)
    normal_axis: str  # what kinematics.normal_axis / tangential_axis should be
    tangential_axis: str


def _axis_command(axis: str, force: float) -> Command:
    return Command(force, 0.0) if axis == NORMAL else Command(0.0, force)


def _increments(q: tuple[float, float], kin: HManKinematics, inc: int) -> tuple[int, int]:
    """Motor angles as increments in the model's direction (motor_sign applied)."""
    return rad_to_increments(kin.signs[0] * q[0], inc), rad_to_increments(kin.signs[1] * q[1], inc)


def pulse(cycles: Cycles, axis: str) -> Pulse:
    """The open-loop push along +``axis`` and its braking (module docstring, (a))."""
    robot, cfg = cycles.robot, cycles.cfg
    kin, period = robot.kin, cfg.period_s
    speed = cfg.actions.surface_search.speed_m_per_s
    st0 = cycles.idle(3)
    force, k = 0.0, 0
    while True:
        st = cycles.read()
        moved = math.hypot(st.x_normal - st0.x_normal, st.x_tangential - st0.x_tangential)
        if moved >= PULSE_TRAVEL_M / 2 or math.hypot(st.v_normal, st.v_tangential) >= speed:
            break
        if force >= PULSE_MAX_FORCE_N:
            cycles.write(Command())
            raise CalibrationError(
                f"the finger did not move under {PULSE_MAX_FORCE_N} N along +{SYMBOL[axis]}: "
                "are the drives powered and the carriage free?"
            )
        k += 1
        force = min(PULSE_RAMP_N_PER_S * k * period, PULSE_MAX_FORCE_N)
        cycles.write(_axis_command(axis, force))
    t_model = kin.forces_to_torques(*((force, 0.0) if axis == NORMAL else (0.0, force)))
    sign = tuple(1 if t * s > 0 else -1 for t, s in zip(t_model, kin.torque_signs, strict=True))
    v_end = (st.v_normal, st.v_tangential)
    for _ in range(2 * k + 10):  # braking: the opposite force until the motion reverses
        st = cycles.read()
        if st.v_normal * v_end[0] + st.v_tangential * v_end[1] <= 0.0:
            break
        cycles.write(_axis_command(axis, -force))
    end = cycles.idle(5)
    inc = cfg.drives.encoder_increments_per_rev
    a, b = _increments(st0.q, kin, inc), _increments(end.q, kin, inc)
    return Pulse(axis, (b[0] - a[0], b[1] - a[1]), sign, force)  # type: ignore[arg-type]


def torque_signs_from(pulses: tuple[Pulse, Pulse], cfg: HManConfig) -> tuple[int, int]:
    """Per motor: the configured torque_sign if its encoder followed its torque, else flipped."""
    out = []
    for d, node in enumerate(cfg.drives.nodes):
        verdicts = {
            (p.moved_increments[d] > 0) == (p.torque_sign[d] > 0)
            for p in pulses
            if abs(p.moved_increments[d]) >= MIN_INCREMENTS
        }
        if not verdicts:
            moved = ", ".join(str(p.moved_increments[d]) for p in pulses)
            raise CalibrationError(
                f"drive {node.name} (node {node.node_id}) moved {moved} increments in the two pushes "
                f"(at least {MIN_INCREMENTS} needed to judge its polarity)"
            )
        if len(verdicts) > 1:
            raise CalibrationError(
                f"drive {node.name} (node {node.node_id}): its encoder followed its torque in one push and "
                "not in the other; is something blocking the carriage?"
            )
        ok = verdicts.pop()
        out.append(node.torque_sign if ok else -node.torque_sign)
    return out[0], out[1]


def move(cycles: Cycles, axis: str, distance: float) -> RobotState:
    """Closed loop from where the finger is to ``distance`` along ``axis`` at the surface
    search's speed, force-limited; stops with an error if the sensor feels a contact."""
    cfg = cycles.cfg
    speed = cfg.actions.surface_search.speed_m_per_s
    threshold = cfg.actions.surface_search.force_threshold_n
    i = 0 if axis == NORMAL else 1
    kp, kd = cfg.controller.kp_n_per_m[i], cfg.controller.kd_ns_per_m[i]
    kp_o, kd_o = cfg.controller.kp_n_per_m[1 - i], cfg.controller.kd_ns_per_m[1 - i]
    st = cycles.read()
    start = (st.x_normal, st.x_tangential)
    ramp = round(abs(distance) / speed / cfg.period_s)
    direction = 1.0 if distance > 0 else -1.0
    try:
        for k in range(ramp + round(HOLD_S / cfg.period_s)):
            if k:
                st = cycles.read()
            if st.force_fresh and math.hypot(st.force_normal, st.force_tangential) > threshold:
                raise CalibrationError(
                    f"the finger touched something ({math.hypot(st.force_normal, st.force_tangential):.2f} N) "
                    f"during the {distance * 1e3:+.1f} mm move along {SYMBOL[axis]}: clear its way"
                )
            x = (st.x_normal, st.x_tangential)
            v = (st.v_normal, st.v_tangential)
            along = start[i] + direction * min(k, ramp) * speed * cfg.period_s
            v_ref = direction * speed if k < ramp else 0.0
            u_axis = saturate(kp * (along - x[i]) + kd * (v_ref - v[i]), MOVE_FORCE_N)
            u_other = saturate(kp_o * (start[1 - i] - x[1 - i]) - kd_o * v[1 - i], MOVE_FORCE_N)
            cycles.write(Command(u_axis, u_other) if axis == NORMAL else Command(u_other, u_axis))
    finally:
        cycles.write(Command())
    return st


def axes_from(answers: tuple[Direction, Direction], cfg: HManConfig) -> tuple[str, str]:
    """The kinematics' (normal_axis, tangential_axis) that make commanded +⊥ and +∥ go where
    the operator saw +⊥ and +∥: A' = A·M⁻¹, M the commanded → real map the answers give."""
    (ax_n, s_n), (ax_t, s_t) = answers
    if ax_n == ax_t:
        raise CalibrationError(
            f"both moves went along {SYMBOL[ax_n]} (they are perpendicular): the answers "
            "contradict each other; run the calibration again"
        )
    carriage = {NORMAL: cfg.kinematics.normal_axis, TANGENTIAL: cfg.kinematics.tangential_axis}

    def signed(axis: str, sign: int) -> str:
        a = carriage[axis]
        return ("+" if (a[0] == "+") == (sign > 0) else "-") + a[1]

    # M maps commanded NORMAL → (ax_n, s_n), TANGENTIAL → (ax_t, s_t); M⁻¹ e_k is the commanded
    # direction that went along k, with its sign
    inverse = {ax_n: (NORMAL, s_n), ax_t: (TANGENTIAL, s_t)}
    return signed(*inverse[NORMAL]), signed(*inverse[TANGENTIAL])


def calibrate_axes(
    robot: HMan, cfg: HManConfig, operator: Operator | None, pace: Pace = "realtime"
) -> AxesFound:
    """(a), then with the polarity put right (b) (``operator`` None: ``--yes``, not asked)."""
    cycles = Cycles(robot, cfg, pace)
    pulses = (pulse(cycles, NORMAL), pulse(cycles, TANGENTIAL))
    signs = torque_signs_from(pulses, cfg)
    nodes = tuple(replace(n, torque_sign=s) for n, s in zip(cfg.drives.nodes, signs, strict=True))
    fixed = replace(cfg, drives=replace(cfg.drives, nodes=nodes))
    robot.kin = HManKinematics(fixed.kinematics, fixed.drives)  # the moves below with the polarity right
    if operator is None:
        return AxesFound(pulses, signs, None, cfg.kinematics.normal_axis, cfg.kinematics.tangential_axis)
    answers = []
    for axis in (NORMAL, TANGENTIAL):
        move(cycles, axis, MOVE_M)
        robot.zero_torque()  # the loop pauses while the operator looks
        answers.append(operator((axis, 1)))
        cycles.resume()
        move(cycles, axis, -MOVE_M)
    found = (answers[0], answers[1])
    normal, tangential = axes_from(found, cfg)
    return AxesFound(pulses, signs, found, normal, tangential)
