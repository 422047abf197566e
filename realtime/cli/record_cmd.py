"""``hman inspect`` / ``hman replay`` / ``hman recover``: using recordings (docs/recording.md)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from recognition.recording import (
    META_RECOVERED,
    META_STATUS,
    META_TRIAL,
    STATUS,
    Recording,
    RecordingError,
    check_file,
    damaged_chunks,
    load,
    open_indexed,
    recover,
)

from .common import check_output_file


def add_parsers(sub: argparse._SubParsersAction) -> None:
    i = sub.add_parser(
        "inspect",
        help="channels, message counts, duration, metadata and status of a recording",
        description="Summarise a recording (an MCAP file written by hman run); --plot draws positions, "
        "forces and the estimates over time (needs matplotlib: the 'plot' extra).",
    )
    i.add_argument("file", metavar="FILE")
    i.add_argument("--plot", metavar="OUT.png", help="draw positions, forces and the estimates to OUT.png")
    i.add_argument("--json", action="store_true", help="print the summary as JSON")
    i.set_defaults(func=inspect)
    r = sub.add_parser(
        "replay",
        help="run the estimator again on a recording's measurements",
        description="Feed the recorded measurements to the DEKF exactly as the loop did. With the recorded "
        "config the recorded estimates come back bit for bit (exit 1 if not); with --config OTHER.yaml you "
        "see what that estimator would have made of the same trial.",
    )
    r.add_argument("file", metavar="FILE")
    r.add_argument("--config", metavar="YAML", help="estimate with this config instead of the recorded one")
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=replay_cmd)
    c = sub.add_parser(
        "recover",
        help="rewrite a truncated recording (killed recorder) into a valid, indexed file",
        description="Read every intact record of IN up to the cut (the last flushed chunk) and write them "
        "to a new, finished and indexed MCAP file.",
    )
    c.add_argument("file", metavar="IN")
    c.add_argument("-o", "--output", metavar="OUT", help="default: IN with .recovered.mcap")
    c.add_argument("--force", action="store_true", help="replace OUT if it exists (never IN itself)")
    c.set_defaults(func=recover_cmd)


def _fail(cmd: str, exc: RecordingError) -> int:
    print(f"hman {cmd}: {exc}", file=sys.stderr)
    return 2


# ---------------------------------------------------------------------------- inspect
def summary(path: str | Path) -> dict[str, Any]:
    """What ``hman inspect`` prints, from the file's summary and metadata (no full read)."""
    check_file(path)
    with Path(path).open("rb") as f:
        reader, s = open_indexed(path, f)
        stats = s.statistics
        assert stats is not None
        channels = []
        for cid, ch in sorted(s.channels.items()):
            schema = s.schemas.get(ch.schema_id)
            channels.append(
                {
                    "topic": ch.topic,
                    "schema": schema.name if schema else "",
                    "encoding": ch.message_encoding,
                    "messages": stats.channel_message_counts.get(cid, 0),
                }
            )
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        status = None
        if any(ch.topic == STATUS.topic for ch in s.channels.values()):
            for _, _, msg in reader.iter_messages(topics=[STATUS.topic]):
                status = json.loads(msg.data)
    if status is None and META_STATUS in metadata:
        m = metadata[META_STATUS]
        status = {"status": m.get("status", ""), "reason": m.get("reason", "")}
    damaged = damaged_chunks(path)  # the summary can be intact around a damaged chunk
    if damaged:
        status = {
            **(status or {}),
            "status": "damaged",
            "reason": f"{len(damaged)} chunk(s) fail their CRC ({damaged[0]}); "
            f"`hman recover {path} -o OUT.mcap` keeps every intact chunk",
        }
    duration = (stats.message_end_time - stats.message_start_time) * 1e-9 if stats.message_count else 0.0
    return {
        "file": str(path),
        "bytes": Path(path).stat().st_size,
        "messages": stats.message_count,
        "chunks": stats.chunk_count,
        "duration_s": duration,
        "start_ns": stats.message_start_time,
        "end_ns": stats.message_end_time,
        "channels": channels,
        "attachments": [
            {"name": a.name, "media_type": a.media_type, "bytes": a.data_size} for a in s.attachment_indexes
        ],
        "metadata": metadata,
        "status": status,
        "damaged_chunks": damaged,
    }


