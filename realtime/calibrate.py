"""Calibration: what the commands of ``hman calibrate`` share, and the force sensor's normal-axis
sign (``sensor-sign``).

Every calibration runs :class:`Cycles`: the loop's own pacing, SYNC + read each period and the
trial's :class:`~realtime.supervisor.Supervisor` watching every cycle (force, workspace and speed
limits, heartbeats, EMCY, sensor faults): a stop ends the calibration with one line. Its moves are
slow and force-limited; the drives are left at zero torque and shut down by the caller
(``Target.robot``).

The other calibrations: ``calibrate_encoder`` (encoder zero at the home pose), ``calibrate_axes``
(motor polarity and the finger's world directions), ``calibrate_sensor`` (bias, mounting
rotation); ``calibrate_overlay`` writes what they found into the overlay the user reviews.

``sensor-sign``: the finger moves along +⊥ (as the kinematics say) at
``actions.surface_search.speed_m_per_s`` until the sensor reads more than
``actions.surface_search.force_threshold_n`` along the configured normal axis, of either sign.
Pressing into the object must give ``f⊥ > 0`` (docs/conventions.md): a negative reading means
``force_sensor.normal_axis`` has the wrong sign, and with it the supervisor's force limit would
never trip. The approach is limited by the sensor reading's magnitude, whatever its sign, by
``max_travel_m`` of the surface search, and by the controller's normal saturation.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from hman_driver.config import HManConfig
from hman_driver.robot import Command, HMan, RobotState

from .clock import Pace, Pacer
from .controller import saturate
from .supervisor import SafetyStop, Supervisor

FLIPPED = {"+": "-", "-": "+"}


class CalibrationError(RuntimeError):
    """The calibration could not conclude; ``str()`` is one line saying why."""


class Cycles:
    """The calibrations' loop: one paced cycle per :meth:`read`, checked by the supervisor.

    ``read()`` waits for the period, sends SYNC and the force request, collects the cycle and
    raises :class:`CalibrationError` on any supervisor stop; ``write(cmd)`` sends the command."""

    def __init__(self, robot: HMan, cfg: HManConfig, pace: Pace = "realtime") -> None:
        self.robot, self.cfg = robot, cfg
        self.timeout = cfg.loop.cycle_timeout_s if pace == "realtime" else 0.5
        self.pacer = Pacer(cfg.period_s, pace, cfg.loop.spin_s)
        self.supervisor = Supervisor(cfg.safety, robot.node_ids, robot)
        self.resume()

    def resume(self) -> None:
        """Start (again) after a pause, e.g. a question to the operator at zero torque."""
        self.robot.resume_supervision()
        self.pacer.start()

    def read(self) -> RobotState:
        robot = self.robot
        self.pacer.wait()
        woke = time.perf_counter()
        robot.sync()
        st = robot.read(woke + self.timeout)
        try:
            # silence judged up to this cycle's start, as the trial does: a heartbeat the read
            # took counts even when the process was descheduled after it (a loaded test machine)
            self.supervisor.check(st, robot.lost_drives(woke))
        except SafetyStop as exc:
            robot.write(Command())
            raise CalibrationError(f"safety stop ({exc.condition}): {exc}") from None
        return st

    def write(self, cmd: Command) -> None:
        self.robot.write(cmd)

    def idle(self, cycles: int) -> RobotState:
        """``cycles`` cycles at zero torque; the last state."""
        st = self.read()
        self.write(Command())
        for _ in range(cycles - 1):
            st = self.read()
            self.write(Command())
        return st


@dataclass(frozen=True)
class SensorSign:
    force_n: float  # f⊥ as configured when the threshold was crossed
    travel_m: float
    normal_axis: str  # what force_sensor.normal_axis should be

    @property
    def flipped(self) -> bool:
        return self.force_n < 0


def flip(axis: str) -> str:
    """``+z`` ↔ ``-z``."""
    return FLIPPED[axis[0]] + axis[1:]


def approach(cycles: Cycles, touched: Callable[[RobotState], bool] | None = None) -> tuple[RobotState, float]:
    """Move along +⊥ at the surface search's speed until ``touched(state)`` (default: |f⊥|
    above its threshold, either sign); returns that cycle's state and the travel (m)."""
    cfg = cycles.cfg
    search = cfg.actions.surface_search
    kd, sat = cfg.controller.kd_ns_per_m[0], cfg.controller.saturation_n[0]
    x0: float | None = None
    try:
        while True:
            st = cycles.read()
            if x0 is None:
                x0 = st.x_normal
            travel = st.x_normal - x0
            hit = touched(st) if touched is not None else abs(st.force_normal) > search.force_threshold_n
            if hit:
                return st, travel
            if travel > search.max_travel_m:
                raise CalibrationError(
                    f"no contact within actions.surface_search.max_travel_m = {search.max_travel_m} m "
                    f"(the force stayed below {search.force_threshold_n} N): put an object in front of the finger"
                )
            cycles.write(Command(saturate(kd * (search.speed_m_per_s - st.v_normal), sat), 0.0))
    finally:
        cycles.write(Command())


def probe_sensor_sign(robot: HMan, cfg: HManConfig, pace: Pace = "realtime") -> SensorSign:
    """Approach along +⊥ until |f⊥| crosses the surface search's threshold (``robot`` set up)."""
    st, travel = approach(Cycles(robot, cfg, pace))
    axis = cfg.force_sensor.normal_axis
    return SensorSign(st.force_normal, travel, axis if st.force_normal > 0 else flip(axis))
