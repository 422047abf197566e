"""``hman bench …``: benchmarks that print their numbers."""

from __future__ import annotations

import argparse
import json
import sys
import time

from hman_driver.busload import cycle_budget
from hman_driver.config import load_config
from hman_driver.robot import Command

from .common import (
    UsageError,
    add_bus_args,
    add_config_args,
    check_output_dir,
    load,
    non_negative_int,
    positive_int,
    positive_seconds,
    target,
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks (bus budget, emulator+driver cycle rate, …)")
    bsub = p.add_subparsers(dest="bench", required=True, metavar="BENCH")
    b = bsub.add_parser("bus", help="bus load of one cycle for the configured rate and bit rate")
    add_config_args(b)
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=bench_bus)
    c = bsub.add_parser("cycle", help="emulator + driver cycles per second, flat out in lockstep")
    add_bus_args(c)
    c.add_argument("--cycles", type=positive_int, default=5000)
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=bench_cycle)
    e = bsub.add_parser("estimator", help="the paper's simulation through the whole stack (flat out)")
    e.add_argument("--scenario", required=True, metavar="FILE", help="e.g. config/scenarios/paper_stiff.yaml")
    e.add_argument("--seeds", type=positive_int, default=1)
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=bench_estimator)
    lp = bsub.add_parser("loop", help="loop timing at the real rate vs a bare sleep loop; DEKF cost")
    lp.add_argument("--duration", type=positive_seconds, default=60.0, help="seconds (default 60)")
    lp.add_argument(
        "--recorder",
        choices=["both", "on", "off"],
        default="both",
        help="run the trial without and with the MCAP recorder (default both: the difference is the recorder's cost)",
    )
    lp.add_argument("--json", action="store_true")
    lp.set_defaults(func=bench_loop)
    cp = bsub.add_parser(
        "campaign",
        help="one campaign trial: trial-s per wall-s, per-cycle cost by stage, decode time, MB/min",
    )
    add_config_args(cp)
    cp.add_argument("--object", default="sponge", help="object of config/objects.yaml (default: %(default)s)")
    cp.add_argument("--trial", type=int, default=0, help="trial index (default: %(default)s)")
    cp.add_argument("--seed", type=int, default=0, help="emulator seed (default: %(default)s)")
    cp.add_argument(
        "--record-in-process",
        action="store_true",
        help="record as `hman run --record-in-process` does: no recorder process, the file written by the loop's",
    )
    cp.add_argument("--json", action="store_true")
    cp.set_defaults(func=bench_campaign)
    fm = bsub.add_parser(
        "faults",
        help="the fault matrix: every fault kind injected into a trial on the emulator, and what came of it",
    )
    add_config_args(fm)
    fm.add_argument("--json", action="store_true")
    fm.set_defaults(func=bench_faults)
    sk = bsub.add_parser(
        "soak",
        help="recorded trials back to back, paced, each with a random fault injected and cleared "
        "(or none): the matrix's numbers over all of them, the loop's timing, resource drift",
    )
    add_config_args(sk)
    sk.add_argument(
        "--duration", type=positive_seconds, default=600.0, help="seconds of wall time (default 600)"
    )
    sk.add_argument("--seed", type=non_negative_int, default=0, help="the soak's and the emulator's seed")
    sk.add_argument("--out", metavar="DIR", help="keep every trial's recording here (default: a temp folder)")
    sk.add_argument("--keep", action="store_true", help="keep the temp folder of recordings (its path is printed)")
    sk.add_argument("--json", action="store_true")
    sk.set_defaults(func=bench_soak)


def bench_bus(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)  # not load(): an overloaded config is what this shows
    budget = cycle_budget(cfg)
    if args.json:
        print(
            json.dumps(
                {
                    "rate_hz": budget.rate_hz,
                    "bitrate": budget.bitrate,
                    "frames_per_cycle": budget.frames_per_cycle,
                    "bits_per_cycle": budget.bits_per_cycle,
                    "load": budget.load,
                    "load_nominal": budget.load_nominal,
                    "lines": [
                        {"what": ln.what, "frames": ln.frames_per_cycle, "dlc": ln.dlc, "bits": ln.bits}
                        for ln in budget.lines
                    ],
                }
            )
        )
    else:
        print(budget.table())
    return 0 if budget.load <= cfg.loop.max_bus_load else 1