def print_summary(info: dict[str, Any]) -> None:
    st = info["status"] or {}
    timing = st.get("timing") if isinstance(st.get("timing"), dict) else None
    robot = f", {timing['cycles'] / timing['rate_hz']:.3f} s of robot time" if timing else ""
    print(
        f"{info['file']}: {info['bytes'] / 1e6:.2f} MB, {info['messages']} messages in {info['chunks']} chunks, "
        f"{info['duration_s']:.3f} s of log (wall-clock) time{robot}"
    )
    trial = info["metadata"].get(META_TRIAL)
    if trial:
        print("trial:")
        for k in ("object", "trial", "actions", "sequence", "seed", "target", "pace", "rate_hz",
                  "software_version", "start_time", "config", "dry_run"):  # fmt: skip
            if k in trial:
                print(f"  {k:17s} {trial[k]}")
    print(f"{'topic':22s} {'schema':20s} {'messages':>9s}")
    for ch in info["channels"]:
        print(f"{ch['topic']:22s} {ch['schema']:20s} {ch['messages']:9d}")
    if info["attachments"]:
        print("attachments: " + ", ".join(f"{a['name']} ({a['bytes']} B)" for a in info["attachments"]))
    st = info["status"]
    if st:
        print(f"status: {st.get('status')}{': ' + st['reason'] if st.get('reason') else ''}")
        timing = st.get("timing")
        if isinstance(timing, dict) and timing:
            lt, ct = timing["lateness_us"], timing["compute_us"]
            print(
                f"  loop: {timing['cycles']} cycles at {timing['rate_hz']:g} Hz, lateness p99 {lt['p99']:.1f} µs "
                f"(max {lt['max']:.0f}), compute p99 {ct['p99']:.1f} µs, overruns {timing['overruns']}"
            )
        rec = st.get("recorder")
        if isinstance(rec, dict) and "cycles_sent" in rec:
            print(
                f"  recorder: cycles {rec['cycles_received']}/{rec['cycles_sent']}, frames "
                f"{rec['frames_received']}/{rec['frames_sent']} received/sent, dropped {rec['cycles_dropped']} "
                f"cycles + {rec['frames_dropped']} frames"
            )
        est = st.get("estimates")
        if isinstance(est, dict) and est:
            print("  estimates: " + ", ".join(f"{k} {v:.4g}" for k, v in est.items() if v is not None))
    else:
        print("status: none (no closing record)")
    rec_meta = info["metadata"].get(META_RECOVERED)
    if rec_meta:
        print(
            f"recovered by hman recover from {rec_meta.get('source')} ({rec_meta.get('stopped') or 'complete'})"
        )


