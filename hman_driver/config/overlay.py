"""Config overlays: YAML mappings deep-merged on top of the main config, in order.

An overlay holds only the keys it changes (``config/first-run.yaml``, a calibration's output):
mappings merge key by key, anything else (numbers, strings, lists) replaces the value below it,
so an overlay that changes one drive node gives the whole ``drives.nodes`` list. File names in an
overlay (an EDS) are relative to the main config, as the main config's own are.

A key that is wrong after the merge is reported against the file that gave it: the last overlay
whose mapping reaches the key (or a list or value on its path), else the main config.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .loader import MISSING, ConfigError, merge, read_yaml

_PART = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def read_overlay(path: str | Path) -> dict[str, Any]:
    """One overlay file: a YAML mapping (an empty file is an empty overlay)."""
    data = read_yaml(path)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(
            path, "", MISSING, f"a mapping of config keys at the top level, not a {type(data).__name__}"
        )
    return data


def apply_overlays(
    data: dict[str, Any], overlays: Sequence[str | Path]
) -> tuple[dict[str, Any], list[tuple[Path, dict[str, Any]]]]:
    """``data`` with each overlay merged on top, in order; also the overlays as read."""
    layers = [(Path(p), read_overlay(p)) for p in overlays]
    for _, layer in layers:
        data = merge(data, layer)
    return data, layers


def _sets(layer: Mapping[str, Any], key: str) -> bool:
    """Whether ``layer`` gives ``key`` (dotted, ``[i]`` for list items) or a value on its path."""
    node: Any = layer
    for name, _index in _PART.findall(key):
        if not name:  # a list index: the layer replaced the whole list above it
            return True
        if not isinstance(node, Mapping) or name not in node:
            return False
        node = node[name]
        if not isinstance(node, Mapping):
            return True
    return True


def source_of(
    key: str, main: str | Path | None, layers: Sequence[tuple[Path, Mapping[str, Any]]]
) -> str | Path | None:
    """The file that gave ``key``: the last overlay setting it, else ``main``."""
    for path, layer in reversed(layers):
        if key and key != "<root>" and _sets(layer, key):
            return path
    return main


def blame(
    exc: ConfigError, main: str | Path | None, layers: Sequence[tuple[Path, Mapping[str, Any]]]
) -> ConfigError:
    """``exc`` re-addressed to the overlay that gave its key (unchanged if none did)."""
    src = source_of(exc.key, main, layers)
    if src is main:
        return exc
    return ConfigError(src, exc.key, exc.value, exc.expected + " (set by this overlay)")
