"""``hman bench loop``: the whole stack paced at the loop rate on the emulator, beside a bare
``time.sleep``-to-deadline loop measured in the same run, plus the DEKF's cost per step beside a
straightforward filterpy implementation."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from hman_driver.config import load_scenario
from hman_driver.robot import HMan
from recognition.recording import Recorder, recorder_priority

from ..actions.trajectory import Trajectory
from ..clock import sleep_reference
from ..record import COLUMNS
from ..stats import Quantiles
from ..trial import Trial, dekf_params


def reference_loop(period: float, cycles: int) -> dict:
    lat, overruns = sleep_reference(period, cycles)
    arr = np.asarray(lat)
    return {
        "lateness_us": Quantiles.of_us(arr).__dict__,
        "overruns": overruns,
        "late_500us": int((arr > 500e-6).sum()),
    }


def stack_loop(duration_s: float, scenario: str = "paper_stiff", record: Path | None = None) -> dict:
    """The stack on the built-in emulator (in-process virtual bus), paced in real time; with
    ``record`` the trial is recorded to that MCAP file as ``hman run`` does."""
    from sim_backend import inline_emulator
    from sim_backend.physics import SurfaceParams

    sc, cfg = load_scenario(scenario)
    s = sc.surface
    surface = SurfaceParams(-s.rest_force / s.stiffness, s.stiffness, s.viscosity, s.friction, s.restitution)
    # The emulator answers inline in the loop's thread, as hardware answers within microseconds;
    # its compute time is part of the measured compute time.
    emu_bus, _emu = inline_emulator(cfg, surface, bilateral=True)
    rec = (
        Recorder(
            record,
            columns=COLUMNS,
            metadata={"object": scenario, "pace": "realtime"},
            loop_cpu=cfg.loop.cpu,
            rt_priority=recorder_priority(cfg),
        )
        if record
        else None
    )
    try:
        with HMan(cfg, bus=emu_bus) as robot:
            robot.setup(bias=False, zero=False)
            trial = Trial(
                robot,
                cfg,
                # back and forth over 0.2 m: the paper's r∥ = v t leaves the workspace after 50 s
                [Trajectory(sc.trajectory, duration_s, turn_after_m=0.2)],
                pace="realtime",
                search_surface=False,
                on_cycle=rec.on_cycle if rec else None,
            )
            if rec is not None:
                rec.start().begin(robot, trial)
            result = trial.run()
            if rec is not None:
                rec.detach()
    finally:
        emu_bus.shutdown()
        report = rec.finish(result) if rec is not None else None
    tm = result.timing
    extra = {}
    if report is not None:
        extra["recorder"] = {
            "bytes": report.bytes,
            "duration_s": report.duration_s,
            "mb_per_min": report.mb_per_min,
            "dropped": report.dropped,
            "missing": report.missing,
            "backlog_max": report.counts.get("backlog_max", 0),
            "counts": report.counts,
            "error": report.error,
            "affinity": report.affinity,
        }
    return {
        **extra,
        "rate_hz": tm.rate_hz,
        "cycles": tm.cycles,
        "lateness_us": tm.lateness_us.__dict__,
        "compute_us": tm.compute_us.__dict__,
        "overruns": tm.overruns,
        "late_500us": tm.late_500us,
        "skipped": tm.skipped,
        "status": result.status,
        "reason": result.reason,
        "rt": result.rt,
    }, cfg


def dekf_cost(cfg, steps: int = 20000) -> dict:  # type: ignore[no-untyped-def]
    """Median µs per DEKF step (both estimators) for the fast filter and the filterpy reference,
    on the same synthetic contact data."""
    from estimation import DualEKF
    from estimation.reference import FilterpyDualEKF

    params = dekf_params(cfg)
    rng = np.random.default_rng(0)
    t = np.arange(steps) * params.dt
    xn = 0.002 + 0.01 * np.sin(15 * t)
    xt = 0.01 * t
    f = 1.0 + 1000.0 * xn + rng.normal(0, 0.02, steps)
    out = {}
    for name, cls, n in (("fast", DualEKF, steps), ("filterpy", FilterpyDualEKF, min(steps, 4000))):
        filt = cls(params)
        times = np.empty(n)
        perf = time.perf_counter
        for k in range(n):
            t0 = perf()
            filt.step(0.5, 0.2, float(xn[k]), float(xt[k]), float(f[k]), True)
            times[k] = perf() - t0
        out[name] = {
            "median_us": float(np.median(times) * 1e6),
            "p99_us": float(np.percentile(times, 99) * 1e6),
        }
    return out


def bench(duration_s: float = 60.0, recorder: str = "both") -> dict:
    """``recorder``: "off", "on" or "both" (the same trial without, then with the recorder)."""
    runs: dict[str, dict] = {}
    cfg = None
    for mode in ("off", "on") if recorder == "both" else (recorder,):
        if mode == "on":
            with tempfile.TemporaryDirectory(prefix="hman-bench-") as tmp:
                runs[mode], cfg = stack_loop(duration_s, record=Path(tmp) / "bench.mcap")
        else:
            runs[mode], cfg = stack_loop(duration_s)
    stack = dict(runs.get("off") or runs["on"])
    stack["runs"] = runs
    stack["status"] = "completed" if all(r["status"] == "completed" for r in runs.values()) else "aborted"
    if "on" in runs:
        stack["recorder"] = runs["on"]["recorder"]
        if "off" in runs:
            stack["recorder"]["p99_lateness_delta_us"] = (
                runs["on"]["lateness_us"]["p99"] - runs["off"]["lateness_us"]["p99"]
            )
            stack["recorder"]["p99_compute_delta_us"] = (
                runs["on"]["compute_us"]["p99"] - runs["off"]["compute_us"]["p99"]
            )
    period = 1.0 / stack["rate_hz"]
    stack["reference"] = reference_loop(period, stack["cycles"])
    stack["dekf_step_us"] = dekf_cost(cfg)
    return stack


def recorder_lines(r: dict) -> list[str]:
    runs = r.get("runs", {})
    out = []
    for mode in ("off", "on"):
        if mode in runs:
            x = runs[mode]
            lt, ct = x["lateness_us"], x["compute_us"]
            out.append(
                f"{'recorder ' + mode + ' lateness':22s} {lt['median']:8.1f} {lt['p99']:8.1f} {lt['p999']:8.1f} "
                f"{lt['max']:9.0f} {x['overruns']:9d} {x['late_500us']:7d}   compute p99 {ct['p99']:.1f} µs"
            )
    rec = r.get("recorder")
    if rec:
        delta = rec.get("p99_lateness_delta_us")
        out.append(
            (
                f"recorder on − off: p99 lateness {delta:+.1f} µs, p99 compute {rec['p99_compute_delta_us']:+.1f} µs; "
                if delta is not None
                else ""
            )
            + f"dropped records {rec['dropped']} (target 0), lost in transit {rec['missing']}, backlog max "
            f"{rec['backlog_max']}; file {rec['bytes'] / 1e6:.2f} MB for {rec['duration_s']:.1f} s = "
            f"{rec['mb_per_min']:.1f} MB per minute; recorder {rec['affinity']}"
            + (f"; ERROR {rec['error']}" if rec["error"] else "")
        )
    return out


def table(r: dict) -> str:
    lt, ct, ref = r["lateness_us"], r["compute_us"], r["reference"]["lateness_us"]
    d = r["dekf_step_us"]
    return "\n".join(
        [
            f"loop at {r['rate_hz']:g} Hz, {r['cycles']} cycles ({r['status']}{': ' + r['reason'] if r['reason'] else ''})",
            *r["rt"],
            f"{'':22s} {'median':>8s} {'p99':>8s} {'p99.9':>8s} {'max':>9s} {'overruns':>9s} {'>500µs':>7s}",
            f"{'stack lateness (µs)':22s} {lt['median']:8.1f} {lt['p99']:8.1f} {lt['p999']:8.1f} {lt['max']:9.0f} "
            f"{r['overruns']:9d} {r['late_500us']:7d}",
            f"{'stack compute (µs)':22s} {ct['median']:8.1f} {ct['p99']:8.1f} {ct['p999']:8.1f} {ct['max']:9.0f}",
            f"{'bare sleep loop (µs)':22s} {ref['median']:8.1f} {ref['p99']:8.1f} {ref['p999']:8.1f} {ref['max']:9.0f} "
            f"{r['reference']['overruns']:9d} {r['reference']['late_500us']:7d}",
            *recorder_lines(r),
            f"DEKF step (both estimators): {d['fast']['median_us']:.2f} µs median (p99 {d['fast']['p99_us']:.2f}); "
            f"filterpy reference {d['filterpy']['median_us']:.2f} µs median",
        ]
    )
