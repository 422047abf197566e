"""Config loading: YAML files under ``config/`` → typed, immutable objects.

>>> cfg = load_config()                      # config/hman.yaml
>>> cfg = load_config("my.yaml")             # a full file of your own
>>> cfg = load_config(overrides={"loop": {"rate_hz": 500}})
>>> cfg = load_config(overlays=["config/first-run.yaml"])   # merged on top, in order
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .bounds import BoundError, check_config
from .loader import ConfigError, load_dataclass, merge, read_yaml, to_plain
from .overlay import apply_overlays, blame
from .schema import (
    ActionsConfig,
    CanConfig,
    ControllerConfig,
    DriveNodeConfig,
    DrivesConfig,
    EstimatorConfig,
    ForceSensorConfig,
    HManConfig,
    KinematicsConfig,
    LoopConfig,
    ObjectConfig,
    ObjectLibrary,
    PdoConfig,
    PlantConfig,
    SafetyConfig,
    ScenarioConfig,
    TorqueScaling,
)


def config_dir() -> Path:
    """Where the shipped YAML files live: ``$HMAN_CONFIG_DIR``, the checkout's ``config/``, or the
    copy installed under ``<prefix>/share/hman/config``."""
    env = os.environ.get("HMAN_CONFIG_DIR")
    if env:
        return Path(env)
    here = Path(__file__).resolve().parents[2] / "config"
    if (here / "hman.yaml").is_file():
        return here
    return Path(sys.prefix) / "share" / "hman" / "config"


def default_config_path() -> Path:
    return config_dir() / "hman.yaml"


def load_config(
    path: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
    overlays: Sequence[str | Path] = (),
) -> HManConfig:
    """Load ``path`` (default ``config/hman.yaml``), then each overlay file deep-merged on top in
    order (:mod:`.overlay`), then ``overrides``. An error in a key an overlay gave names that
    overlay."""
    path = Path(path) if path is not None else default_config_path()
    data = read_yaml(path) or {}
    if not isinstance(data, dict):
        raise ConfigError(path, "", data, "a mapping at the top level")
    data, layers = apply_overlays(data, overlays)
    if overrides:
        data = merge(data, overrides)
    try:
        return checked(load_dataclass(HManConfig, path, data), path)
    except ConfigError as exc:
        raise blame(exc, path, layers) from None


def checked(cfg: HManConfig, path: str | Path | None, prefix: str = "") -> HManConfig:
    """``cfg`` if its keys agree with each other (:func:`bounds.check_config`), else a
    :class:`ConfigError` naming ``path`` and the key (``prefix``: where the keys live in it)."""
    try:
        check_config(cfg)
    except BoundError as exc:
        raise ConfigError(path, prefix + exc.key, exc.value, exc.expected) from None
    return cfg


def default_objects_path() -> Path:
    """The object library in use: ``objects.yaml`` of :func:`config_dir`."""
    return config_dir() / "objects.yaml"


def load_objects(path: str | Path | None = None) -> ObjectLibrary:
    """Load the object library (default ``config/objects.yaml``)."""
    path = Path(path) if path is not None else default_objects_path()
    data = read_yaml(path)
    if isinstance(data, dict) and "objects" not in data:
        data = {"objects": data}
    return load_dataclass(ObjectLibrary, path, data)


#: :func:`shared_objects`' libraries, by (file, mtime)
_OBJECTS: dict[tuple[str, int], ObjectLibrary] = {}


def shared_objects(path: str | Path | None = None) -> ObjectLibrary:
    """:func:`load_objects`, parsed once per process and version of the file (its mtime): the
    built-in emulator of every campaign trial reads the library, and parsing the YAML cost
    ~20 ms of CPU per trial. Frozen dataclasses, only read: trials sharing it cannot affect
    each other; an edited file is loaded anew."""
    p = Path(path) if path is not None else default_objects_path()
    try:
        key = (str(p), p.stat().st_mtime_ns)
    except OSError:
        return load_objects(p)  # its own error, naming the file
    lib = _OBJECTS.get(key)
    if lib is None:
        _OBJECTS.clear()
        lib = _OBJECTS[key] = load_objects(p)
    return lib


def load_scenario(path: str | Path) -> tuple[ScenarioConfig, HManConfig]:
    """A scenario file and the stack config it implies (``config/hman.yaml`` + its overrides).

    A bare name such as ``paper_stiff`` means ``config/scenarios/paper_stiff.yaml``."""
    p = Path(path)
    if not p.suffix and not p.exists():
        p = config_dir() / "scenarios" / f"{p.name}.yaml"
    scenario = load_dataclass(ScenarioConfig, p)
    data = read_yaml(default_config_path()) or {}
    try:
        cfg = load_dataclass(HManConfig, p, merge(data, scenario.config))
    except ConfigError as exc:  # the offending key lives under the scenario's "config:" block
        raise ConfigError(p, "config." + exc.key, exc.value, exc.expected) from None
    return scenario, checked(cfg, p, "config.")


def resolve(cfg_path: str | Path | None, relative: str) -> Path:
    """A file named in a config (e.g. the EDS), relative to the config's directory."""
    base = Path(cfg_path).parent if cfg_path is not None else config_dir()
    p = Path(relative)
    return p if p.is_absolute() else base / p


__all__ = [
    "ActionsConfig",
    "CanConfig",
    "ConfigError",
    "ControllerConfig",
    "DriveNodeConfig",
    "DrivesConfig",
    "EstimatorConfig",
    "ForceSensorConfig",
    "HManConfig",
    "KinematicsConfig",
    "LoopConfig",
    "ObjectConfig",
    "ObjectLibrary",
    "PdoConfig",
    "PlantConfig",
    "SafetyConfig",
    "ScenarioConfig",
    "TorqueScaling",
    "checked",
    "config_dir",
    "default_config_path",
    "default_objects_path",
    "load_config",
    "load_objects",
    "load_scenario",
    "resolve",
    "shared_objects",
    "to_plain",
]
