"""Recording cost and size: one flat-out trial with and without the recorder, then loading it.

    .venv/bin/python bench/bench_recording.py [--object sponge] [--actions tap,indentation,sliding]
        [--loads 5] [--json]

Prints, for the same trial recorded and not recorded: the loop's compute per cycle (median, the
loop thread's own timing), the loop process's CPU time per cycle, the recorder process's CPU
time per cycle (its rusage as a waited-for child), the file's size in MB and MB per minute of
robot time, its message count, and the CPU and wall time of ``load()`` (the recognition path)
per 30 s of robot time. CPU times, not wall times, are the numbers to compare on a shared
machine.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def one_trial(obj: str, actions: str, record: Path | None) -> dict:
    """One ``hman run --pace flat-out`` in this process; CPU of this process and of the recorder."""
    from realtime.cli import build_parser
    from realtime.cli.common import load
    from realtime.cli.run_cmd import overrides_from, parse_actions, run_trial

    argv = ["run", "--object", obj, "--actions", actions, "--pace", "flat-out"]
    argv += ["--record", str(record)] if record is not None else ["--no-record"]
    args = build_parser("run").parse_args(argv)
    cfg = load(args, overrides_from(args))
    c0, k0, w0 = time.process_time(), _children_cpu(), time.perf_counter()
    done = run_trial(args, cfg, parse_actions(args.actions), status=None, say=None)
    cpu, kids, wall = time.process_time() - c0, _children_cpu() - k0, time.perf_counter() - w0
    n = done.result.timing.cycles
    out = {
        "cycles": n,
        "robot_s": n * cfg.period_s,
        "wall_s": round(wall, 3),
        "loop_compute_median_us": round(done.result.timing.compute_us.median, 1),
        "loop_process_cpu_us_per_cycle": round(cpu / n * 1e6, 1),
        "recorder_process_cpu_us_per_cycle": round(kids / n * 1e6, 1),
    }
    if record is not None:
        out["status"] = done.result.status
        out["bytes"] = record.stat().st_size
    return out


def handoff_cpu(cycles: int = 20_000) -> float:
    """The loop thread's CPU per cycle for the hand-off alone (8 frames, the record, the trial
    sink's poll), into a pipe a ``cat`` process drains: µs."""
    import os
    import subprocess

    from realtime.record import COLUMNS
    from recognition.recording.handoff import HandoffBuffer
    from recognition.recording.sinks import TrialSink

    r, w = os.pipe()
    cat = subprocess.Popen(["cat"], stdin=r, stdout=subprocess.DEVNULL)
    os.close(r)
    os.set_blocking(w, False)
    buf = HandoffBuffer(w, len(COLUMNS), blocking=True)
    sink = TrialSink(buf, [])
    row = tuple(float(i) for i in range(len(COLUMNS)))
    data = bytes(range(8))
    c0 = time.thread_time()
    for _ in range(cycles):
        for _ in range(8):
            buf.frame(1.7e9, 0x181, data, True)
        buf.cycle(3, row)
        sink.poll()
        buf.cycle_done()
    dt = time.thread_time() - c0
    buf.flush()
    os.close(w)
    cat.wait()
    return round(dt / cycles * 1e6, 2)


def load_cost(path: Path, repeats: int) -> dict:
    from mcap.reader import make_reader

    from recognition.recording import load

    with path.open("rb") as f:
        stats = make_reader(f).get_summary().statistics
    cpu, wall = [], []
    rec = None
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        rec = load(path)
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    assert rec is not None
    robot_s = len(rec) * rec.period_s
    scale = 30.0 / robot_s
    return {
        "messages": stats.message_count,
        "load_cpu_s_per_30s": round(min(cpu) * scale, 4),
        "load_wall_s_per_30s": round(min(wall) * scale, 4),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--object", default="sponge")
    p.add_argument("--actions", default="tap,indentation,sliding")
    p.add_argument("--loads", type=int, default=5, help="load() repeats (the best is reported)")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    if a.loads < 1:
        p.error("--loads must be at least 1")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{a.object}.mcap"
        off = one_trial(a.object, a.actions, None)
        on = one_trial(a.object, a.actions, path)
        on["mb"] = round(on["bytes"] / 1e6, 2)
        on["mb_per_min"] = round(on["bytes"] / 1e6 / (on["robot_s"] / 60.0), 2)
        on.update(load_cost(path, a.loads))
    on["handoff_loop_thread_cpu_us_per_cycle"] = handoff_cpu()
    res = {"no_record": off, "record": on}
    if a.json:
        print(json.dumps(res))
        return 0
    print(f"trial: {a.object}, {a.actions}, flat out, {on['cycles']} cycles ({on['robot_s']:.1f} s robot time)")
    for k in ("loop_compute_median_us", "loop_process_cpu_us_per_cycle", "recorder_process_cpu_us_per_cycle"):
        print(f"  {k:36s} no-record {off[k]:8.1f}   record {on[k]:8.1f}")
    print(f"  hand-off alone on the loop thread: {on['handoff_loop_thread_cpu_us_per_cycle']} us CPU per cycle")
    print(f"  file: {on['mb']} MB, {on['mb_per_min']} MB/min of robot time, {on['messages']} messages")
    print(
        f"  load(): {on['load_cpu_s_per_30s']} s CPU, {on['load_wall_s_per_30s']} s wall per 30 s trial "
        f"(best of {a.loads})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
