# Overrides for the vcan stack tests (tests/vcan/test_vcan_stack.py, test_vcan_master.py).
# `--config` takes a full file, so vcan_stack.write_config() deep-merges this over
# config/hman.yaml (lists replaced, not merged), makes drives.eds_file absolute and writes the
# result into the test's tmp_path; `hman sim`, `hman run` and in-test HMan objects all use it.
#
# Besides the surface distance (plant, at the end), only wall-clock bounds are raised: inside the QEMU VM (TCG) Python runs 10-40x slower than
# on the host, and a busy CI machine slower still. Lockstep keeps every number of a trial
# independent of that speed; these are the places where wall-clock time still matters.
drives:
  # The emulator's heartbeat (every 20 ms, by wall clock) must reach the master's check within
  # this. 0.1 s is two stalls of the VM away from a false alarm; 1.0 s is not, and a SIGKILLed
  # emulator is still found 1-1.5 s later, well before the 5-missed-cycle stop (flat-out waits
  # 0.5 s per missing cycle, so that one needs 3 s): the heartbeat names the lost node first.
  heartbeat_timeout_s: 1.0
  # The other way round: the drives (hman sim) watch hman run's heartbeat, sent by the kernel's
  # broadcast manager on time; but the sim, 10-40x slower under TCG, may read it late from its
  # socket behind a backlog of cycle frames.
  master_heartbeat_timeout_ms: 2000
  sdo_timeout_s: 5.0          # one SDO round trip through the other process
  state_timeout_s: 10.0       # 402 state / mode confirmations, polled by SDO
force_sensor:
  bias_timeout_s: 5.0         # first samples after the bias command
  # Each set-up request's answer (firmware, calibration, matrix rows, ...) from hman sim: 0.1 s
  # is one scheduling delay of a loaded VM away from "no answer" (a vcan run on this machine at
  # load ~12, the host suite running beside it: every stack test failed on 'read matrix row N').
  setup_timeout_s: 5.0
plant:
  # The finger starts 4 mm (not 30 mm) from the surface: the surface search then takes ~1.1 s
  # of robot time instead of ~3.65 s (~2500 cycles, tens of seconds of VM time, less a trial).
  # The tap, the indentation and the sliding start from the surface found, so they do not
  # change; the estimates of the trial do not either (test_vcan_stack.py, SEED).
  surface_distance_m: 0.004
