"""``hman check``: the preflight (nothing enabled, nothing moves; each problem with its fix;
exit 0 only when ready), or with ``--enable`` the bring-up test (drives enabled at zero torque)."""

from __future__ import annotations

import argparse
import sys
import time

from hman_driver.codecs.netft import status_conditions
from hman_driver.robot import Command, HMan

from .common import UsageError, add_bus_args, add_overlay_args, load, positive_int, target
from .run_cmd import add_fault_args, check_faults

CYCLES = 200  # zero-torque cycles of `hman check --enable`


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "check",
        help="preflight: enables nothing, moves nothing; each problem with its fix; exit 0 only when ready",
        description="Check the bus, each drive against its EDS and the config (identity, CST, the PDO "
        "mapping read back, heartbeat, NMT state), the force sensor (set-up, status bits, one sample), the "
        "bus load and the host's real-time set-up; print each problem with what to do about it. Nothing is "
        "enabled and no torque is sent (the drives' configuration is written by SDO and read back). Exit 0 "
        "only when everything is ready. --enable instead brings the drives up to OPERATION ENABLED and "
        "runs zero-torque cycles (the older bring-up test). Without --interface it runs against the "
        "built-in emulator.",
    )
    add_bus_args(p)
    add_overlay_args(p)
    p.add_argument(
        "--json",
        action="store_true",
        help='the preflight as one JSON object: {"ready", "problems": [{"what", "fix", "node"}], "nodes", '
        '"sensor", "bus", "host"}',
    )
    p.add_argument(
        "--preflight", action="store_true", help="the default (accepted for older scripts)"
    )
    p.add_argument(
        "--enable",
        action="store_true",
        help="ENABLES both drives (OPERATION ENABLED, zero torque) and runs --cycles cycles: the bring-up "
        "test, not the preflight",
    )
    p.add_argument(
        "--cycles",
        type=positive_int,
        default=None,
        help=f"zero-torque cycles with --enable (default {CYCLES})",
    )
    add_fault_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_faults(args, preflight=not args.enable)
    if args.enable and (args.json or args.preflight):
        raise UsageError("--enable is the bring-up test; --json and --preflight are the preflight's (give one)")
    if args.cycles is not None and not args.enable:
        raise UsageError("--cycles: the zero-torque cycles of --enable; the preflight runs none")
    cfg = load(args)
    if not args.enable:
        return run_preflight(args, cfg)
    return run_enable(args, cfg)


def run_enable(args: argparse.Namespace, cfg) -> int:  # type: ignore[no-untyped-def]
    """``hman check --enable``: the drives enabled at zero torque for ``--cycles`` cycles."""
    cycles = args.cycles or CYCLES
    with target(args, cfg) as tgt:
        print(f"hman check --enable: {tgt.description}: this ENABLES both drives (OPERATION ENABLED, zero torque)")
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
            for _ in range(cycles):
                robot.sync()
                last = robot.read(time.perf_counter() + 0.05)
                robot.write(Command())
                fresh += last.drives_fresh and last.force_fresh
            t_cycles = time.perf_counter() - t1
            lost = robot.lost_drives()
            states = robot.drive_states()
            print(report(robot, last, states, fresh, cycles, t_setup, t_cycles, lost))
            if injector is not None:
                print(f"faults injected: {injected(injector)}")
            ok = all(s.name == "OPERATION_ENABLED" for s in states) and fresh == cycles and not lost
    print("hman check: OK" if ok else "hman check: FAILED")
    return 0 if ok else 1


