"""Typed, immutable config objects. Units are in the field names (``_m``, ``_s``, ``_n`` …).

The YAML files under ``config/`` map one-to-one onto these dataclasses; see
:mod:`hman_driver.config.loader` for the conversion rules and errors.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

Axis = Literal["+x", "-x", "+y", "-y", "+z", "-z"]


@dataclass(frozen=True)
class CanConfig:
    """How to reach the bus. Only :mod:`hman_driver.transport` builds a ``can.Bus`` from this."""

    interface: str = "virtual"  # python-can interface name: socketcan (robot, vcan0) or virtual
    channel: str = "hman"
    bitrate_bit_per_s: int = 1_000_000
    sync_cob_id: int = 0x080
    receive_own_messages: bool = False

    def __post_init__(self) -> None:
        if self.bitrate_bit_per_s <= 0:
            raise ValueError("bitrate_bit_per_s > 0")
        if not 0 <= self.sync_cob_id <= 0x7FF:
            raise ValueError("sync_cob_id is an 11-bit CAN id (0..0x7FF)")


@dataclass(frozen=True)
class PdoConfig:
    """One PDO as it is mapped into the drives (same mapping on every drive).

    ``transmission``: ``sync`` = every SYNC (transmission type 1); ``event`` = on change
    (type 255) for TPDOs, or sent by the master only when the value changes for RPDOs.
    ``cob_id`` null = the predefined connection set (0x180/0x200 … + node id).
    """

    direction: Literal["rx", "tx"]  # rx = RPDO (master → drive), tx = TPDO (drive → master)
    number: int  # 1..4
    objects: tuple[int, ...]  # object indices (sub-index 0) in mapping order, e.g. [0x6064, 0x6077]
    transmission: Literal["sync", "event"] = "sync"
    inhibit_time_ms: float = 0.0  # minimum gap between two event-driven TPDOs (0x180x:03)
    event_timer_ms: int = 0  # event-driven TPDO also sent at least this often (0x180x:05)
    cob_id: int | None = None

    def __post_init__(self) -> None:
        if not 1 <= self.number <= 4:
            raise ValueError("number in 1..4 (the predefined connection set)")
        if not self.objects:
            raise ValueError("at least one mapped object")

    def cob_id_for(self, node_id: int) -> int:
        """The PDO's COB-ID for ``node_id`` (predefined connection set unless overridden)."""
        if self.cob_id is not None:
            return self.cob_id + node_id
        base = {"tx": 0x180, "rx": 0x200}[self.direction]
        return base + 0x100 * (self.number - 1) + node_id


# The default mapping keeps one 1 kHz cycle under 80 % of a 1 Mbit/s bus (see docs/bus-budget.md):
# torque down and position + torque up every SYNC; controlword and statusword only on change.
DEFAULT_PDOS: tuple[PdoConfig, ...] = (
    PdoConfig("rx", 1, (0x6071,), "sync"),
    PdoConfig("rx", 2, (0x6040,), "event"),
    PdoConfig("tx", 1, (0x6064, 0x6077), "sync"),
    PdoConfig("tx", 2, (0x6041,), "event", inhibit_time_ms=10.0, event_timer_ms=100),
)


TorqueReference = Literal["rated_torque", "rated_current", "explicit"]


@dataclass(frozen=True)
class TorqueScaling:
    """What a drive's per-mille torques (0x6071, 0x6077, 0x6072) are per mille of.

    * ``rated_torque``: of the motor rated torque 0x6076 (CiA 402, mN·m): written with
      ``rated_torque_nm``, or read from the drive when that is None;
    * ``rated_current``: of the motor rated current (read from the drive, mA) times the torque
      constant ``torque_constant_nm_per_a`` (drives whose 402 torques refer to the current, e.g.
      the Nanotec C5-E);
    * ``explicit``: of ``rated_torque_nm``, nothing written or read.
    """

    reference: TorqueReference = "rated_torque"
    rated_torque_nm: float | None = 0.2
    torque_constant_nm_per_a: float | None = None

    def __post_init__(self) -> None:
        if self.rated_torque_nm is not None and not self.rated_torque_nm > 0:
            raise ValueError(f"rated_torque_nm > 0, got {self.rated_torque_nm}")
        if self.reference == "explicit" and self.rated_torque_nm is None:
            raise ValueError("torque_reference explicit needs rated_torque_nm (N·m at 1000 per mille)")
        if self.reference == "rated_current" and not (self.torque_constant_nm_per_a or 0) > 0:
            raise ValueError("torque_reference rated_current needs torque_constant_nm_per_a > 0 (N·m/A)")