def bench_cycle(args: argparse.Namespace) -> int:
    cfg = load(args)
    with (
        target(args, cfg) as tgt,
        tgt.robot(args.config) as robot,
    ):
        robot.setup()
        n = args.cycles
        complete = 0
        t0 = time.perf_counter()
        for _ in range(n):
            robot.sync()
            st = robot.read(time.perf_counter() + 0.05)
            robot.write(Command(0.0, 0.0))
            complete += st.drives_fresh and st.force_fresh
        dt = time.perf_counter() - t0
    result = {
        "cycles": n,
        "complete": complete,
        "seconds": dt,
        "cycles_per_s": n / dt,
        "us_per_cycle": 1e6 * dt / n,
        "target": tgt.description,
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"emulator + driver, lockstep, flat out on {tgt.description}: {n} cycles in {dt:.3f} s = "
            f"{n / dt:.0f} cycles/s ({1e6 * dt / n:.0f} µs per cycle), {complete} complete"
        )
    return 0 if complete == n else 1


def bench_estimator(args: argparse.Namespace) -> int:
    from ..bench import estimator

    r = estimator.bench(args.scenario, args.seeds)
    print(json.dumps(r) if args.json else estimator.table(r))
    return 0


def bench_loop(args: argparse.Namespace) -> int:
    from ..bench import loop

    r = loop.bench(args.duration, args.recorder)
    print(json.dumps(r) if args.json else loop.table(r))
    rec = r.get("recorder") or {}
    return 0 if r["status"] == "completed" and not rec.get("dropped") and not rec.get("error") else 1


def bench_faults(args: argparse.Namespace) -> int:
    """Exit 0 when every row was detected, reached the safe state within 3 cycles (stopping rows)
    and lost no recorded sample; 1 otherwise (the table says which)."""
    from .. import fault_matrix

    rows = fault_matrix.run_matrix(config=args.config)
    print(json.dumps(fault_matrix.as_json(rows)) if args.json else fault_matrix.table(rows))
    return 0 if all(fault_matrix.meets_goal(r) for r in rows) else 1


def bench_soak(args: argparse.Namespace) -> int:
    """Exit 0 when every trial did what it must (docs/faults.md, "Soak"), 1 if one failed, 130
    after a Ctrl-C (the summary of the trials until then is printed)."""
    from ..bench import soak

    if args.out is not None:
        out = check_output_dir(args.out, "--out")
        old = sorted(out.glob("soak-*.mcap")) if out.is_dir() else []
        if old:
            raise UsageError(
                f"--out {args.out}: holds recordings of an earlier soak ({old[0].name}, …): "
                "refusing to mix or overwrite them; give an empty or new folder"
            )
    if args.duration < soak.FIRST_ESTIMATE_S:
        raise UsageError(f"--duration {args.duration:g}: expected at least {soak.FIRST_ESTIMATE_S:g} s (one trial)")
    load(args)  # a bad --config is one line before anything runs
    with soak.out_dir(args.out, args.keep) as out:
        say = None if args.json else (lambda line: print(line, flush=True))
        result = soak.run_soak(args.duration, seed=args.seed, out=out, config=args.config, say=say)
        s = soak.summary(result)
        print(json.dumps(s) if args.json else soak.table(s))
        if args.out is None and args.keep and not args.json:
            print(f"recordings kept in {out}")
    if result.interrupted:
        return 130
    return 1 if result.failures or not result.trials else 0


def bench_campaign(args: argparse.Namespace) -> int:
    from hman_driver.config import load_objects

    from ..bench import campaign

    known = load_objects().objects
    if args.object not in known:
        print(
            f"hman bench campaign: --object {args.object!r} is not in config/objects.yaml; known: "
            f"{', '.join(sorted(known))}",
            file=sys.stderr,
        )
        return 2
    r = campaign.bench(args.object, args.trial, args.seed, args.config, in_process=args.record_in_process)
    print(json.dumps(r) if args.json else campaign.table(r))
    return 0 if r["recorded"]["status"] == "completed" else 1
