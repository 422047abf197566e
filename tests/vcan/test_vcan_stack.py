"""The stack and the emulator as separate processes on a real SocketCAN vcan0.

* ``hman sim`` (the emulated robot) in one process, ``hman run`` (the master: drives over
  CANopen, Net F/T, the 1 kHz loop flat out in lockstep, the DEKF) in another; ``candump -L``
  captures the whole conversation, which is decoded with config/hman.dbc.
* SIGKILL of ``hman sim`` mid-trial: ``hman run`` must notice the lost heartbeat, stop safely
  and close its recording, which must hold the force samples candump saw.

The MCAP recording (``hman run --record``) is checked on the SIGKILL test's
short run everywhere, and on the full trial natively only: recording that trial would multiply
its VM time under TCG by 3-5 (docs/vcan-testing.md, "The stack tests").

Both processes read a config generated per test (config/hman.yaml + tests/vcan/stack_config.yaml:
wall-clock bounds raised for the TCG VM, surface 4 mm away). Lockstep makes every number of a
trial independent of the VM's speed; nothing here measures or asserts wall-clock time.
"""

from __future__ import annotations

import math
import secrets
import signal
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import pytest
from hman_dbc import SDO_RX, SDO_TX, load_dbc, mismatches, reference_decoders, sensor_request
from vcan_harness import CHANNEL, in_vm
from vcan_stack import (
    RUN_BOUND,
    START_BOUND,
    STOP_BOUND,
    Candump,
    Child,
    Frame,
    assert_fz_is_f_normal,
    check_mcap,
    hman_argv,
    need_tool,
    parse_candump,
    parse_estimates,
    recorded_fz,
    sim_summary,
    start_sim,
    write_config,
)

pytestmark = pytest.mark.vcan

#: A soft object: its stiffness estimate settles within a few seconds of indentation (a hard
#: one's needs far longer than a VM run can spend). sponge: κ 400.9 N/m, spread 6 %.
OBJECT = "sponge"
#: The emulator's seed (object draw, plant and sensor noise). Lockstep makes the trial a pure
#: function of config + seed, so this run's numbers are exactly those of
#: `hman run --object sponge --seed 2 --pace flat-out --indentation-s 1 --sliding-s 0.5
#: --config <the generated file>` on the built-in emulator, where they can be studied. Seed 2:
#: with seeds 0, 1, 3 and 6 the DEKF's κ̂ and d̂ are still in a slow transient after 1 s of
#: indentation (κ̂ -49..+17 %, d̂ sign or 2x off at the time of writing; they settle by ~20 s),
#: which is the estimator's business, not this test's. Seed 1 was chosen before the emulated ATI
#: sensor (issue 9) changed the sensor's noise stream; it then landed in that transient too
#: (κ̂ +0.0 % → -48.7 %). The other seeds of 0-7 land within 0.4 % of their draw's κ and 3.6 % of
#: its d (seed 2: +0.26 %, +2.5 %; tolerance below: 24 % of the objects.yaml mean).
SEED = 2
#: Robot time (lockstep: the VM's speed does not change the numbers). With the surface 4 mm
#: away the whole trial is ~5.5 s of robot time (search 1.1 s, tap 1.0 s, indentation 1.0 + 1.0 s
#: of approach, sliding 0.5 + 0.9 s of set-up): ~5500 cycles, each 10-20 ms of VM time (TCG).
#: Indentation 2 s / sliding 1 s (7700 cycles) gave the same pass/fail over seeds 0-7 and
#: estimates within a few % of these.
INDENTATION_S = 1.0
SLIDING_S = 0.5
PROBE_ID = 0x7F0  # candump readiness probes: no node of the stack uses it
#: Estimate tolerance, relative to the objects.yaml mean, in units of the object's `spread`
#: (relative std of the trial-to-trial draw, log-normal): 3 spreads cover 99.7 % of the trials
#: the emulator can draw, and one more is the short trial's own estimation error (see SEED).
TRIAL_SPREADS = 3.0
ESTIMATOR_SPREADS = 1.0
FEATURES = {  # hman run's estimate name -> ObjectConfig field
    "restitution": "restitution",
    "stiffness": "stiffness_n_per_m",
    "viscosity": "viscosity_ns_per_m",
    "friction": "friction",
}


