"""``hman calibrate sensor-sign``: recovers a deliberately wrong force_sensor.normal_axis on the
emulator (the emulated sensor keeps config/hman.yaml's +z, the master is told -z)."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
import yaml

from hman_driver.config import load_config
from hman_driver.robot import HMan
from realtime.calibrate import CalibrationError, probe_sensor_sign
from realtime.cli import main
from sim_backend import inline_emulator


def probe(master_overrides: dict, obj: str | None = "sponge"):  # type: ignore[no-untyped-def]
    bus, _emu = inline_emulator(load_config(), obj)
    try:
        cfg = load_config(overrides=master_overrides)
        with HMan(cfg, bus=bus) as robot:
            robot.setup()
            return probe_sensor_sign(robot, cfg, "flat-out")
    finally:
        bus.shutdown()


def test_a_wrong_normal_axis_sign_is_found() -> None:
    found = probe({"force_sensor": {"normal_axis": "-z"}})
    assert found.flipped and found.normal_axis == "+z"
    assert found.force_n < -0.3  # what the wrong sign reads while pressing
    # the emulator's surface is plant.surface_distance_m = 0.03 m from home
    assert 0.03 < found.travel_m < 0.035


def test_the_right_sign_is_confirmed() -> None:
    found = probe({})
    assert not found.flipped and found.normal_axis == "+z" and found.force_n > 0.3


def test_no_object_stops_at_the_search_travel() -> None:
    with pytest.raises(
        CalibrationError, match=r"no contact within actions\.surface_search\.max_travel_m = 0\.08 m"
    ):
        probe({}, obj=None)


def test_the_command_writes_a_reviewed_overlay_that_loads(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sensor.yaml"
    rc = main(
        ["calibrate", "sensor-sign", "--object", "sponge", "--pace", "flat-out", "--yes", "--out", str(out)]
    )
    assert rc == 0, capsys.readouterr().err
    assert yaml.safe_load(out.read_text()) == {"force_sensor": {"normal_axis": "+z"}}
    assert load_config(overlays=[out]).force_sensor.normal_axis == "+z"
    assert f"wrote {out}" in capsys.readouterr().out


def test_moving_without_a_terminal_needs_yes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("sys.stdin", io.StringIO("y\n"))
    out = tmp_path / "sensor.yaml"
    assert main(["calibrate", "sensor-sign", "--object", "sponge", "--out", str(out)]) == 2
    assert "confirm on a terminal, or give --yes" in capsys.readouterr().err
    assert not out.exists()