@dataclass(frozen=True)
class DriveNodeConfig:
    name: str
    node_id: int
    motor_sign: Literal[1, -1] = 1  # +1 if the drive's positive direction is the model's +q
    # +1 if a positive torque turns the motor the way its encoder counts up; -1: a motor wired
    # with reversed polarity (torque opposite to the encoder's count). `hman calibrate axes`.
    torque_sign: Literal[1, -1] = 1
    # The drive's position actual at the home pose (rad of the motor, drive direction). None:
    # the pose at set-up is home (HMan.zero_encoders). `hman calibrate encoder-zero` saves it.
    encoder_home_rad: float | None = None
    eds_file: str | None = None  # this drive's own EDS (relative to the config); None: drives.eds_file
    # Torque scaling of this drive when it differs from the drives' one (a drive of another
    # vendor, see its own eds_file); None: the drives-level value.
    torque_reference: TorqueReference | None = None
    rated_torque_nm: float | None = None
    torque_constant_nm_per_a: float | None = None

    def __post_init__(self) -> None:
        if not 1 <= self.node_id <= 127:
            raise ValueError("node_id in 1..127")


@dataclass(frozen=True)
class DrivesConfig:
    """The two CiA 402 drives and their scaling."""

    eds_file: str = "drive.eds"  # relative to the config directory
    nodes: tuple[DriveNodeConfig, ...] = (
        DriveNodeConfig("motor1", 1),
        DriveNodeConfig("motor2", 2),
    )
    # Torques travel in ‰ of a reference (TorqueScaling): rated_torque (0x6076, mN·m on the wire),
    # rated_current (the drive's rated current × torque_constant_nm_per_a) or explicit.
    torque_reference: TorqueReference = "rated_torque"
    rated_torque_nm: float | None = 0.2  # rated_torque: written to 0x6076 (None: read it); explicit: used
    torque_constant_nm_per_a: float | None = None  # rated_current only
    max_torque_permille: int = 3000  # 0x6072: the drive clips the target torque here
    encoder_increments_per_rev: int = 40_000  # 0x608F:01 / :02 = increments per motor revolution
    heartbeat_producer_ms: int = 20  # written into 0x1017 of each drive
    heartbeat_timeout_s: float = 0.1  # master declares the node lost after this silence
    # The drives watch the master (CiA 301 heartbeat consumer 0x1016): if its heartbeat stops
    # (process killed, crashed, cable cut) they perform the abort-connection option (0x6007).
    master_node_id: int = 0x7F  # the master's heartbeat goes out on 0x700 + this id
    master_heartbeat_ms: int = 20  # the master's heartbeat period; 0: none, the drives do not watch
    master_heartbeat_timeout_ms: int = 100  # consumer time written into 0x1016:01 of each drive
    abort_connection: Literal["fault", "disable_voltage", "quick_stop"] = "quick_stop"  # 0x6007
    sdo_timeout_s: float = 0.5
    state_timeout_s: float = 1.0  # per 402 state transition
    boot_timeout_s: float = 2.0  # wait this long for a drive's boot-up (then once more after NMT reset node)
    pdos: tuple[PdoConfig, ...] = field(default_factory=lambda: DEFAULT_PDOS)

    def eds_file_for(self, node: DriveNodeConfig) -> str:
        """The EDS that describes ``node`` (its own ``eds_file``, else the drives' one), as written
        in the config: resolve it with :func:`hman_driver.config.resolve`. The master and the
        emulated drive both build the node's object dictionary from this one file."""
        return node.eds_file if node.eds_file is not None else self.eds_file

    def torque_for(self, node: DriveNodeConfig) -> TorqueScaling:
        """The torque scaling of ``node``: its own keys where set, else the drives' ones."""

        def pick(name: str) -> object:
            own = getattr(node, name)
            return own if own is not None else getattr(self, name)

        return TorqueScaling(
            pick("torque_reference"),  # type: ignore[arg-type]
            pick("rated_torque_nm"),  # type: ignore[arg-type]
            pick("torque_constant_nm_per_a"),  # type: ignore[arg-type]
        )

    def __post_init__(self) -> None:
        ids = [n.node_id for n in self.nodes]
        if len(set(ids)) != len(ids):
            raise ValueError("distinct node ids")
        if len(self.nodes) != 2:
            raise ValueError("exactly two drives (the HMan has two motors)")
        if self.encoder_increments_per_rev <= 0:
            raise ValueError("positive encoder_increments_per_rev")
        for node in self.nodes:
            try:
                self.torque_for(node)
            except ValueError as exc:
                raise ValueError(f"drive {node.name}: {exc}") from None
        if self.boot_timeout_s <= 0:
            raise ValueError("boot_timeout_s > 0")
        if not 1 <= self.master_node_id <= 127 or self.master_node_id in ids:
            raise ValueError(f"master_node_id in 1..127 and not a drive's id {ids}")
        if self.master_heartbeat_ms < 0:
            raise ValueError("master_heartbeat_ms >= 0 (0: no master heartbeat)")
        if self.master_heartbeat_ms and not (
            self.master_heartbeat_ms < self.master_heartbeat_timeout_ms <= 0xFFFF
        ):
            raise ValueError(
                "master_heartbeat_timeout_ms above master_heartbeat_ms and at most 65535 "
                "(0x1016 holds 16 bits of ms)"
            )