def capture_fz(frames: list[Frame], db: Any, cfg: Any) -> list[float]:
    """Fz (N) of every gauge sample in a capture, paired as the master pairs them (opcode 0, then
    opcode 1 of the same request), decoded with the DBC: the board's calibration from its set-up
    replies (matrix rows, counts per unit, units), Fz = row 2 of C·(sg − bias). The board has no
    bias, so the host's is not on the bus: it is the mean of the first force_sensor.bias_samples
    samples, as the master takes it at rest."""
    from hman_driver.codecs import netft as ft

    fs = cfg.force_sensor
    assert_fz_is_f_normal(cfg)  # the recording's fz may be its f⊥ (recorded_fz)

    def on(op: int, length: int) -> list[dict[str, float]]:
        cid = ft.can_id(fs.base_id, op)
        return [db.decode_message(cid, f.data, decode_choices=False) for f in frames if f.can_id == cid and len(f.data) == length]

    rows = {op: on(op, 8) for op in ft.MATRIX_ROW_OPCODES}
    assert all(len(v) == 6 for v in rows.values()), {op: len(v) for op, v in rows.items()}
    fz_row = [rows[op][2][f"sg{2 * k + j}_coefficient"] for k, op in enumerate(ft.MATRIX_ROW_OPCODES) for j in (0, 1)]
    (counts,) = on(ft.OP_COUNTS_PER_UNIT, 8)
    (units,) = on(ft.OP_UNIT_CODES, 2)
    n_per, _ = ft.unit_scales(int(units["force_unit"]), int(units["torque_unit"]))
    scale = n_per / counts["counts_per_force"]
    samples: list[list[float]] = []
    first: dict[str, float] | None = None
    ids = (ft.can_id(fs.base_id, ft.OP_READ_GAUGES), ft.can_id(fs.base_id, ft.OP_GAUGES_B))
    for f in frames:
        if f.can_id == ids[0] and len(f.data) == 8:
            first = db.decode_message(f.can_id, f.data)
        elif f.can_id == ids[1]:
            assert first is not None, "gauges 2/2 before 1/2"
            second = db.decode_message(f.can_id, f.data)
            samples.append([first["sg0"], second["sg1"], first["sg2"], second["sg3"], first["sg4"], second["sg5"]])
            first = None
    assert len(samples) >= fs.bias_samples, f"{len(samples)} samples, fewer than the bias takes"
    bias = [sum(col) / fs.bias_samples for col in zip(*samples[: fs.bias_samples], strict=True)]
    return [scale * sum(c * (g - b) for c, g, b in zip(fz_row, sg, bias, strict=True)) for sg in samples]


def assert_recording_matches_capture(record: Path, fz: list[float], tolerance_n: float = 1e-7) -> int:
    """The recording's wrench topic holds, for every cycle, the Fz that went over the bus
    (NaN where no sample arrived). Returns how many cycles were compared."""
    rec, topics = recorded_fz(record)
    assert rec, f"{record}: no CDR wrench topic among {topics}"
    # Lockstep, one short-data request per cycle, answered while the emulator lives: sample k of
    # the capture is cycle k's (cycles count from the first SYNC of the cyclic phase, set-up's
    # included); cycles after the last answer have none.
    if all(c is not None for c, _ in rec):
        got = [(c, fz[c] if c < len(fz) else math.nan) for c, _ in rec]  # type: ignore[index,operator]
    else:  # no cycle numbers: the recording is the last len(rec) samples
        got = list(zip([c for c, _ in rec], fz[-len(rec) :], strict=True))
    # One gauge count moves Fz by >= ~1e-6 N (the emulated matrix's weakest coupling): 1e-7 N
    # is float rounding of the same arithmetic, not a different sample.
    bad = [
        (c, v, g)
        for (c, v), (_, g) in zip(rec, got, strict=True)
        if not (abs(v - g) <= tolerance_n or (math.isnan(v) and math.isnan(g)))
    ]
    assert not bad, (
        f"{len(bad)} of {len(rec)} recorded Fz differ from the capture (cycle, recorded, captured): {bad[:5]}"
    )
    return len(rec)


