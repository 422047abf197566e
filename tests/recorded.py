"""Shared by the recording tests: the stack config relaxed for a loaded test machine, and a
short trial recorded through ``hman run`` (flat out, built-in emulator)."""

from __future__ import annotations

import shutil
from pathlib import Path

import yaml

from hman_driver.config import config_dir, default_config_path
from realtime.cli import main

# Flat-out trials on a loaded 2-CPU test machine can go 100 ms without reading the bus; the
# wall-clock heartbeat timeout (0.1 s) would then stop them. The recording tests are not about
# that, so they allow the drives 2 s of silence.
HEARTBEAT_TIMEOUT_S = 2.0
HEARTBEAT = {"drives": {"heartbeat_timeout_s": HEARTBEAT_TIMEOUT_S}}


def relaxed_config(folder: Path) -> Path:
    """config/hman.yaml (and its EDS) written into ``folder`` with the heartbeat timeout of
    HEARTBEAT, for ``hman run --config``."""
    data = yaml.safe_load(default_config_path().read_text(encoding="utf-8"))
    data["drives"]["heartbeat_timeout_s"] = HEARTBEAT_TIMEOUT_S
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(config_dir() / data["drives"]["eds_file"], folder / data["drives"]["eds_file"])
    out = folder / "hman.yaml"
    out.write_text(yaml.safe_dump(data), encoding="utf-8")
    return out


def record_tap(folder: Path, obj: str, *extra: str) -> Path:
    """``hman run --object OBJ --actions tap --pace flat-out --record folder/OBJ.mcap`` with the
    relaxed config; returns the recording's path (asserts the run succeeded)."""
    path = folder / f"{obj}.mcap"
    run = ["run", "--object", obj, "--actions", "tap", "--pace", "flat-out"]
    run += ["--config", str(relaxed_config(folder / "cfg")), *extra, "--record", str(path)]
    code = main(run)
    assert code == 0, f"hman {' '.join(run)} exited with {code}"
    return path