def plot(rec: Recording, out: str | Path) -> None:
    """Positions, forces and the estimates over robot time, actions marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = rec["t"]
    fig, ax = plt.subplots(4, 1, sharex=True, figsize=(11, 10), constrained_layout=True)
    ax[0].plot(t, rec["x_n"] * 1e3, label="x⊥ measured")
    ax[0].plot(t, rec["xh_n"] * 1e3, label="x̂⊥", lw=0.8)
    ax[0].plot(t, rec["r_n"] * 1e3, "--", label="r⊥ reference", lw=0.8)
    ax[0].plot(t, rec["x_t"] * 1e3, label="x∥ measured")
    ax[0].set_ylabel("position (mm)")
    ax[1].plot(t, rec["f_n"], label="f⊥ measured")
    ax[1].plot(t, rec["fh_n"], label="f̂⊥", lw=0.8)
    ax[1].plot(t, rec["f_t"], label="f∥ measured")
    ax[1].plot(t, rec["u_n"], label="u⊥ command", lw=0.8)
    ax[1].set_ylabel("force (N)")
    ax[2].plot(t, rec["kappa"], label="κ̂ (N/m)")
    ax2 = ax[2].twinx()
    ax2.plot(t, rec["d"], color="tab:red", label="d̂ (N·s/m)", lw=0.8)
    ax2.set_ylabel("d̂ (N·s/m)")
    ax2.legend(loc="upper right", fontsize=8)
    ax[2].set_ylabel("κ̂ (N/m)")
    ax[3].plot(t, rec["f0"], label="F̂0 (N)")
    ax[3].plot(t, rec["mu"], label="μ̂")
    ax[3].set_ylabel("F̂0 (N), μ̂")
    ax[3].set_xlabel("robot time (s)")
    for e in rec.events:
        if e["source"] == "trial" and e["what"] == "start":
            te = e["timestamp"]["sec"] + e["timestamp"]["nsec"] * 1e-9
            for a in ax:
                a.axvline(te, color="0.6", lw=0.6)
            ax[0].annotate(e["action"], (te, 1.0), xycoords=("data", "axes fraction"), fontsize=8, va="top")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(loc="upper left", fontsize=8)
    tr = rec.trial
    fig.suptitle(
        f"{rec.path.name}: {tr.get('object') or '?'} trial {tr.get('trial', '?')}, {tr.get('sequence', '')}"
    )
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def inspect(args: argparse.Namespace) -> int:
    if args.plot:
        check_output_file(args.plot, "--plot")
    try:
        info = summary(args.file)
        if args.json:
            print(json.dumps(info, indent=1))
        else:
            print_summary(info)
        if args.plot:
            try:
                import matplotlib  # noqa: F401
            except ImportError:
                print(
                    "hman inspect: --plot needs matplotlib: pip install 'hman-stack[plot]'", file=sys.stderr
                )
                return 2
            plot(load(args.file), args.plot)
            print(f"plot: {args.plot}")
    except RecordingError as exc:
        return _fail("inspect", exc)
    if info["damaged_chunks"]:
        print(f"hman inspect: {args.file}: damaged: {info['status']['reason']}", file=sys.stderr)
        return 2
    return 0


# ---------------------------------------------------------------------------- replay
def replay_cmd(args: argparse.Namespace) -> int:
    from hman_driver.config import load_config

    from ..replay import replay, table

    try:
        rec = load(args.file)
        cfg = load_config(args.config) if args.config else None
        res = replay(rec, cfg, f"{args.config}" if args.config else "")
    except RecordingError as exc:
        return _fail("replay", exc)
    if args.json:
        print(
            json.dumps(
                {
                    "file": args.file,
                    "config": res.config_source,
                    "cycles": res.cycles,
                    "steps": res.steps,
                    "exact": res.exact,
                    "max_abs_diff": res.max_abs_diff,
                    "estimates_recorded": res.estimates_recorded,
                    "estimates_replayed": res.estimates_replayed,
                    "incomplete": res.incomplete,
                }
            )
        )
    else:
        print("\n".join(table(res)))
    if args.config:
        return 0
    if res.exact:
        if not args.json:
            print("replay reproduces the recorded estimates exactly")
        return 0
    print(
        f"hman replay: {args.file}: the replay with the recorded config differs from the recorded estimates "
        f"(max |Δκ̂| = {res.max_abs_diff['kappa']:.3g}){': ' + res.incomplete if res.incomplete else ''}",
        file=sys.stderr,
    )
    return 1


# ---------------------------------------------------------------------------- recover
def recover_cmd(args: argparse.Namespace) -> int:
    src = Path(args.file)
    out = Path(args.output) if args.output else src.with_name(src.stem + ".recovered.mcap")
    check_output_file(out, "-o/--output" if args.output else "the default output (-o)")
    try:
        rep = recover(src, out, force=args.force)
    except RecordingError as exc:
        return _fail("recover", exc)
    print(rep.line())
    if rep.complete:
        print(f"note: {src} was a complete file; {out} is a rewritten copy")
    for topic, n in sorted(rep.counts.items()):
        print(f"  {topic:22s} {n:9d}")
    return 0
