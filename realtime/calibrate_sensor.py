"""``hman calibrate sensor-bias`` and ``sensor-rotation``: the force sensor's zero and how it sits
on the finger.

**Bias.** The set-up takes a host-side bias at every start (``force_sensor.bias: setup``,
``bias_samples`` gauge vectors at rest, ``HMan.bias_force_sensor``): right when the robot starts
off the object, wrong when it starts touching something. ``sensor-bias`` averages more samples
(:data:`BIAS_SAMPLES`) at rest and saves them as a wrench in the sensor's own axes
(``force_sensor.saved_bias``, N and N·m) with ``force_sensor.bias: saved``: the set-up then takes no
bias and subtracts the saved one. One truth at a time: in ``setup`` mode the saved value is not
used, in ``saved`` mode no set-up bias is taken (a strain-gauge bias drifts with temperature, so a
saved bias ages: calibrate again when the unloaded finger stops reading ~0 N). Rest is checked
at zero torque: the finger may move less than :data:`BIAS_MAX_TRAVEL_M` over the window. At zero
torque a contact pushes the free carriage away, so a finger that stays still is not pressed on
anything (beyond what the mechanism's static friction holds).

**Rotation.** A push along ⊥ into the object (the approach, then the surface probe's second
force in force mode with u∥ = 0) gives the contact force's direction in the sensor's axes; that
direction is the finger's ⊥. It fixes two of the three angles of ``force_sensor.rotation``: about
the vertical axis (the in-plane misalignment that shows a normal push as a tangential force,
i.e. as friction) and about ∥ (a tilt out of the plane). The rotation about ⊥ itself leaves ⊥
where it is: one push cannot show it (a push along ∥ would), and it is kept as configured. The
object's surface must face the approach squarely (its normal along ⊥) and hold no tangential
load: use a flat block square to the finger.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hman_driver.config import HManConfig
from hman_driver.netft import rotation_from_push
from hman_driver.robot import Command, HMan, RobotState

from .calibrate import CalibrationError, Cycles, approach
from .clock import Pace
from .controller import saturate

BIAS_SAMPLES = 500
#: at zero torque the finger must stay within this of where it was (m): ~200 increments of one
#: motor (1.18 µm each); motor noise alone drifts the free emulated carriage ~0.1 mm in the 0.5 s
#: window, a contact released at zero torque pushes it mm away
BIAS_MAX_TRAVEL_M = 2.5e-4
ROTATION_SAMPLES = 300


@dataclass(frozen=True)
class SensorBias:
    bias: tuple[float, ...]  # N, N, N, N·m, N·m, N·m in the sensor's own axes
    std: tuple[float, ...]  # each channel's spread over the samples
    samples: int
    travel_m: float  # the largest distance from where the window started


def measure_sensor_bias(
    robot: HMan, cfg: HManConfig, pace: Pace = "realtime", samples: int = BIAS_SAMPLES
) -> SensorBias:
    """Average ``samples`` gauge vectors at zero torque (``robot`` set up) into a wrench."""
    cycles = Cycles(robot, cfg, pace)
    gauges: list[tuple[int, ...]] = []
    x0: tuple[float, float] | None = None
    travel = 0.0
    for _ in range(2 * samples):
        st = cycles.idle(1)
        if x0 is None:
            x0 = (st.x_normal, st.x_tangential)
        travel = max(travel, math.hypot(st.x_normal - x0[0], st.x_tangential - x0[1]))
        if travel > BIAS_MAX_TRAVEL_M:
            raise CalibrationError(
                f"the finger moved {travel * 1e3:.2f} mm at zero torque (at most {BIAS_MAX_TRAVEL_M * 1e3} mm): "
                "it must be at rest and off the object (a contact pushes it away); move it clear and hold still"
            )
        if st.force_fresh and robot.netft.last_gauges is not None:
            gauges.append(robot.netft.last_gauges)
            if len(gauges) == samples:
                break
    if len(gauges) < samples:
        raise CalibrationError(f"only {len(gauges)} of {samples} force samples in {2 * samples} cycles")
    wrenches = np.array([robot.netft.sensor_wrench(np.asarray(g, dtype=float)) for g in gauges])
    return SensorBias(
        tuple(float(v) for v in wrenches.mean(axis=0)),
        tuple(float(v) for v in wrenches.std(axis=0)),
        len(gauges),
        travel,
    )


@dataclass(frozen=True)
class SensorRotationFound:
    direction: tuple[float, float, float]  # unit push direction in the sensor's own axes
    force_n: float  # magnitude of the averaged push
    samples: int
    about_vertical_rad: float
    about_tangential_rad: float
    std_rad: float  # standard error of either angle from the samples' spread
    travel_m: float  # approach travel to the contact


def _sensor_force(robot: HMan) -> np.ndarray:
    """This cycle's force in the sensor's own axes, bias removed (no rotation applied)."""
    g = np.asarray(robot.netft.last_gauges, dtype=float) - robot.netft.bias
    return robot.netft.sensor_wrench(g)[:3]


def measure_sensor_rotation(
    robot: HMan, cfg: HManConfig, pace: Pace = "realtime", samples: int = ROTATION_SAMPLES
) -> SensorRotationFound:
    """At rest, then approach, press with twice the surface probe's force, average the force's
    direction relative to the unloaded reading, retract (``robot`` set up, off the object)."""
    search = cfg.actions.surface_search
    cycles = Cycles(robot, cfg, pace)

    def touched(st: RobotState) -> bool:  # the force's magnitude: whatever the rotation
        return st.force_fresh and float(np.linalg.norm(_sensor_force(robot) - unloaded)) > search.force_threshold_n

    # the unloaded reading just before: the push is taken relative to it, so neither the set-up's
    # 32-sample bias (its noise alone tilts the result by ~0.1°) nor a drifted saved one counts
    rest = []
    for _ in range(2 * samples):
        cycles.idle(1)
        if robot.netft.last_gauges is not None and len(rest) < samples:
            rest.append(_sensor_force(robot))
        if len(rest) == samples:
            break
    if len(rest) < samples:
        raise CalibrationError(f"only {len(rest)} of {samples} force samples at rest before the push")
    unloaded = np.mean(rest, axis=0)
    st, travel = approach(cycles, touched)
    x_touch = st.x_normal
    push = 2.0 * search.probe_force_n
    damping = cfg.controller.force_mode_damping_ns_per_m
    settle = round(search.probe_hold_s / cfg.period_s)
    forces = []
    try:
        for k in range(settle + 2 * samples):
            st = cycles.read()
            if st.x_normal - x_touch > search.max_probe_depth_m:
                raise CalibrationError(
                    f"the object yields more than actions.surface_search.max_probe_depth_m = "
                    f"{search.max_probe_depth_m} m under {push} N: use a stiffer, flat block"
                )
            cycles.write(Command(push - damping * st.v_normal, 0.0))  # force mode; u∥ = 0: no tangential load
            if k >= settle and st.force_fresh:
                forces.append(_sensor_force(robot) - unloaded)
                if len(forces) == samples:
                    break
        _retract(cycles, x_touch - cfg.actions.tap.retract_distance_m)
    finally:
        cycles.write(Command())
    if len(forces) < samples:
        raise CalibrationError(f"only {len(forces)} of {samples} force samples while pressing")
    f = np.array(forces)
    mean = f.mean(axis=0)
    size = float(np.linalg.norm(mean))
    direction = mean / size
    gamma, beta = rotation_from_push(direction, cfg.force_sensor)
    # each angle's error: the spread across the push direction, of the push's mean and of the
    # unloaded mean (each over its √samples), over the push's size
    spread = []
    for x in (f, np.array(rest)):
        dev = x - x.mean(axis=0)
        across = dev - np.outer(dev @ direction, direction)  # the push's own size varies: not an angle
        spread.append(float(np.sqrt((across**2).sum(axis=1).mean() / 2.0)))
    std = float(math.hypot(*spread) / (size * math.sqrt(samples)))
    return SensorRotationFound(
        (float(direction[0]), float(direction[1]), float(direction[2])), size, len(f), gamma, beta, std, travel
    )


def _retract(cycles: Cycles, x_back: float) -> None:
    """Back along −⊥ at the surface search's speed to ``x_back``."""
    cfg = cycles.cfg
    speed = cfg.actions.surface_search.speed_m_per_s
    kd, sat = cfg.controller.kd_ns_per_m[0], cfg.controller.saturation_n[0]
    limit = round(2 * (cfg.actions.tap.retract_distance_m + cfg.actions.surface_search.max_probe_depth_m) / speed / cfg.period_s)
    for _ in range(limit):
        st = cycles.read()
        if st.x_normal <= x_back:
            return
        cycles.write(Command(saturate(kd * (-speed - st.v_normal), sat), 0.0))
    raise CalibrationError(f"the finger did not retract to x⊥ = {x_back:.4f} m within {limit} cycles")
