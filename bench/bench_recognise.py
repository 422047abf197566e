"""What `hman recognise` of a paper-size data set costs, projected from what is on disk.

    .venv/bin/python bench/bench_recognise.py CAMPAIGN_DIR [--full FILE.mcap] [--rows 500]
        [--repeats 100] [--gmm-repeats 40] [--jobs 2] [--json]

There is rarely a 500-trial campaign at hand, so the two parts are measured apart:

1. decoding: ``report.trial_row`` (load + features) of every recording in CAMPAIGN_DIR and of
   ``--full`` (a full-length trial, e.g. `hman run --pace flat-out --record`), CPU seconds each,
   scaled by robot time (the decode cost is per cycle);
2. the analysis: ``report.evaluate`` with the given repetitions on a table of ``--rows`` rows made
   by repeating CAMPAIGN_DIR's real feature rows (with 1 % noise: the same objects, classes and
   feature scales, so the CV and GMM do the same work per row as on a real data set).

It prints the projection for ``--rows`` full-length trials on ``--jobs`` cores with the
arithmetic. CPU times (this process and its worker processes), not wall times, are what the
projection uses: on a shared machine wall time says more about the neighbours.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _cpu() -> float:
    """CPU seconds of this process and of its finished worker processes."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def decode_cost(paths: list[Path]) -> list[tuple[Path, float, float]]:
    """(path, robot seconds, CPU seconds of load + features) per recording (one process)."""
    from recognition import report
    from recognition.recording import load

    out = []
    report.trial_row(paths[0])  # imports, the objects.yaml parse: once per worker in real use
    for p in paths:
        c0 = time.process_time()
        report.trial_row(p)
        cpu = time.process_time() - c0
        rec = load(p, columns=("t",))
        out.append((p, float(rec["t"][-1] - rec["t"][0]) if len(rec) else 0.0, cpu))
    return out


def resampled_table(folder: Path, rows: int, seed: int = 0):  # type: ignore[no-untyped-def]
    from recognition import report

    base = report.build_table(folder, jobs=1, cache=False)
    k = math.ceil(rows / len(base.objects))
    idx = np.tile(np.arange(len(base.objects)), k)[:rows]
    rng = np.random.default_rng(seed)
    X = base.X[idx] * (1.0 + 0.01 * rng.standard_normal((rows, base.X.shape[1])))
    objs = [base.objects[i] for i in idx]
    return base, report.FeatureTable(objs, [base.groups[i] for i in idx], list(range(rows)), [""] * rows, X)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("campaign", type=Path)
    p.add_argument("--full", type=Path, help="a full-length trial's recording (the decode cost per robot second)")
    p.add_argument("--rows", type=int, default=500)
    p.add_argument("--repeats", type=int, default=100)
    p.add_argument("--gmm-repeats", type=int, default=40)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--full-robot-s", type=float, default=None, help="robot seconds of a full trial (default: --full's)")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    from recognition import dataset, report

    paths = dataset.recordings(a.campaign)
    dec = decode_cost(paths + ([a.full] if a.full else []))
    camp = dec[: len(paths)]
    per_robot_s = sum(c for _, _, c in camp) / max(1e-9, sum(r for _, r, _ in camp))
    full_s = a.full_robot_s or (dec[-1][1] if a.full else 28.7)
    full_cpu = dec[-1][2] if a.full else per_robot_s * full_s
    base, table = resampled_table(a.campaign, a.rows)
    c0, w0 = _cpu(), time.perf_counter()
    report.evaluate(table, repeats=a.repeats, gmm_repeats=a.gmm_repeats, jobs=a.jobs)
    eval_cpu, eval_wall = _cpu() - c0, time.perf_counter() - w0
    decode_total = a.rows * full_cpu
    projected = decode_total / a.jobs + eval_cpu / a.jobs
    r = {
        "campaign_recordings": len(paths),
        "campaign_cpu_s_per_recording": sum(c for _, _, c in camp) / max(1, len(camp)),
        "campaign_robot_s_per_recording": sum(rr for _, rr, _ in camp) / max(1, len(camp)),
        "decode_cpu_s_per_robot_s": per_robot_s,
        "full_trial_robot_s": full_s,
        "full_trial_decode_cpu_s": full_cpu,
        "rows": a.rows,
        "objects": len(set(table.objects)),
        "repeats": a.repeats,
        "gmm_repeats": a.gmm_repeats,
        "jobs": a.jobs,
        "evaluate_cpu_s": eval_cpu,
        "evaluate_wall_s": eval_wall,
        "projected_wall_s": projected,
    }
    if a.json:
        print(json.dumps(r))
        return 0
    print(
        f"decode: {len(paths)} recordings of {a.campaign}: {r['campaign_cpu_s_per_recording']:.3f} s CPU each "
        f"({r['campaign_robot_s_per_recording']:.1f} s of robot time) = {per_robot_s * 1e3:.2f} ms CPU per robot second"
    )
    src = f"{a.full} (measured)" if a.full else "scaled from the campaign"
    print(f"  a full-length trial ({full_s:.1f} s of robot time): {full_cpu:.3f} s CPU, {src}")
    print(
        f"analysis: evaluate of {a.rows} rows ({len(base.objects)} real rows repeated, {r['objects']} objects), "
        f"--repeats {a.repeats} --gmm-repeats {a.gmm_repeats}, {a.jobs} processes: {eval_cpu:.1f} s CPU "
        f"({eval_wall:.1f} s wall on this machine as it is)"
    )
    print(
        f"projection for {a.rows} full-length trials on {a.jobs} free cores: decode {a.rows} × {full_cpu:.3f} s / "
        f"{a.jobs} = {decode_total / a.jobs:.1f} s + analysis {eval_cpu:.1f} s / {a.jobs} = {eval_cpu / a.jobs:.1f} s "
        f"→ {projected:.0f} s (target ≤ 120 s; process start-up and the report's output not included)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
