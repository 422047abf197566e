"""Mechanical-feature accuracy on every library object: one whole trial (surface search, tap,
indentation, sliding) per object and seed, through the whole stack, exactly as ``hman run
--object NAME --pace flat-out --no-record --seed S`` makes it (``realtime.cli.run_cmd.run_trial``).

    python bench/bench_objects.py [--indentation-s S] [--seeds N] [--objects a,b,...] [--jobs J]
                                  [--set KEY=VALUE ...]

Truth is the trial's drawn object (``emu.surface``); each cell is the relative error of the
estimate (κ = stiffness, d = viscosity, μ = friction, ψ = restitution) in %, one value per seed.
The summary lines give the worst |error| per feature over the hard and the soft objects.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

FEATURES = (("stiffness", "κ"), ("viscosity", "d"), ("friction", "μ"), ("restitution", "ψ"))


def overrides(indentation_s: float | None, sets: list[str]) -> dict:
    """Config overrides: the indentation duration and ``--set a.b.c=VALUE`` (VALUE read as YAML)."""
    import yaml

    ov: dict = {}
    if indentation_s is not None:
        ov = {"actions": {"indentation": {"duration_s": indentation_s}}}
    for item in sets:
        path, sep, value = item.partition("=")
        if not sep or not path:
            raise SystemExit(f"bench_objects: --set {item!r}: expected KEY=VALUE, e.g. loop.spin_s=0.0004")
        node = ov
        *parents, leaf = path.split(".")
        for k in parents:
            node = node.setdefault(k, {})
        node[leaf] = yaml.safe_load(value)
    return ov


def run_one(name: str, seed: int, ov: dict, config: str | None) -> dict:
    """One trial on ``name`` with emulator seed ``seed``: the relative errors by feature."""
    from realtime.cli.common import load
    from realtime.cli.run_cmd import run_trial

    args = argparse.Namespace(
        config=config, interface=None, channel=None, object=name, seed=seed, trial=0,
        pace="flat-out", no_record=True, record=None, progress=None,
    )  # fmt: skip
    cfg = load(args, ov)
    done = run_trial(args, cfg, ["tap", "indentation", "sliding"], say=None)
    res, truth = done.result, done.truth or {}
    err: dict[str, float] = {}
    for key, _ in FEATURES:
        v, t = res.estimates.get(key), truth.get(key)
        err[key] = 100.0 * (v - t) / t if v is not None and t else math.nan
    return {"name": name, "seed": seed, "status": res.status, "reason": res.reason, "err": err}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--indentation-s", type=float, help="actions.indentation.duration_s (default: config)")
    ap.add_argument("--seeds", type=int, default=1, help="emulator seeds 0..N-1 (default 1)")
    ap.add_argument("--objects", help="comma-separated subset (default: all of config/objects.yaml)")
    ap.add_argument("--jobs", type=int, default=1, help="parallel trials (default 1)")
    ap.add_argument("--config", help="stack config (default: config/hman.yaml)")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override, e.g. actions.indentation.force_frequency_kappa_n_per_m=0 (repeatable)",
    )
    a = ap.parse_args(argv)

    from hman_driver.config import load_objects

    lib = load_objects().objects
    names = a.objects.split(",") if a.objects else list(lib)
    groups = {n: lib[n].group for n in names}
    ov = overrides(a.indentation_s, a.set)
    tasks = [(n, s, ov, a.config) for n in names for s in range(a.seeds)]
    t0 = time.perf_counter()
    if a.jobs > 1:
        with ProcessPoolExecutor(a.jobs) as ex:
            rows = list(ex.map(run_one, *zip(*tasks, strict=True)))
    else:
        rows = [run_one(*t) for t in tasks]
    wall = time.perf_counter() - t0

    by = {(r["name"], r["seed"]): r for r in rows}
    dur = f"{a.indentation_s:g} s" if a.indentation_s is not None else "config default"
    extra = f" ({', '.join(a.set)})" if a.set else ""
    print(
        f"indentation {dur}{extra}, seeds 0..{a.seeds - 1}, {len(rows)} trials in {wall:.0f} s; error in % (per seed)"
    )
    head = " | ".join(f"{sym} err %" for _, sym in FEATURES)
    print(f"| object | group | {head} |")
    print("|---|---|" + "---|" * len(FEATURES))
    worst: dict[tuple[str, str], float] = {}
    for n in names:
        cells = []
        for key, _ in FEATURES:
            vals = [by[(n, s)]["err"][key] for s in range(a.seeds)]
            for v in vals:
                k = (groups[n], key)
                worst[k] = max(worst.get(k, 0.0), abs(v) if math.isfinite(v) else math.inf)
            cells.append(" / ".join(f"{v:+.2f}" for v in vals))
        print(f"| {n} | {groups[n]} | " + " | ".join(cells) + " |")
    for g in ("hard", "soft"):
        if any(groups[n] == g for n in names):
            print(
                f"worst |err| {g}: "
                + ", ".join(f"{sym} {worst.get((g, key), math.nan):.2f} %" for key, sym in FEATURES)
            )
    bad = [r for r in rows if r["status"] != "completed"]
    for r in bad:
        print(f"{r['name']} seed {r['seed']}: {r['status']}: {r['reason']}")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