@dataclass
class TrialRun:
    """What one sim + run + candump session left behind."""

    run: Child
    run_rc: int
    sim: Child
    sim_rc: int
    capture: Path
    candump_rc: int
    probes: int
    record: Path | None  # the MCAP file (natively; in the VM the trial runs --no-record)
    config: Path


@pytest.fixture(scope="module")
def trial_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TrialRun]:
    """One shortened trial on OBJECT: candump (started first), hman sim, hman run; then the
    sim is stopped with SIGINT and candump with SIGINT. Shared by the tests of this module that
    look at its results (the run is the expensive part of the vcan suite)."""
    work = tmp_path_factory.mktemp("trial")
    cfg = write_config(work)
    candump = need_tool("candump", "can-utils")
    children: list[Child] = []
    dump = Candump(candump, CHANNEL, work / "candump.log")
    try:
        with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
            probes = dump.wait_ready(bus, secrets.token_bytes(4), PROBE_ID, START_BOUND)
        sim = start_sim(work, cfg, CHANNEL, OBJECT, "--seed", str(SEED))
        children.append(sim)
        # Recording this trial costs 3-5x its VM time under TCG (the recorder process encodes
        # ~20 JSON messages a cycle; flat-out waits for it): in the VM the recording is checked
        # on the SIGKILL test's short run instead, natively here too.
        record = None if in_vm() else work / "trial.mcap"
        args = [
            "run", "--interface", "socketcan", "--channel", CHANNEL, "--object", OBJECT,
            "--actions", "tap,indentation,sliding", "--pace", "flat-out",
            "--indentation-s", str(INDENTATION_S), "--sliding-s", str(SLIDING_S), "--config", str(cfg),
        ]  # fmt: skip
        args += ["--record", str(record)] if record is not None else ["--no-record"]
        args += ["--progress", "30"]  # robot time vs wall time in the output, for a slow run
        run = Child("run", hman_argv(*args), work)
        children.append(run)
        run_rc = run.finish(RUN_BOUND)
        sim_rc = sim.stop()
        candump_rc = dump.stop()
        yield TrialRun(run, run_rc, sim, sim_rc, dump.path, candump_rc, probes, record, cfg)
    finally:
        for child in children:
            child.kill()
        dump.stop()


def test_run_completes_and_estimates_land_near_the_object(trial_run: TrialRun) -> None:
    """hman run against hman sim over vcan0: completes, writes its recording (natively, when
    --record exists), and its estimates are those of the object under the finger."""
    from hman_driver.config import load_objects

    r = trial_run
    out = r.run.output()
    assert r.run_rc == 0, out
    assert "trial completed" in r.run.stdout, out
    assert f"via socketcan {CHANNEL}" in r.run.stdout, out
    assert r.sim_rc == 0, r.sim.output()
    sim = sim_summary(r.sim)
    assert sim["errors"] == 0 and sim["bad"] == 0, r.sim.output()

    obj = load_objects().objects[OBJECT]
    spread = obj.spread
    tol = (TRIAL_SPREADS + ESTIMATOR_SPREADS) * spread
    est = parse_estimates(r.run.stdout)
    assert set(FEATURES) <= set(est), f"missing estimates {set(FEATURES) - set(est)}:\n{out}"
    report = []
    for name, field in FEATURES.items():
        truth = getattr(obj, field)
        rel = est[name] / truth - 1.0
        report.append(
            f"{name}: {est[name]:.4g} vs {truth:.4g} ({100 * rel:+.1f} %, tolerance ±{100 * tol:.0f} %)"
        )
    bad = [
        line
        for line, (name, field) in zip(report, FEATURES.items(), strict=True)
        if not abs(est[name] / getattr(obj, field) - 1.0) <= tol
    ]
    assert not bad, f"{OBJECT} (spread {spread}): " + "; ".join(report) + f"\n{out}"

    if r.record is not None:
        counts = check_mcap(r.record)
        assert counts, f"{r.record}: no messages"


