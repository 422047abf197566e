# Conservative limits for the first trials on the physical HMan (docs/deploy.md, "First trial").
# An overlay: load it on top of config/hman.yaml with
#   hman run --config-overlay config/first-run.yaml …
# Every limit here is enforced by what already enforces it in hman.yaml: the loop's supervisor
# (safety.*: the trial stops, zero torque, drives disabled) and HMan.write / the drives' 0x6072
# (drives.max_torque_permille). The actions are scaled down so that a trial on a soft object
# still completes inside these limits (tests/test_deploy_overlays.py runs one on the emulator);
# a stiff one need not: on the emulator a steel plate stops at 10.5 N > max_normal_force_n.

safety:
  max_normal_force_n: 10.0            # hman.yaml: 30 N
  max_speed_m_per_s: 0.15             # hman.yaml: 0.5 m/s
  workspace_normal_m: [-0.005, 0.07]  # x⊥ from home; hman.yaml: [-0.01, 0.12]
  workspace_tangential_m: [-0.02, 0.06]   # x∥ from home; hman.yaml: [-0.15, 0.15]

drives:
  max_torque_permille: 600            # 0.12 N·m at 0.2 N·m rated; hman.yaml: 3000

controller:
  saturation_n: [8.0, 8.0]            # |u| per axis; both saturated = 0.12 N·m per motor = 600 ‰

actions:
  tap: {approach_speed_m_per_s: 0.03}
  indentation: {max_force_n: 5.0}
  sliding: {speed_m_per_s: 0.02, normal_force_n: 2.0}