def injected(injector) -> str:  # type: ignore[no-untyped-def]
    """The faults an injector played, each with its cycle."""
    return ", ".join(f"{what} at cycle {c}" for c, what in injector.log) or "none (after the last cycle)"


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
    """``hman check [--json]``: nothing enabled, no torque sent; exit 0 only when ready."""
    import json

    from hman_driver.preflight import check_drives_and_sensor

    from ..host import check_can_interface, check_host
    from .common import is_real_bus

    real = is_real_bus(args)
    with target(args, cfg) as tgt, tgt.robot(args.config, dry_run=True) as robot:
        if not args.json:
            print(f"hman check: preflight via {tgt.description}: nothing is enabled, no torque is sent", flush=True)
        injector = None
        if args.fault and tgt.emulator is not None:
            from sim_backend.faults import install

            injector = install(tgt.emulator, args.fault, seed=args.seed or 0)
            injector.start_now()  # @0 faults act before the first frame of the preflight
        pf = check_drives_and_sensor(robot)
        pf.bus["target"] = tgt.description
    check_host(cfg, pf, strict=real)
    if args.interface == "socketcan":
        check_can_interface(cfg, args.channel, pf, strict=real)
    if injector is not None:  # on stderr: --json's stdout stays one JSON object
        print(f"hman check: faults injected: {injected(injector)}", file=sys.stderr)
    if args.json:
        print(json.dumps(pf.as_dict(), indent=1))
        return 0 if pf.ready else 1
    print("\n".join(preflight_lines(pf, strict=real)))
    for p in pf.problems:
        print(f"problem: {p.what}\n  fix: {p.fix}")
    print("hman check: ready" if pf.ready else f"hman check: NOT READY ({len(pf.problems)} problem(s))")
    return 0 if pf.ready else 1


def _node_lines(n: dict) -> list[str]:  # type: ignore[type-arg]
    """One node's line, then one per optional object its EDS lacks (skipped at set-up)."""
    return [_node_line(n)] + [f"  skipped: {s}" for s in n.get("skipped", ())]


def _node_line(n: dict) -> str:  # type: ignore[type-arg]
    head = f"node {n['node_id']} ({n['name']}): "
    if n.get("answering") is None:
        return head + "not checked (a send failed)"
    if not n["answering"]:
        return head + "does not answer"
    ident = n.get("identity", {})
    parts = [f"device type {n.get('device_type')}"]
    if ident:
        parts.append(", ".join(f"{k} {v}" for k, v in ident.items()))
    if "eds" in n:
        parts.append(f"EDS {n['eds']['file']} {'matches' if n.get('identity_matches_eds') else 'does NOT match'}")
    if "cst_supported" in n:
        parts.append("CST " + {True: "yes", False: "no", None: "not listed by the EDS"}[n["cst_supported"]])
    if "pdos" in n:
        parts.append(f"{len(n['pdos'])} PDOs read back")
    if "heartbeat_seen" in n:
        parts.append(f"heartbeat {'seen, NMT ' + str(n['nmt_state']) if n['heartbeat_seen'] else 'not seen'}")
    return head + "; ".join(parts)


def preflight_lines(pf, strict: bool) -> list[str]:  # type: ignore[no-untyped-def]
    """What the preflight found, a line per node, the sensor, the bus and the host."""
    lines = [line for n in pf.nodes.values() for line in _node_lines(n)]
    s = pf.sensor
    if "serial" in s:
        line = (
            f"{s['name']}: serial {s['serial']}, firmware {s['firmware']}, calibration slot {s['calibration_slot']}, "
            f"{s['counts_per_force']} counts/{s['force_unit']}, {s['counts_per_torque']} counts/{s['torque_unit']}"
        )
        if "status" in s:
            f, t = s["sample"]["force_n"], s["sample"]["torque_nm"]
            line += (
                f"; status {s['status']} ({', '.join(s['status_bits']) or 'ok'}); unbiased sample "
                f"F = ({', '.join(f'{v:+.3f}' for v in f)}) N, T = ({', '.join(f'{v:+.4f}' for v in t)}) N·m"
            )
        lines.append(line)
    b = pf.bus
    line = (
        f"bus: {b.get('bitrate_bit_per_s')} bit/s, the cycle needs {100 * b.get('load_worst_case', 0):.1f} % "
        f"worst case (loop.max_bus_load {100 * b.get('max_load', 0):.0f} %); frames rx {b.get('frames_rx')}, "
        f"from unknown ids {b.get('unknown_ids')}, CAN error frames {len(b.get('can_errors', []))}"
    )
    if "interface" in b:
        i = b["interface"]
        line += "; " + ", ".join(f"{k} {v}" for k, v in i.items())
    lines.append(line)
    h = pf.host
    lines.append(
        f"host: rtprio limit {h.get('rtprio_limit')}, memlock limit {h.get('memlock_limit')}, isolated CPUs "
        f"{h.get('isolated_cpus') or 'none'}, loop.cpu {h.get('loop_cpu')}, preemption {h.get('preemption')}"
        + ("" if strict else " (reported, not required off a real bus)")
    )
    return lines
