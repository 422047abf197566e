# Conservative limits for the first trials on the physical HMan (docs/deploy.md, "First trial").
# An overlay: load it on top of config/hman.yaml with
#   hman run --config-overlay config/first-run.yaml …
# Every limit here is enforced by what already enforces it in hman.yaml: the loop's supervisor
# (safety.*: the trial stops, zero torque, drives disabled), HMan.write / the drives' 0x6072
# (drives.max_torque_permille) and the controller (controller.saturation_n); a test per limit in
# tests/test_deploy_overlays.py trips it with this overlay and not without. The actions are
# scaled down so that a trial completes inside these limits on every object of the library, stiff
# ones included (on the emulator, trial 0 of each object and trials 1-3 of steel, acrylic and
# memory foam: peak f⊥ ≤ 6.3 N on steel, ≤ 8.2 N over all (memory foam),
# speed ≤ 0.10 m/s, x⊥ ≤ 0.052 m, x∥ ≤ 0.040 m, |τ| ≤ 0.077 N·m). The tap sets the peak on a
# stiff object: its impact force grows with the approach speed times √(κ m) (≈ 425 kg/s on steel),
# so 0.03 m/s gave 10.6 N on steel and stopped the trial; 0.015 m/s gives ~6 N.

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
  tap: {approach_speed_m_per_s: 0.015}   # hman.yaml: 0.05 m/s (steel ≈ 20 N)
  indentation: {max_force_n: 5.0}
  sliding: {speed_m_per_s: 0.02, normal_force_n: 2.0}
