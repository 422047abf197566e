"""What a recording says about itself: metadata, attached config files, default file name."""

from __future__ import annotations

import datetime as dt
import functools
import json
import platform
import subprocess
import sys
from collections.abc import Mapping, Sequence
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

from hman_driver.config import HManConfig, config_dir, default_config_path, resolve, to_plain
from recognition.recording import FORMAT_VERSION, RESOLVED_CONFIG

REPO = Path(__file__).resolve().parents[1]


@functools.cache
def software_version() -> str:
    """``git describe --always --dirty`` of the checkout, else the installed package version.
    Asked once per process: the code a process runs is what it imported at its start, and the
    ``git`` child cost every campaign trial ~8 ms of wall time (a fork of the worker)."""
    try:
        out = subprocess.run(
            ["git", "-C", str(REPO), "describe", "--always", "--dirty"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
        if out.returncode == 0 and out.stdout.strip():
            return f"git {out.stdout.strip()}"
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        return f"hman-stack {importlib_metadata.version('hman-stack')}"
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def utc_now() -> dt.datetime:
    """Now, in UTC: recordings' names and metadata, session manifests."""
    return dt.datetime.now(dt.UTC)


def utc_iso(when: dt.datetime | None = None, timespec: str = "seconds") -> str:
    """``when`` (default now) as ISO 8601 in UTC with a ``Z``, e.g. ``2026-12-18T16:20:05Z``."""
    return (when or utc_now()).isoformat(timespec=timespec).replace("+00:00", "Z")


def default_path(obj: str | None, when: dt.datetime | None = None, folder: str | Path = "recordings") -> Path:
    """``recordings/<object or 'unknown'>-<UTC %Y%m%dT%H%M%SZ>.mcap``."""
    stamp = (when or utc_now()).strftime("%Y%m%dT%H%M%SZ")
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in (obj or "unknown"))
    return Path(folder) / f"{safe}-{stamp}.mcap"


def config_attachments(
    cfg: HManConfig, config_path: str | Path | None, emulated: bool, overlays: Sequence[str | Path] = ()
) -> list[tuple[str, str, bytes]]:
    """The config files the run used (as attachments: name, media type, bytes), with its
    ``--config-overlay`` files, plus the effective config after overlays and command-line
    overrides (what ``hman replay`` reloads)."""
    main = Path(config_path) if config_path is not None else default_config_path()
    files: list[tuple[Path, str]] = [(main, "application/yaml")]
    files += [(Path(p), "application/yaml") for p in overlays]
    for node in cfg.drives.nodes:  # every EDS in use (a node may name its own)
        files.append((resolve(config_path, cfg.drives.eds_file_for(node)), "text/plain"))
    if emulated:
        files.append((config_dir() / "objects.yaml", "application/yaml"))
    out: list[tuple[str, str, bytes]] = []
    seen: set[str] = set()
    for p, media in files:
        name = f"config/{p.name}"
        if name in seen or not p.is_file():
            continue
        seen.add(name)
        out.append((name, media, p.read_bytes()))
    out.append((RESOLVED_CONFIG, "application/json", json.dumps(to_plain(cfg), indent=1).encode()))
    return out


def trial_metadata(
    *,
    obj: str | None,
    trial: int,
    actions: Sequence[str],
    seed: int | None,
    target: str,
    emulated: bool,
    pace: str,
    cfg: HManConfig,
    config_path: str | Path | None,
    started: dt.datetime | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, str]:
    """The ``hman.trial`` metadata record (MCAP metadata is string → string)."""
    started = started or utc_now()
    meta = {
        "object": obj or "",
        "trial": str(trial),
        "actions": ",".join(actions),
        "seed": "" if seed is None else str(seed),
        "target": target,
        "emulated": str(emulated).lower(),
        "pace": pace,
        "rate_hz": repr(cfg.loop.rate_hz),
        "period_s": repr(cfg.period_s),
        "config": str(config_path if config_path is not None else default_config_path()),
        "software_version": software_version(),
        "start_time": utc_iso(started, timespec="auto"),
        "host": platform.node(),
        "python": platform.python_version(),
        "command": " ".join(sys.argv),
        "format_version": FORMAT_VERSION,
    }
    for k, v in (extra or {}).items():
        meta[k] = str(v)
    return meta

