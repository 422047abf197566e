"""A recording session on the robot (``hman session``): the operator mounts each object in turn,
its trials are recorded in the layout of ``hman campaign`` (``OUT/<object>/<object>-tNN.mcap``,
:func:`realtime.campaign.trial_path`, so ``hman recognise`` reads either), each ending with the
way back to the home pose (``hman run --home``), and a manifest ``OUT/session.json`` says who
recorded what, when, with which config, how each trial ended, where it left the finger and the
operator's notes. A session run again on the same folder resumes: trials whose file closed
as completed are not recorded again.
"""

from __future__ import annotations

import json
import os
import platform
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

MANIFEST = "session.json"
MANIFEST_VERSION = 2  # 2: each entry's home, the manifest's pause_s


@dataclass
class TrialEntry:
    object: str
    trial: int
    path: str  # relative to the session folder
    status: str  # completed | aborted | failed | skipped (by the operator)
    reason: str = ""
    time: str = ""
    note: str = ""
    #: where the trial left the finger: reached (the home action completed), x_normal_m,
    #: x_tangential_m (from home), force_normal_n of the last recorded cycle
    home: dict[str, Any] = field(default_factory=dict)


@dataclass
class Manifest:
    operator: str
    started: str
    config: str
    config_overlays: list[str]
    target: str
    objects: list[str]
    trials: int
    pause_s: float = 0.0  # between two trials, the finger at home
    host: str = field(default_factory=platform.node)
    runs: list[dict[str, str]] = field(default_factory=list)  # each start/resume: time, command
    entries: list[TrialEntry] = field(default_factory=list)
    version: int = MANIFEST_VERSION

    def record(self, entry: TrialEntry) -> None:
        """Add ``entry``, replacing an earlier one for the same trial (a re-recorded trial)."""
        self.entries = [e for e in self.entries if (e.object, e.trial) != (entry.object, entry.trial)]
        self.entries.append(entry)

    def entry(self, obj: str, trial: int) -> TrialEntry | None:
        return next((e for e in self.entries if (e.object, e.trial) == (obj, trial)), None)

    def save(self, folder: Path) -> None:
        """Written whole to a temporary file and renamed: a crash never leaves half a manifest."""
        path = folder / MANIFEST
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(asdict(self), indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
        os.replace(tmp, path)


class ManifestError(ValueError):
    """The folder's manifest cannot be read; ``str()`` is one line naming it."""


def load_manifest(folder: Path) -> Manifest | None:
    """The session manifest of ``folder``, None if there is none."""
    path = folder / MANIFEST
    if not path.exists():
        return None
    try:
        data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
        entries = [TrialEntry(**e) for e in data.pop("entries", [])]
        m = Manifest(**data)
    except (OSError, ValueError, TypeError) as exc:
        raise ManifestError(f"{path}: not a session manifest ({exc})") from None
    m.entries = entries
    return m