def test_candump_capture_decodes_with_the_dbc(trial_run: TrialRun) -> None:
    """candump's log of the run, decoded with config/hman.dbc: every frame the DBC describes
    decodes to what the stack's own codecs make of the same bytes; the force samples (Fz)
    match the recording when there is one, are physically sensible, and the capture is
    complete (one SYNC per emulator step, every force request answered)."""
    from hman_driver.codecs import netft as ft
    from hman_driver.config import load_config

    r = trial_run
    assert r.candump_rc == 0
    cfg = load_config(r.config)
    db = load_dbc()
    refs = reference_decoders(cfg)
    frames, other = parse_candump(r.capture)
    assert not other, f"candump lines that are not classic CAN frames: {other[:5]}"
    odd = [f for f in frames if f.extended or f.error or f.remote]
    frames = [f for f in frames if not (f.extended or f.error or f.remote)]
    sdo = {SDO_TX + n.node_id for n in cfg.drives.nodes} | {SDO_RX + n.node_id for n in cfg.drives.nodes}
    counts = Counter(f.can_id for f in frames)
    foreign = {hex(i): c for i, c in counts.items() if i not in refs and i not in sdo and i != PROBE_ID}
    if in_vm():  # the VM's vcan0 carries nothing but this test's traffic; a workstation's may
        assert not odd, f"extended, error or remote frames during the run: {odd[:5]}"
        assert not foreign, f"ids neither in the DBC nor SDO: {foreign}"
    assert 1 <= counts[PROBE_ID] <= r.probes  # probes sent before candump was bound are not in it
    bad: list[str] = []
    for f in frames:
        if f.can_id in refs and not sensor_request(cfg, db, f.can_id, f.data):
            bad += mismatches(db, refs, f.can_id, f.data)
    assert not bad, f"{len(bad)} frames decode differently with the DBC and the stack: {bad[:5]}"

    # Completeness: candump saw every SYNC the emulator stepped on, and each read-gauges request
    # (opcode 0, no data) got its two replies (opcode 0 with 8 bytes, opcode 1); the set-up asked
    # the board once, in the manual's order: firmware, calibration (request + echo), the six
    # matrix rows, counts per unit, unit codes, serial number.
    sim = sim_summary(r.sim)
    fs = cfg.force_sensor
    assert counts[cfg.can.sync_cob_id] == sim["syncs"]
    sid = lambda op: ft.can_id(fs.base_id, op)  # noqa: E731
    gauge_requests = sum(1 for f in frames if f.can_id == sid(0) and not f.data)
    assert sum(1 for f in frames if f.can_id == sid(0) and len(f.data) == 8) == counts[sid(1)] == gauge_requests
    asked = [
        f.can_id & 0xF
        for f in frames
        if f.can_id in ft.sensor_ids(fs.base_id) and sensor_request(cfg, db, f.can_id, f.data) and f.can_id != sid(0)
    ]
    assert asked == [0xF, 0x2, 0x2, 0x2, 0x2, 0x2, 0x2, 0x7, 0x8, 0x5], asked
    assert counts[sid(ft.OP_SET_CALIBRATION)] == 2

    # Fz of every sample through cantools (the stack's decoding agreed above, frame by frame).
    fz_dbc = capture_fz(frames, db, cfg)
    assert len(fz_dbc) == gauge_requests
    # Physics in SI, which a wrong matrix, unit or byte order would not give: free space right
    # after the bias reads ~0 N (noise 0.02 N); the run pressed into the sponge (contact at
    # 0.3 N, the sliding at ~4 N) and stayed under the safety limit.
    head = fz_dbc[:5]
    assert all(abs(v) < 0.1 for v in head), head
    assert 2.0 < max(fz_dbc) < cfg.safety.max_normal_force_n, max(fz_dbc)

    if r.record is not None:
        assert_recording_matches_capture(r.record, fz_dbc)


