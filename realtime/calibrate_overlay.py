"""The calibrations' overlay: one YAML file the user reviews, loaded with ``--config-overlay``.

Each ``hman calibrate`` command merges its own keys into the file and leaves every other key as
it was (another calibration's, or the user's): a calibration never overwrites what it did not
measure. ``drives.nodes`` is a list, which an overlay gives whole (config/overlay.py): the first
calibration to touch a drive writes both nodes as the config in use has them, later ones change
their own keys in that list. The file's head is one comment line per calibration (what it found,
when, on what); a calibration run again replaces its own line.
"""

from __future__ import annotations

import copy
import datetime as _dt
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from hman_driver.config import HManConfig
from hman_driver.config.loader import to_plain

MARK = "# hman calibrate "
_PART = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


class OverlayError(ValueError):
    """The existing file cannot take the calibration; ``str()`` names it and why."""


@dataclass(frozen=True)
class Setting:
    key: str  # dotted, list items as [i]: drives.nodes[0].encoder_home_rad
    value: Any
    was: Any  # the value the config in use had


def _parts(key: str) -> list[str | int]:
    return [name if name else int(index) for name, index in _PART.findall(key)]


def value_at(data: Any, key: str) -> Any:
    """The value at dotted ``key`` of plain data (KeyError if absent)."""
    for part in _parts(key):
        data = data[part]
    return data


def _set(data: dict[str, Any], key: str, value: Any, cfg: HManConfig) -> None:
    parts = _parts(key)
    node: Any = data
    for i, part in enumerate(parts[:-1]):
        nxt = parts[i + 1]
        if isinstance(part, int):
            node = node[part]
            continue
        if part not in node:
            if isinstance(nxt, int):  # a list the overlay does not give yet: whole, from the config
                path = ".".join(str(p) for p in parts[: i + 1] if isinstance(p, str))
                node[part] = [_plain_item(v) for v in value_at(to_plain(cfg), path)]
            else:
                node[part] = {}
        elif isinstance(nxt, int) and len(node[part]) <= nxt:
            raise OverlayError(f"{key}: the overlay's list has {len(node[part])} items")
        node = node[part]
    node[parts[-1]] = value


def _plain_item(item: Any) -> Any:
    """A list item as an overlay writes it: the keys that have a value."""
    return {k: v for k, v in item.items() if v is not None} if isinstance(item, dict) else item


def read_existing(path: Path, force: bool) -> tuple[list[str], dict[str, Any]]:
    """The head comments and the mapping of an overlay a calibration wrote (empty if none)."""
    if not path.exists():
        return [], {}
    text = path.read_text(encoding="utf-8")
    head = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        head.append(line)
    if not force and not any(line.startswith(MARK) for line in head):
        raise OverlayError(
            f"{path} exists and was not written by hman calibrate (its comments would be lost): "
            "give another --out, or --force to merge into it"
        )
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError as exc:
        raise OverlayError(f"{path}: not YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise OverlayError(f"{path}: a mapping of config keys at the top level, not a {type(data).__name__}")
    return head, data


def merge_settings(
    data: dict[str, Any], settings: Sequence[Setting], cfg: HManConfig
) -> dict[str, Any]:
    """``data`` (an overlay) with each setting's key set; nothing else changes."""
    out = copy.deepcopy(data)
    for s in settings:
        _set(out, s.key, s.value, cfg)
    return out


def render(head: Sequence[str], name: str, summary: str, data: dict[str, Any]) -> str:
    """The overlay's text: the head (this calibration's line replaced), then the mapping."""
    when = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    own = f"{MARK}{name} "
    lines = [ln for ln in head if not ln.startswith(own) and not ln.startswith("# Review")]
    lines.append(f"{own}({when}): {summary}")
    lines.append("# Review, then load with --config-overlay.")
    return "\n".join(lines) + "\n" + yaml.safe_dump(data, sort_keys=False, allow_unicode=True)


def describe(settings: Sequence[Setting]) -> list[str]:
    """One line per key: ``key: was → now`` (or ``unchanged``)."""

    def show(v: Any) -> str:
        return "null" if v is None else repr(v) if isinstance(v, str) else f"{v}"

    return [
        f"  {s.key}: {show(s.was)} → {show(s.value)}" if s.was != s.value else f"  {s.key}: {show(s.value)} (unchanged)"
        for s in settings
    ]
