"""``hman check``: bring the robot (or the built-in emulator) up and print a status table."""

from __future__ import annotations

import argparse
import time

from hman_driver.codecs.netft import status_conditions
from hman_driver.robot import Command, HMan

from .common import add_bus_args, add_overlay_args, load, positive_int, target
from .run_cmd import add_fault_args, check_faults


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "check",
        help="enable both drives, set up, bias and read the force sensor, print a status table",
        description="Configure both drives over CANopen (PDO mapping, CST mode), bring them to "
        "OPERATION ENABLED, read the force sensor's calibration, serial and firmware, bias and read it, run a few zero-torque cycles and print "
        "the status. Without --interface it runs against the built-in emulator.",
    )
    add_bus_args(p)
    add_overlay_args(p)
    p.add_argument("--cycles", type=positive_int, default=200, help="zero-torque cycles to run (default 200)")
    p.add_argument(
        "--preflight",
        action="store_true",
        help="enable nothing, move nothing: check the bus, each drive against its EDS and the config, the "
        "sensor and the host; print each problem with its fix; exit 0 only when ready",
    )
    p.add_argument(
        "--json", action="store_true", help="the preflight as one JSON object (implies --preflight)"
    )
    add_fault_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_faults(args)
    cfg = load(args)
    if args.preflight or args.json:
        return run_preflight(args, cfg)
    with target(args, cfg) as tgt:
        print(f"hman check: {tgt.description}")
        with tgt.robot(args.config) as robot:
            t0 = time.perf_counter()
            robot.setup()
            t_setup = time.perf_counter() - t0
            injector = None
            if args.fault and tgt.emulator is not None:
                from sim_backend.faults import install

                injector = install(tgt.emulator, args.fault, seed=args.seed or 0)
                injector.arm()  # @T counts from the first of the zero-torque cycles
            last = None
            fresh = 0
            t1 = time.perf_counter()
            for _ in range(args.cycles):
                robot.sync()
                last = robot.read(time.perf_counter() + 0.05)
                robot.write(Command())
                fresh += last.drives_fresh and last.force_fresh
            t_cycles = time.perf_counter() - t1
            lost = robot.lost_drives()
            states = robot.drive_states()
            print(report(robot, last, states, fresh, args.cycles, t_setup, t_cycles, lost))
            if injector is not None:
                done = (
                    ", ".join(f"{what} at cycle {c}" for c, what in injector.log)
                    or "none (after the last cycle)"
                )
                print(f"faults injected: {done}")
            ok = all(s.name == "OPERATION_ENABLED" for s in states) and fresh == args.cycles and not lost
    print("hman check: OK" if ok else "hman check: FAILED")
    return 0 if ok else 1


def report(robot: HMan, st, states, fresh: int, cycles: int, t_setup: float, t_cycles: float, lost) -> str:  # type: ignore[no-untyped-def]
    lines = [
        "",
        f"{'drive':8s} {'node':>4s} {'402 state':20s} {'statusword':>10s} {'q (rad)':>10s} {'τ (N·m)':>9s}",
    ]
    for i, node in enumerate(robot.cfg.drives.nodes):
        lines.append(
            f"{node.name:8s} {node.node_id:4d} {states[i].value:20s} 0x{st.statusword[i]:04X}     "
            f"{st.q[i]:10.5f} {st.torque[i]:9.4f}"
        )
    lines.append("")
    for drive in robot.drives:  # what configure() read from each drive and what its EDS lacked
        lines += drive.describe()
    w = st.wrench
    ft = robot.netft
    lines.append("")
    lines.append(f"{ft.name()}:")
    if ft.info is not None:
        lines += [f"  {line}" for line in ft.info.lines()]
    if w is None:
        lines.append("  no sample in the last cycle")
    else:
        cond = ", ".join(status_conditions(w.status)) or "ok"
        sg = ", ".join(f"{g:+d}" for g in ft.last_gauges or ())
        lines.append(f"  gauges sg0..sg5 = ({sg}) counts, status 0x{w.status:04X} ({cond})")
        lines.append(
            f"  wrench C·(sg − bias): F = ({w.fx:+.3f}, {w.fy:+.3f}, {w.fz:+.3f}) N, "
            f"T = ({w.tx:+.4f}, {w.ty:+.4f}, {w.tz:+.4f}) N·m; sample {w.sample}, gaps {ft.stats.gaps}"
        )
    lines.append(
        f"finger: x⊥ = {st.x_normal:+.6f} m, x∥ = {st.x_tangential:+.6f} m, f⊥ = {st.force_normal:+.3f} N"
    )
    s = robot.stats
    lines.append(
        f"cycles: {fresh}/{cycles} complete, {cycles / t_cycles:.0f} cycles/s unpaced; set-up {t_setup:.2f} s; "
        f"frames rx {s.frames_rx} tx {s.frames_tx}, unknown ids {s.unknown_id}, bad lengths {sum(s.bad_length.values())}"
    )
    lines.append(
        f"heartbeat: {'lost ' + str(lost) if lost else 'all drives alive'}; events: {len(robot.events)}"
    )
    d = robot.cfg.drives
    if d.master_heartbeat_ms > 0:  # written by confirmed SDO at set-up (0x1016, 0x6007)
        lines.append(
            f"master heartbeat: 0x{0x700 + d.master_node_id:03X} every {d.master_heartbeat_ms} ms; the drives "
            f"{d.abort_connection.replace('_', ' ')} after {d.master_heartbeat_timeout_ms} ms without it"
        )
    else:
        lines.append(
            "master heartbeat: off (drives.master_heartbeat_ms = 0): the drives do not watch the master"
        )
    for _t, kind, text in robot.events[-5:]:
        lines.append(f"  {kind}: {text}")
    lines.append(f"bus budget: {100 * robot.budget.load:.1f} % worst case at {robot.cfg.loop.rate_hz:g} Hz")
    return "\n".join(lines)


def run_preflight(args: argparse.Namespace, cfg) -> int:  # type: ignore[no-untyped-def]
    """``hman check --preflight [--json]``: nothing enabled; exit 0 only when ready."""
    import json

    from hman_driver.preflight import check_drives_and_sensor

    from ..host import check_can_interface, check_host
    from .common import is_real_bus

    real = is_real_bus(args)
    with target(args, cfg) as tgt, tgt.robot(args.config, dry_run=True) as robot:
        pf = check_drives_and_sensor(robot)
        pf.bus["target"] = tgt.description
    check_host(cfg, pf, strict=real)
    if args.interface == "socketcan":
        check_can_interface(cfg, args.channel, pf, strict=real)
    if args.json:
        print(json.dumps(pf.as_dict(), indent=1))
    else:
        for p in pf.problems:
            print(f"problem: {p.what}\n  fix: {p.fix}")
        print("hman check: ready" if pf.ready else f"hman check: NOT READY ({len(pf.problems)} problem(s))")
    return 0 if pf.ready else 1