class KeyedValueError(ValueError):
    """A cross-field check that can name the offending key (relative to the dataclass checked)
    and its value; the loader turns it into a ConfigError on that key."""

    def __init__(self, key: str, value: Any, message: str) -> None:
        super().__init__(message)
        self.key, self.value = key, value


@dataclass(frozen=True)
class SensorRotation:
    """The finger frame's rotation relative to the sensor axes that ``normal_axis`` and
    ``tangential_axis`` name: R = R_vertical · R_tangential · R_normal, each about that finger axis
    (vertical = ⊥ × ∥), right-handed, radians (docs/force-sensor.md, "Mounting rotation").
    `hman calibrate sensor-rotation` measures about_vertical and about_tangential."""

    about_normal_rad: float = 0.0
    about_tangential_rad: float = 0.0
    about_vertical_rad: float = 0.0


@dataclass(frozen=True)
class ForceSensorConfig:
    """ATI F/T transducer on its CAN board (NETCANOEM, ATI manual 9610-05-1030).

    Counts per unit, units and the calibration matrix come from the board at set-up; only what
    the host must choose is configured here."""

    # 7-bit base: identifiers base << 4 | opcode, here 0x680-0x68F, clear of every COB-ID the stack
    # uses (the factory base 0x20 gives 0x200-0x20F, on top of RPDO1 of nodes 1..15).
    base_id: int = 0x68
    calibration_slot: int = 0  # active calibration selected at set-up (0..15; 0 after a reset)
    normal_axis: Axis = "+z"  # sensor axis (with sign) that is the finger's +⊥ push on the object
    tangential_axis: Axis = "+x"  # sensor axis (with sign) that is the finger's +∥ push
    response_timeout_s: float = 0.0008
    setup_timeout_s: float = 0.1  # per set-up request (calibration, matrix row, serial, ...)
    bias_samples: int = 32  # gauge samples averaged at rest for the host-side bias
    bias_timeout_s: float = 0.2
    # setup: the bias is taken at every set-up (bias_samples at rest, zero torque); saved: the
    # set-up takes none and subtracts saved_bias (`hman calibrate sensor-bias`), docs/force-sensor.md
    bias: Literal["setup", "saved"] = "setup"
    saved_bias: tuple[float, float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # N, N·m, sensor axes
    rotation: SensorRotation = field(default_factory=SensorRotation)

    def __post_init__(self) -> None:
        if not 0 <= self.base_id <= 0x7F:
            raise ValueError("base_id is the board's 7-bit base (0x00..0x7F; identifiers base << 4 | opcode)")
        if not 0 <= self.calibration_slot <= 15:
            raise ValueError("calibration_slot in 0..15")
        if self.bias_samples < 1:
            raise ValueError("bias_samples >= 1")
        if self.normal_axis[1] == self.tangential_axis[1]:
            raise ValueError("normal_axis and tangential_axis on different sensor axes")


@dataclass(frozen=True)
class KinematicsConfig:
    """H-shaped cable differential: p = (r/2)[[1, 1], [1, −1]] q."""

    pulley_radius_m: float = 0.015
    normal_axis: Literal["+x", "-x", "+y", "-y"] = "+x"  # carriage axis that is the finger's +⊥
    tangential_axis: Literal["+x", "-x", "+y", "-y"] = "+y"

    def __post_init__(self) -> None:
        if self.pulley_radius_m <= 0:
            raise ValueError("pulley_radius_m > 0")
        if self.normal_axis[1] == self.tangential_axis[1]:
            raise ValueError("normal_axis and tangential_axis on different carriage axes")


@dataclass(frozen=True)
class PlantConfig:
    """The emulated robot (sim_backend only)."""

    mass_normal_kg: float = 1.0  # m⊥: moving mass along the finger's normal
    mass_tangential_kg: float = 1.5  # m∥
    viscous_drag_ns_per_m: float = 0.0  # of the robot itself (bearings), both axes
    motor_noise_std_n: float = 0.01  # ω: force noise on each axis, per period
    force_noise_std_n: float = 0.02  # sensor noise on each force channel
    torque_noise_std_nm: float = 0.0002
    surface_distance_m: float = 0.03  # from the home pose to the object's surface along +⊥
    substeps: int = 20  # integration steps per period (impacts are stiff)
    seed: int = 0
    stiction_velocity_m_per_s: float = 1e-4  # |ẋ∥| below this: stiction band
    sensor_bias_n: tuple[float, float, float] = (0.3, -0.2, 0.5)  # offset the bias command removes
    # What each emulated drive's position actual reads at the home pose (rad of the motor): an
    # incremental encoder counts from where it powered up (`hman calibrate encoder-zero`).
    encoder_offset_rad: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class LoopConfig:
    rate_hz: float = 1000.0
    cycle_timeout_s: float = 0.0006  # wait for this cycle's TPDOs and force frames
    spin_s: float = 0.0004  # sleep to this much before the deadline, then spin (config/hman.yaml)
    realtime_priority: int = 80  # SCHED_FIFO priority (0 = don't ask)
    cpu: int | None = None  # pin the loop here (None = last CPU)
    lock_memory: bool = True
    max_bus_load: float = 0.8  # refuse a config whose worst-case bus load exceeds this
    # Periods between sending a torque and it acting: a synchronous RPDO received after SYNC k is
    # applied at SYNC k+1, so the positions sampled at SYNC k+1 do not show it yet (CiA 301).
    actuation_delay_cycles: int = 1

    def __post_init__(self) -> None:
        if not 1.0 <= self.rate_hz <= 10_000.0:
            raise ValueError("rate_hz in [1, 10000]")
        if not 0 < self.max_bus_load <= 1:
            raise ValueError("max_bus_load in (0, 1]")
        if not 0 <= self.actuation_delay_cycles <= 10:
            raise ValueError("actuation_delay_cycles in 0..10")


@dataclass(frozen=True)
class ControllerConfig:
    """u = ι + φ, ι = f̂ (feed-forward), φ = −KP e − KD ė, each axis saturated at ±M."""

    kp_n_per_m: tuple[float, float] = (1000.0, 1000.0)  # (⊥, ∥)
    kd_ns_per_m: tuple[float, float] = (200.0, 200.0)
    saturation_n: tuple[float, float] = (15.0, 15.0)  # M per axis
    # Damping of the surface probe's force mode, u⊥ = F − c ẋ⊥ (the stiff indentation and the
    # sliding use KD⊥): light, so a soft object settles under the probe force within a second.
    force_mode_damping_ns_per_m: float = 30.0
    feed_forward: bool = True


@dataclass(frozen=True)
class EstimatorConfig:
    """Dual EKF noise and initial values (docs/estimation.md, "Noise parameters").

    P_ξ0 = 10·I5, P_θ0 = 5·I3, Δ = 1 ms and R = 4e-4 N² on the normal force are the paper's; the
    process noise is tuned for the 1 kHz loop (the paper's Q_ξ = 2.5e-3·I5 in unstated units lets
    the filter ignore the dynamics and costs ~1.5 % on κ; `DekfParams.paper()` gives it back)."""

    p_xi0: tuple[float, float, float, float, float] = (10.0, 10.0, 10.0, 10.0, 10.0)
    p_theta0: tuple[float, float, float] = (5.0, 5.0, 5.0)
    q_xi: tuple[float, float, float, float, float] = (1e-12, 1e-7, 1e-12, 1e-7, 1e-8)
    r_xi: tuple[float, float] = (1e-12, 1e-12)  # encoder positions (m²)
    q_theta: tuple[float, float, float] = (1e-6, 1e-2, 1e-4)  # random walk of F0, κ, d per step
    r_theta: float = 4e-4  # normal-force measurement noise (N²)
    mu0: float = 0.5  # a typical μ, inside the physical range (0 sat on its edge)
    theta0: tuple[float, float, float] = (0.0, 0.0, 0.0)  # F0 (N), κ (N/m), d (N·s/m)
    friction_velocity_eps_m_per_s: float = 1e-3
    bilateral: bool = False  # True: the force law holds everywhere (the paper's simulation)
    # f⊥ above this = in contact (θ is updated only then). 5 σ of the 0.02 N sensor noise: at
    # 0.05 N (2.5 σ) noise alone switched the contact model on ~6 times a second in free space,
    # with θ of the object ~mm away: x̂, ẋ̂ jumped and the controller saturated (tests/test_realtime_trial.py).
    contact_force_n: float = 0.1
    # After the surface search: measure x⊥ from the surface and restart θ from the probe's κ with
    # a prior of this relative std (realtime.trial.rebase); the paper's scenarios have no search.
    rebase_on_surface: bool = True
    rebase_kappa_std: float = 0.5
    # When a sliding starts: P_μμ back to reopen_friction_variance, so μ̂ follows the sliding's friction at once
    # rather than after seconds (DualEKF.reopen_friction: stiction leaves μ̂ and P_μμ off).
    reopen_friction_on_sliding: bool = True
    # P_μμ at that re-open: σ_μ = 0.5 around mu0. The paper's P_ξ0 = 10 (σ 3.2, beyond the whole
    # physical range [0, 3]) let the break-away's first samples throw μ̂ to −2.5 … 6.8 (sponge).
    reopen_friction_variance: float = 0.25
    # When an indentation starts: P_θ back to the re-base's prior (DualEKF.reopen_theta: the tap's
    # impact does not follow the slow force law, yet it collapsed P_θ on the wrong θ̂).
    reopen_theta_on_indentation: bool = True
    # The friction model (load μ f⊥ s(ẋ∥)) only while the finger slides faster than this, from
    # the encoder over SLIDING_WINDOW periods (realtime.feed): while it sticks the friction is a
    # reaction, not μ f⊥, and the encoder's steps fed μ̂ nonsense (−4.9 … 4.6). 0: always.
    friction_sliding_speed_m_per_s: float = 0.005


@dataclass(frozen=True)
class SurfaceSearchConfig:
    speed_m_per_s: float = 0.01
    force_threshold_n: float = 0.3
    max_travel_m: float = 0.08
    probe_force_n: float = 1.0  # force of the probe's first point; the second is twice that
    max_probe_depth_m: float = 0.03  # an object that yields more under the probe is refused
    probe_hold_s: float = 0.15


@dataclass(frozen=True)
class TapConfig:
    approach_speed_m_per_s: float = 0.05  # steel at 0.05 m/s peaks near 20 N (sensor range 25 N)
    start_distance_m: float = 0.01  # start this far off the surface
    retract_distance_m: float = 0.01
    dwell_s: float = 0.02  # free flight after the finger left the surface, before retracting
    timeout_s: float = 2.0
    # The normal axis goes free (no motor force) this far before the surface found by the
    # search: the finger coasts into the object at a constant, measurable speed and no command
    # computed before the touch-down acts during the impact (docs/estimation.md, restitution).
    coast_distance_m: float = 0.003


@dataclass(frozen=True)
class IndentationConfig:
    amplitude_m: float = 0.01  # x⊥r = A sin(ω τ) + offset, relative to the surface
    angular_frequency_rad_per_s: float = 8.0
    offset_m: float = 0.01
    duration_s: float = 20.0
    # The paper adjusts the amplitude "according to the allowed surface deformation": both
    # amplitude and offset shrink so that κ_probe·(offset + amplitude) stays below this force.
    max_force_n: float = 8.0
    min_force_n: float = 1.0  # the scaled indentation's lowest force (stays in contact)
    approach_s: float = 0.5  # the last millimetre into the surface, slowly (no impact)
    # The entry's bounds (the approach's last part, into the surface): a surface that gives way
    # would let a force-mode entry (it presses at min_force_n until the force is there) creep on
    # to the workspace limit. Farther than max_entry_travel_m beyond where the entry should end
    # (force mode: the surface found; position mode: the surface + the scaled offset), or longer
    # than max_entry_s in it, and the indentation stops: ActionError, the "action" condition.
    max_entry_travel_m: float = 0.005
    max_entry_s: float = 2.0
    # Force mode only: ω = angular_frequency·√(κ_probe / force_frequency_kappa_n_per_m), between the
    # paper's ω and max_force_angular_frequency (a fixed fraction of the contact's natural frequency
    # √(κ/m)): on a stiff object the indentation velocity, hence d·ẋ, grows with ω. 0 = paper's ω.
    force_frequency_kappa_n_per_m: float = 2000.0
    max_force_angular_frequency_rad_per_s: float = 80.0


@dataclass(frozen=True)
class SlidingConfig:
    speed_m_per_s: float = 0.04
    normal_force_n: float = 4.0
    duration_s: float = 2.0


@dataclass(frozen=True)
class HomeConfig:
    """Back to the home pose after a trial (``hman run --home``, ``hman session``)."""

    speed_m_per_s: float = 0.05  # peak speed of each move (below safety.max_speed_m_per_s)
    tolerance_m: float = 0.001  # |x⊥|, |x∥| within this of home ...
    settle_s: float = 0.2  # ... for this long: home reached


@dataclass(frozen=True)
class ActionsConfig:
    surface_search: SurfaceSearchConfig = field(default_factory=SurfaceSearchConfig)
    tap: TapConfig = field(default_factory=TapConfig)
    indentation: IndentationConfig = field(default_factory=IndentationConfig)
    sliding: SlidingConfig = field(default_factory=SlidingConfig)
    home: HomeConfig = field(default_factory=HomeConfig)


@dataclass(frozen=True)
class SafetyConfig:
    max_normal_force_n: float = 30.0  # quick stop above this measured force
    max_speed_m_per_s: float = 0.5
    workspace_normal_m: tuple[float, float] = (-0.01, 0.12)  # allowed x⊥ relative to home
    workspace_tangential_m: tuple[float, float] = (-0.15, 0.15)
    max_missed_cycles: int = 5  # consecutive cycles without drive data → stop
    max_tangential_force_n: float = 30.0  # quick stop when |f∥| exceeds this
    max_frozen_samples: int = 20  # the very same force sample this many times in a row → stop (0: off)
    max_overrun_cycles: int = 100  # consecutive cycles woken more than a period late → stop
    max_error_frames: int = 100  # CAN error frames in a trial before a stop (error-passive, bus-off: at once)
    max_torque_error_nm: float = 0.02  # |torque actual 0x6077 − torque sent| beyond this ...
    max_torque_error_cycles: int = 20  # ... for this many consecutive cycles: the drive ignores its command
    # every this many cycles one drive's target torque 0x6071 is read back by SDO (the drives in
    # turn) and compared with the counts sent (hman_driver/readback.py); 0: off
    torque_readback_cycles: int = 20
    estimator_reaction: Literal["quick_stop", "retract", "hold", "warn"] = "quick_stop"  # when the DEKF diverges
    # condition → reaction, over the defaults of hman_driver.config.reactions.CONDITIONS (which
    # also says which reactions each condition may have); estimator_reaction is reactions.estimator
    reactions: Mapping[str, Literal["quick_stop", "retract", "hold", "warn"]] = field(default_factory=dict)
    # the retract (reaction "retract"): back along −⊥ by the clearance, from the position at the
    # stop (or from the surface found, when that is nearer home), never past the workspace
    retract_clearance_m: float = 0.005
    retract_speed_m_per_s: float = 0.02  # the reference's peak speed
    retract_max_force_n: float = 5.0  # |u| per axis during the retract (the command's saturation)
    retract_timeout_s: float = 2.0  # the retract gives up (quick stop) after this

    def reaction(self, condition: str) -> str:
        """The reaction configured for ``condition`` (its default where none is)."""
        from .reactions import CONDITIONS

        if condition in self.reactions:
            return self.reactions[condition]
        if condition == "estimator":
            return self.estimator_reaction
        return CONDITIONS[condition].default


@dataclass(frozen=True)
class HManConfig:
    """The whole stack's configuration (``config/hman.yaml``)."""

    can: CanConfig = field(default_factory=CanConfig)
    drives: DrivesConfig = field(default_factory=DrivesConfig)
    force_sensor: ForceSensorConfig = field(default_factory=ForceSensorConfig)
    kinematics: KinematicsConfig = field(default_factory=KinematicsConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    actions: ActionsConfig = field(default_factory=ActionsConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    def __post_init__(self) -> None:
        from ..canids import sensor_collision  # lazy: canids reads these dataclasses

        clash = sensor_collision(self)
        if clash:
            raise KeyedValueError("force_sensor.base_id", self.force_sensor.base_id, clash)

    @property
    def period_s(self) -> float:
        return 1.0 / self.loop.rate_hz


@dataclass(frozen=True)
class ObjectConfig:
    """One object of the library (``config/objects.yaml``): mean values and trial-to-trial spread."""

    group: Literal["hard", "soft"]
    stiffness_n_per_m: float
    viscosity_ns_per_m: float
    friction: float
    restitution: float
    spread: float = 0.03  # relative std of every property between trials
    description: str = ""

    def __post_init__(self) -> None:
        if self.stiffness_n_per_m <= 0 or self.viscosity_ns_per_m < 0 or self.friction < 0:
            raise ValueError("stiffness > 0, viscosity >= 0, friction >= 0")
        if not 0 < self.restitution < 1:
            raise ValueError("restitution in (0, 1)")


@dataclass(frozen=True)
class ObjectLibrary:
    objects: dict[str, ObjectConfig]


@dataclass(frozen=True)
class ScenarioSurface:
    """A surface written as in the paper: F0 = −κ x0 is the force at the home pose."""

    rest_force: float  # F0 (N)
    stiffness: float  # κ (N/m)
    viscosity: float  # d (N·s/m)
    friction: float  # μ
    restitution: float = 0.5  # e (only matters for impacts; the paper's scenarios have none)

    def __post_init__(self) -> None:
        if self.stiffness <= 0 or self.viscosity < 0 or self.friction < 0:
            raise ValueError("stiffness > 0, viscosity >= 0, friction >= 0")
        if not 0 < self.restitution < 1:
            raise ValueError("restitution in (0, 1)")


@dataclass(frozen=True)
class ScenarioTrajectory:
    """r = [A sin(ω t) + offset, v t] (paper eq. 10: A = 0.012 m, ω = 15 rad/s, v = 0.01 m/s)."""

    normal_amplitude_m: float = 0.012
    normal_angular_frequency_rad_per_s: float = 15.0
    normal_offset_m: float = 0.0
    tangential_speed_m_per_s: float = 0.01


@dataclass(frozen=True)
class ScenarioReference:
    """Numbers a scenario is compared against (e.g. the paper's Table I)."""

    stiffness: float
    viscosity: float
    friction: float
    source: str = ""


@dataclass(frozen=True)
class ScenarioConfig:
    """A simulated estimation experiment (``config/scenarios/*.yaml``)."""

    surface: ScenarioSurface
    description: str = ""
    duration_s: float = 20.0
    average_window_s: tuple[float, float] = (10.0, 20.0)
    settle_band: float = 0.05  # settling: when the estimate enters ±5 % of the truth and stays
    bilateral: bool = True  # force law valid everywhere (the paper's simulation) or unilateral
    trajectory: ScenarioTrajectory = field(default_factory=ScenarioTrajectory)
    config: dict[str, Any] = field(default_factory=dict)  # overrides of config/hman.yaml
    paper: ScenarioReference | None = None

    def __post_init__(self) -> None:
        a, b = self.average_window_s
        if not 0 <= a < b <= self.duration_s:
            raise ValueError("0 <= average_window_s[0] < average_window_s[1] <= duration_s")
