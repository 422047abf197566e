# HMan stack configuration. Units are in the key names (_m, _s, _n, _nm, _hz, _ms ...).
# Every key is checked against hman_driver/config/schema.py: unknown keys and wrong types are errors.
can:
  interface: virtual          # python-can interface: socketcan (robot: can0, tests: vcan0) | virtual
  channel: hman
  bitrate_bit_per_s: 1000000  # classic CAN, the physical limit of the cycle (docs/bus-budget.md)
  sync_cob_id: 0x080

drives:
  eds_file: drive.eds         # relative to this file
  nodes:
    - {name: motor1, node_id: 1, motor_sign: 1}
    - {name: motor2, node_id: 2, motor_sign: 1}
  # per node also: torque_sign (-1: a motor wired with reversed polarity; hman calibrate axes) and
  # encoder_home_rad (the drive's reading at home; null: the pose at set-up is home; encoder-zero)
  # Per-mille torques (0x6071, 0x6077, 0x6072) are per mille of: rated_torque (0x6076, written
  # from rated_torque_nm; null: read from the drive), rated_current (the drive's rated current
  # times torque_constant_nm_per_a, e.g. a Nanotec C5-E) or explicit (rated_torque_nm as given).
  # A node may override torque_reference / rated_torque_nm / torque_constant_nm_per_a.
  torque_reference: rated_torque
  rated_torque_nm: 0.2        # N·m at 1000 per mille
  torque_constant_nm_per_a: null
  max_torque_permille: 3000   # 0x6072
  encoder_increments_per_rev: 40000   # 0x608F (10000-line encoder, quadrature)
  heartbeat_producer_ms: 20   # 0x1017
  heartbeat_timeout_s: 0.1
  # The drives watch the master's heartbeat (0x700 + master_node_id, sent by the kernel's CAN
  # broadcast manager on socketcan, so it stops when the process dies): after
  # master_heartbeat_timeout_ms of silence they quick-stop (0x1016 consumer, 0x6007 option).
  master_node_id: 0x7F
  master_heartbeat_ms: 20
  master_heartbeat_timeout_ms: 100
  abort_connection: quick_stop   # fault | disable_voltage | quick_stop
  sdo_timeout_s: 0.5
  state_timeout_s: 1.0        # per 402 state transition
  boot_timeout_s: 2.0         # per boot-up wait (a second one follows an NMT reset node)
  # PDO mapping written into both drives over SDO at start-up. The 1 kHz path carries only what
  # changes every cycle; control/status words travel on change. Worst case 78 % of 1 Mbit/s at 1 kHz.
  pdos:
    - {direction: rx, number: 1, transmission: sync,  objects: [0x6071]}          # target torque
    - {direction: rx, number: 2, transmission: event, objects: [0x6040]}          # controlword
    - {direction: tx, number: 1, transmission: sync,  objects: [0x6064, 0x6077]}  # position, torque
    - {direction: tx, number: 2, transmission: event, objects: [0x6041],          # statusword
       inhibit_time_ms: 10.0, event_timer_ms: 100}

force_sensor:                 # ATI F/T on its NETCANOEM CAN board (manual 9610-05-1030)
  base_id: 0x68               # 7-bit base: ids base << 4 | opcode = 0x680..0x68F, none of them a COB-ID in use
  calibration_slot: 0         # active calibration chosen at set-up (the echo is checked)
  normal_axis: "+z"           # sensor +z = the finger pushing into the object
  tangential_axis: "+x"
  response_timeout_s: 0.0008
  setup_timeout_s: 0.1        # per set-up request (firmware, calibration, matrix rows, ...)
  bias_samples: 32            # gauge vectors averaged at rest for the host-side bias
  bias_timeout_s: 0.2
  bias: setup                 # setup: taken at every set-up | saved: saved_bias (hman calibrate sensor-bias)
  saved_bias: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # N, N·m in the sensor's own axes (with bias: saved)
  # the finger frame turned from the axes above (right-handed, about ⊥, ∥ and the vertical ⊥ × ∥)
  rotation: {about_normal_rad: 0.0, about_tangential_rad: 0.0, about_vertical_rad: 0.0}

kinematics:
  pulley_radius_m: 0.015
  normal_axis: "+x"           # carriage axis that is the finger's +⊥ (towards the object)
  tangential_axis: "+y"

plant:                        # the emulator's robot (sim_backend); unused on the real robot
  mass_normal_kg: 1.0
  mass_tangential_kg: 1.5
  viscous_drag_ns_per_m: 0.0
  motor_noise_std_n: 0.01
  force_noise_std_n: 0.02     # std of each force channel: R = 4e-4 N² as in the paper
  torque_noise_std_nm: 0.0002
  surface_distance_m: 0.03
  substeps: 20
  seed: 0
  stiction_velocity_m_per_s: 0.0001
  sensor_bias_n: [0.3, -0.2, 0.5]
  encoder_offset_rad: [0.0, 0.0]   # what the emulated encoders read at home

loop:
  rate_hz: 1000.0
  cycle_timeout_s: 0.0006
  # Sleep until this long before each deadline, then spin. Measured on a 2-vCPU VM (hman bench
  # loop, 20 s): p99 lateness 166-180 µs at 0.2 ms, 19-46 µs at 0.4-0.5 ms (an idle vCPU wakes
  # late). Keep compute + spin well under 95 % of the period: a SCHED_FIFO task busy past
  # kernel.sched_rt_runtime_us is throttled for the rest of the second (50 ms stalls at 0.8 ms).
  spin_s: 0.0004
  realtime_priority: 80
  cpu: null
  lock_memory: true
  max_bus_load: 0.8
  actuation_delay_cycles: 1   # a sync RPDO acts from the SYNC after it arrived (CiA 301)