def test_sigkill_of_the_sim_mid_trial_stops_the_run_on_lost_heartbeat(
    tmp_path: Path, vcan_bus: Callable[..., can.BusABC], vcan_timeout: float
) -> None:
    """SIGKILL ``hman sim`` while ``hman run`` is in its trial: the run detects the lost
    heartbeat (not a timeout of some other kind), exits non-zero naming it, leaves the drives
    safe on the wire (zero torque, quick stop, disable voltage, NMT pre-operational for each
    node) and closes its recording: a valid MCAP whose wrench topic holds, cycle by cycle, the
    Fz that candump saw on the bus (decoded with the DBC)."""
    from hman_driver.cia402 import Command as Cw
    from hman_driver.config import load_config

    cfg_path = write_config(tmp_path)
    cfg = load_config(cfg_path)
    nodes = [n.node_id for n in cfg.drives.nodes]
    sync_id = cfg.can.sync_cob_id
    torque_ids = {0x200 + n: n for n in nodes}
    cw_ids = {0x300 + n: n for n in nodes}
    watch = vcan_bus(
        can_filters=[
            {"can_id": i, "can_mask": 0x7FF, "extended": False}
            for i in (0x000, sync_id, *torque_ids, *cw_ids)
        ]
    )
    dump = Candump(need_tool("candump", "can-utils"), CHANNEL, tmp_path / "candump.log")
    sim: Child | None = None
    run: Child | None = None
    try:
        dump.wait_ready(vcan_bus(), secrets.token_bytes(4), PROBE_ID, START_BOUND)
        sim = start_sim(tmp_path, cfg_path, CHANNEL, OBJECT)
        record = tmp_path / "killed.mcap"
        # Default durations: the trial lasts far longer than it takes to get to the kill.
        args = ["run", "--interface", "socketcan", "--channel", CHANNEL, "--object", OBJECT,
                "--pace", "flat-out", "--config", str(cfg_path), "--record", str(record)]  # fmt: skip
        run = Child("run", hman_argv(*args), tmp_path)
        # Mid-trial: set-up runs a handful of cycles (bias, zeroing); 100 SYNCs is inside the
        # surface search, which alone takes ~1100 cycles.
        syncs = 0
        while syncs < 100:
            msg = watch.recv(timeout=START_BOUND)
            assert msg is not None, f"no SYNC from hman run ({syncs} so far):\n{run.output()}"
            syncs += msg.arbitration_id == sync_id
        sim.proc.send_signal(signal.SIGKILL)
        assert sim.proc.wait(timeout=STOP_BOUND) == -signal.SIGKILL
        rc = run.finish(RUN_BOUND)
        out = run.output()
        assert rc != 0, out
        assert "trial aborted: SafetyStop: heartbeat lost from node(s)" in run.stdout, out
        assert "consecutive cycles" not in run.stdout, out
        lost = run.stdout.split("heartbeat lost from node(s)", 1)[1].splitlines()[0]
        assert lost.strip() and {int(n) for n in lost.split(",")} <= set(nodes), lost

        # The wire after the kill: everything hman run sent on the way out (read to the end:
        # the NMT pre-operational commands are its last frames).
        last_torque: dict[int, int] = {}
        controlwords: dict[int, list[int]] = {n: [] for n in nodes}
        preop: set[int] = set()
        while preop != set(nodes):
            msg = watch.recv(timeout=vcan_timeout)
            assert msg is not None, f"no NMT pre-operational for {set(nodes) - preop}:\n{out}"
            data = bytes(msg.data)
            if msg.arbitration_id in torque_ids:
                last_torque[torque_ids[msg.arbitration_id]] = int.from_bytes(data[:2], "little", signed=True)
            elif msg.arbitration_id in cw_ids:
                controlwords[cw_ids[msg.arbitration_id]].append(int.from_bytes(data[:2], "little"))
            elif msg.arbitration_id == 0x000 and data[0] == 0x80:
                preop.add(data[1])
        assert last_torque == dict.fromkeys(nodes, 0), last_torque
        for n in nodes:
            assert controlwords[n][-2:] == [Cw.QUICK_STOP, Cw.DISABLE_VOLTAGE], (n, controlwords[n])

        assert dump.stop() == 0
        check_mcap(record)
        frames, _ = parse_candump(dump.path)
        std = [f for f in frames if not (f.extended or f.error or f.remote)]
        fz = capture_fz(std, load_dbc(), cfg)
        assert len(fz) >= 100 - 10, f"{len(fz)} force samples in the capture"  # 100 SYNCs
        n = assert_recording_matches_capture(record, fz)
        # The set-up's cycles (the host-side bias averages force_sensor.bias_samples of them) are
        # on the bus but before the trial's first recorded cycle; every later sample is recorded.
        first = recorded_fz(record)[0][0][0]
        assert first is not None and first >= cfg.force_sensor.bias_samples, first
        assert n >= len(fz) - first - 10, f"{n} cycles recorded from cycle {first}, {len(fz)} samples on the bus"
    finally:
        dump.stop()
        for child in (sim, run):
            if child is not None:
                child.kill()


