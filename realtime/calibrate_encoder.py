"""``hman calibrate encoder-zero``: the drives' position actual at the home pose.

Without a saved zero, every set-up declares the pose it starts in the home pose
(``HMan.zero_encoders``): right only if the finger was put there first. With
``drives.nodes[].encoder_home_rad`` (both drives) the set-up takes those readings as home instead,
so the kinematics give x⊥ = x∥ = 0 at the home pose wherever the robot starts, as long as the
encoders keep their count (absolute encoders, or incremental ones not re-powered or re-homed
since: an incremental encoder counts from wherever it powered up, so after a power cycle the
saved zero is stale and the calibration must be run again).

The finger must be held still at the home pose (by the operator, or the drives' own homing)
while the drives read at zero torque; a reading that changes by more than
:data:`STILL_INCREMENTS` is refused.
"""

from __future__ import annotations

from dataclasses import dataclass

from hman_driver.codecs.scaling import increments_to_rad, rad_to_increments
from hman_driver.config import HManConfig
from hman_driver.robot import HMan

from .calibrate import CalibrationError, Cycles
from .clock import Pace

#: readings of one drive over the window may differ by this many increments (a held finger
#: jitters by a count or two; more is a finger that moves)
STILL_INCREMENTS = 2
#: short: at zero torque nothing holds the carriage but the operator (or friction); on the
#: emulator motor noise alone drifts it by well under an increment in 20 cycles, ~6 in 100
WINDOW_CYCLES = 20


@dataclass(frozen=True)
class EncoderZero:
    home_rad: tuple[float, float]  # position actual at home, rad of each motor (drive direction)
    home_increments: tuple[int, int]
    configured_rad: tuple[float | None, float | None]  # drives.nodes[].encoder_home_rad before
    home_reads_m: tuple[float, float]  # (x⊥, x∥) the home pose read with the configuration before


def measure_encoder_zero(robot: HMan, cfg: HManConfig, pace: Pace = "realtime") -> EncoderZero:
    """Read both encoders over :data:`WINDOW_CYCLES` zero-torque cycles (``robot`` set up)."""
    cycles = Cycles(robot, cfg, pace)
    inc = cfg.drives.encoder_increments_per_rev
    zero = robot.encoder_zero_rad
    counts: list[tuple[int, int]] = []
    last = None
    for _ in range(WINDOW_CYCLES):
        st = cycles.idle(1)
        if st.drives_fresh:
            # back to the drive's own count (RobotState.q is zeroed at home): exact, the float
            # error of the sum is far below half an increment
            counts.append((rad_to_increments(st.q[0] + zero[0], inc), rad_to_increments(st.q[1] + zero[1], inc)))
            last = st
    if last is None or len(counts) < WINDOW_CYCLES // 2:  # a few late TPDOs are fine
        raise CalibrationError(f"only {len(counts)} of {WINDOW_CYCLES} cycles brought both drives' positions")
    home = []
    for d, node in enumerate(cfg.drives.nodes):
        seen = [c[d] for c in counts]
        if max(seen) - min(seen) > STILL_INCREMENTS:
            raise CalibrationError(
                f"drive {node.name} (node {node.node_id}) moved {max(seen) - min(seen)} increments in "
                f"{WINDOW_CYCLES} cycles (at most {STILL_INCREMENTS}): hold the finger still at the home pose"
            )
        home.append(round(sum(seen) / len(seen)))
    return EncoderZero(
        (increments_to_rad(home[0], inc), increments_to_rad(home[1], inc)),
        (home[0], home[1]),
        tuple(n.encoder_home_rad for n in cfg.drives.nodes),  # type: ignore[arg-type]
        (last.x_normal, last.x_tangential),
    )
