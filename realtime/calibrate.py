"""Calibration: the force sensor's normal-axis sign, from a slow force-limited approach.

The finger moves along +⊥ (as the kinematics say) at ``actions.surface_search.speed_m_per_s``
until the sensor reads more than ``actions.surface_search.force_threshold_n`` along the
configured normal axis, of either sign. Pressing into the object must give ``f⊥ > 0``
(docs/conventions.md): a negative reading means ``force_sensor.normal_axis`` has the wrong sign,
and with it the supervisor's force limit would never trip. The approach is limited by the
sensor reading's magnitude, whatever its sign, by ``max_travel_m`` of the surface search, and by
the controller's normal saturation.

Not covered (issue 12): the kinematics' own axis signs, which encoders cannot reveal (a flipped
axis maps both the command and the measurement), the finger frame's rotation and the encoder
zero (taken at every set-up).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from hman_driver.config import HManConfig
from hman_driver.robot import Command, HMan

from .clock import Pace, Pacer
from .controller import saturate

FLIPPED = {"+": "-", "-": "+"}


class CalibrationError(RuntimeError):
    """The calibration could not conclude; ``str()`` is one line saying why."""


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


def probe_sensor_sign(robot: HMan, cfg: HManConfig, pace: Pace = "realtime") -> SensorSign:
    """Approach along +⊥ until |f⊥| crosses the surface search's threshold (``robot`` set up)."""
    search = cfg.actions.surface_search
    kd, sat = cfg.controller.kd_ns_per_m[0], cfg.controller.saturation_n[0]
    timeout = cfg.loop.cycle_timeout_s if pace == "realtime" else 0.5
    pacer = Pacer(cfg.period_s, pace, cfg.loop.spin_s)
    x0: float | None = None
    robot.resume_supervision()
    pacer.start()
    try:
        while True:
            pacer.wait()
            robot.sync()
            st = robot.read(time.perf_counter() + timeout)
            if robot.lost_drives():
                raise CalibrationError(f"heartbeat lost from node(s) {robot.lost_drives()}")
            if x0 is None:
                x0 = st.x_normal
            travel = st.x_normal - x0
            if abs(st.force_normal) > search.force_threshold_n:
                return SensorSign(
                    st.force_normal,
                    travel,
                    cfg.force_sensor.normal_axis
                    if st.force_normal > 0
                    else flip(cfg.force_sensor.normal_axis),
                )
            if travel > search.max_travel_m:
                raise CalibrationError(
                    f"no contact within actions.surface_search.max_travel_m = {search.max_travel_m} m "
                    f"(|f⊥| stayed below {search.force_threshold_n} N): put an object in front of the finger"
                )
            robot.write(Command(saturate(kd * (search.speed_m_per_s - st.v_normal), sat), 0.0))
    finally:
        robot.write(Command())