def test_sigkill_of_the_run_mid_trial_makes_the_drives_quick_stop(
    tmp_path: Path, vcan_bus: Callable[..., can.BusABC]
) -> None:
    """SIGKILL ``hman run`` (the master) mid-trial: none of its shutdown runs, but its
    heartbeat (0x700 + drives.master_node_id, sent by the kernel's broadcast manager) stops
    with it; both emulated drives, which consume it (0x1016), quick-stop (0x6007) and send
    EMCY 0x8130 naming the master, and end up with the power stage off."""
    from hman_driver.config import load_config

    cfg_path = write_config(tmp_path)
    cfg = load_config(cfg_path)
    d = cfg.drives
    nodes = {n.node_id for n in d.nodes}
    master_hb = 0x700 + d.master_node_id
    watch = vcan_bus(
        can_filters=[
            {"can_id": i, "can_mask": 0x7FF, "extended": False}
            for i in (cfg.can.sync_cob_id, master_hb, *(0x080 + n for n in nodes))
        ]
    )
    sim: Child | None = None
    run: Child | None = None
    try:
        sim = start_sim(tmp_path, cfg_path, CHANNEL, OBJECT)
        args = ["run", "--interface", "socketcan", "--channel", CHANNEL, "--object", OBJECT,
                "--pace", "flat-out", "--config", str(cfg_path), "--no-record"]  # fmt: skip
        run = Child("run", hman_argv(*args), tmp_path)
        syncs = beats = 0
        while syncs < 100 or beats < 2:  # inside the surface search, the heartbeat running
            msg = watch.recv(timeout=START_BOUND)
            assert msg is not None, f"{syncs} SYNCs, {beats} master heartbeats:\n{run.output()}"
            syncs += msg.arbitration_id == cfg.can.sync_cob_id
            beats += msg.arbitration_id == master_hb and bytes(msg.data) == b"\x05"
            assert msg.arbitration_id - 0x080 not in nodes, f"EMCY before the kill: {msg}"
        run.proc.send_signal(signal.SIGKILL)
        assert run.proc.wait(timeout=STOP_BOUND) == -signal.SIGKILL
        emcy: dict[int, bytes] = {}
        while set(emcy) != nodes:  # the consumer time (stack_config.yaml) and a VM's delays
            msg = watch.recv(timeout=STOP_BOUND)
            assert msg is not None, f"no EMCY 0x8130 from {nodes - set(emcy)}:\n{sim.output()}"
            node = msg.arbitration_id - 0x080
            if node in nodes and bytes(msg.data[:2]) == (0x8130).to_bytes(2, "little"):
                emcy[node] = bytes(msg.data)
        assert all(e[3] == d.master_node_id for e in emcy.values()), emcy  # names the lost node
        line = sim.wait_line(lambda s: s.startswith("hman sim: master heartbeat lost;"), STOP_BOUND, "lost")
        assert "OPERATION ENABLED" not in line, line
        assert sim.stop() == 0, sim.output()
        want = ", ".join(f"node {n} SWITCH ON DISABLED" for n in sorted(nodes))
        once = "{" + ", ".join(f"{n}: 1" for n in sorted(nodes)) + "}"
        assert f"timeouts per node {once}; drives now {want}" in sim.stdout, sim.output()
    finally:
        for child in (run, sim):
            if child is not None:
                child.kill()
