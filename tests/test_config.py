"""The config loader: typed, immutable, and every error names file, key path, value, expectation."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from hman_driver.config import ConfigError, config_dir, load_config, load_objects
from hman_driver.config.schema import HManConfig


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "hman.yaml"
    p.write_text(text)
    return p


def test_default_config_loads_typed_and_frozen() -> None:
    cfg = load_config()
    assert isinstance(cfg, HManConfig)
    assert cfg.loop.rate_hz == 1000.0 and isinstance(cfg.loop.rate_hz, float)
    assert [n.node_id for n in cfg.drives.nodes] == [1, 2]
    assert isinstance(cfg.drives.pdos, tuple)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.loop.rate_hz = 10.0  # type: ignore[misc]


def test_unknown_key_names_file_path_and_allowed_keys(tmp_path: Path) -> None:
    p = write(tmp_path, "loop:\n  rate_hz: 1000\n  rate_hzz: 5\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    err = e.value
    assert err.file == str(p) and err.key == "loop.rate_hzz" and err.value == 5
    assert "rate_hz" in err.expected and str(p) in str(err)


def test_wrong_type_names_value_and_expected(tmp_path: Path) -> None:
    p = write(tmp_path, "drives:\n  nodes:\n    - {name: a, node_id: one}\n    - {name: b, node_id: 2}\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert e.value.key == "drives.nodes[0].node_id"
    assert e.value.value == "one"
    assert "integer" in e.value.expected


def test_bool_is_not_a_number(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"loop\.rate_hz"):
        load_config(write(tmp_path, "loop: {rate_hz: true}\n"))


def test_cross_field_rule_reported_with_path(tmp_path: Path) -> None:
    text = "drives:\n  nodes:\n    - {name: a, node_id: 3}\n    - {name: b, node_id: 3}\n"
    with pytest.raises(ConfigError, match="distinct node ids") as e:
        load_config(write(tmp_path, text))
    assert e.value.key == "drives"


@pytest.mark.parametrize(
    ("text", "what"),
    [
        ("drives: {master_node_id: 1}\n", "master_node_id"),  # a drive's id
        ("drives: {master_node_id: 128}\n", "master_node_id"),
        ("drives: {master_heartbeat_ms: 100, master_heartbeat_timeout_ms: 100}\n", "timeout_ms above"),
        ("drives: {abort_connection: shrug}\n", "'quick_stop'"),
    ],
)
def test_master_supervision_settings_checked(tmp_path: Path, text: str, what: str) -> None:
    with pytest.raises(ConfigError, match=what) as e:
        load_config(write(tmp_path, text))
    assert e.value.key.startswith("drives")


def test_literal_choices_listed(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="'-z'") as e:
        load_config(write(tmp_path, "force_sensor: {normal_axis: '+w'}\n"))
    assert e.value.key == "force_sensor.normal_axis"


def test_missing_file_and_bad_yaml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="existing YAML file"):
        load_config(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match=r"line \d+, column"):
        load_config(write(tmp_path, "loop:\n  rate_hz: [1,\n"))


def test_overrides_deep_merge() -> None:
    cfg = load_config(overrides={"loop": {"rate_hz": 500}})
    assert cfg.loop.rate_hz == 500.0
    assert cfg.loop.max_bus_load == load_config().loop.max_bus_load


def test_yaml_matches_schema_defaults() -> None:
    """The shipped YAML and the dataclass defaults describe the same stack."""
    assert load_config() == HManConfig()


def test_object_library_loads() -> None:
    lib = load_objects()
    assert len(lib.objects) >= 20
    assert (config_dir() / "objects.yaml").is_file()