controller:
  kp_n_per_m: [1000.0, 1000.0]   # (normal, tangential)
  kd_ns_per_m: [200.0, 200.0]
  saturation_n: [15.0, 15.0]
  force_mode_damping_ns_per_m: 30.0   # the surface probe's force mode: u⊥ = F − c ẋ⊥
  feed_forward: true

estimator:                    # docs/estimation.md: paper's P0, Δ and R; Q tuned for the 1 kHz loop
  p_xi0: [10.0, 10.0, 10.0, 10.0, 10.0]
  p_theta0: [5.0, 5.0, 5.0]
  q_xi: [1.0e-12, 1.0e-7, 1.0e-12, 1.0e-7, 1.0e-8]
  r_xi: [1.0e-12, 1.0e-12]    # encoder positions, m²
  q_theta: [1.0e-6, 1.0e-2, 1.0e-4]
  r_theta: 4.0e-4             # normal force, N² (σ = 0.02 N)
  mu0: 0.5                    # a typical μ, inside the physical range [0, 3] (0 sat on its edge)
  theta0: [0.0, 0.0, 0.0]     # F0 (N), κ (N/m), d (N·s/m)
  friction_velocity_eps_m_per_s: 0.001
  bilateral: false
  contact_force_n: 0.1        # 5 σ of the force noise: at 2.5 σ noise alone switched the contact model on
  rebase_on_surface: true     # after the search: surface frame, θ restarted from the probe's κ
  rebase_kappa_std: 0.5
  reopen_friction_on_sliding: true   # P_μμ back to reopen_friction_variance when a sliding starts
  reopen_friction_variance: 0.25     # σ_μ = 0.5 around mu0 (P_ξ0's 10, σ 3.2, threw μ̂ to −2.5 … 6.8 at the break-away)
  reopen_theta_on_indentation: true  # P_θ back to the re-base's prior when an indentation starts (the tap is an impact)
  friction_sliding_speed_m_per_s: 0.005  # friction model only while sliding (encoder, 5 periods): μ is not seen while stuck

actions:
  surface_search: {speed_m_per_s: 0.01, force_threshold_n: 0.3, max_travel_m: 0.08,
                   probe_force_n: 1.0, max_probe_depth_m: 0.03, probe_hold_s: 0.15}
  tap: {approach_speed_m_per_s: 0.05, start_distance_m: 0.01, retract_distance_m: 0.01, dwell_s: 0.02, timeout_s: 2.0,
        coast_distance_m: 0.003}     # free flight into the object from 3 mm before the surface
  indentation: {amplitude_m: 0.01, angular_frequency_rad_per_s: 8.0, offset_m: 0.01, duration_s: 20.0,
                max_force_n: 8.0, min_force_n: 1.0, approach_s: 0.5,   # scaled down on stiff objects (probe κ)
                # force mode: ω = 8·√(κ_probe/2000) rad/s up to 80 (steel ~78): d·ẋ above the noise
                force_frequency_kappa_n_per_m: 2000.0, max_force_angular_frequency_rad_per_s: 80.0,
                # the entry into the surface gives up (condition "action") this far beyond its end
                # point or after this long: a surface that gives way under the force-mode entry
                max_entry_travel_m: 0.005, max_entry_s: 2.0}
  sliding: {speed_m_per_s: 0.04, normal_force_n: 4.0, duration_s: 2.0}   # normal axis in force mode
  # after a trial (hman run --home, hman session): off the object, back to x⊥ = x∥ = 0
  home: {speed_m_per_s: 0.05, tolerance_m: 0.001, settle_s: 0.2}   # peak speed of each move

safety:
  max_normal_force_n: 30.0
  max_speed_m_per_s: 0.5
  workspace_normal_m: [-0.01, 0.12]
  workspace_tangential_m: [-0.15, 0.15]
  max_missed_cycles: 5
  max_tangential_force_n: 30.0
  max_frozen_samples: 20
  max_overrun_cycles: 100
  max_error_frames: 100
  max_torque_error_nm: 0.02     # torque actual (0x6077) vs the torque sent, the actuation delay allowed for
  max_torque_error_cycles: 20
  # every 20 cycles one drive's target torque 0x6071 is read back by SDO (the drives in turn: each
  # every 40 ms) and compared with the counts sent: a drive that does not take its RPDOs (0: off;
  # 2 frames of 8 bytes per read, docs/bus-budget.md)
  torque_readback_cycles: 20
  # quick_stop | retract | hold (go on with the measured state, the estimate frozen) | warn
  estimator_reaction: quick_stop
  # condition → reaction over the defaults (docs/faults.md lists them and what each may have);
  # retract only where the drives and the sensor still work, e.g. {force_normal: retract, workspace: retract}
  reactions: {}
  retract_clearance_m: 0.005    # back this far behind where the contact was lost
  retract_speed_m_per_s: 0.02
  retract_max_force_n: 5.0      # |u| per axis during the retract
  retract_timeout_s: 2.0        # not clear by then: quick stop
