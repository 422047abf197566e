"""Config overlays (``--config-overlay``) and ``config/first-run.yaml``."""

from __future__ import annotations

from pathlib import Path

import pytest

from hman_driver.config import ConfigError, config_dir, load_config
from hman_driver.robot import Command, HMan
from realtime.cli import main
from realtime.controller import InteractionController
from realtime.supervisor import SafetyStop, Supervisor
from sim_backend import inline_emulator
from tests import test_deploy_dry_run as dry_run
from tests.test_realtime_supervisor import state

bus_frames = dry_run.bus_frames  # the fixture capturing what the master sends on the inline bus

FIRST_RUN = config_dir() / "first-run.yaml"


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def test_an_overlay_deep_merges_onto_the_main_config(tmp_path: Path) -> None:
    ov = write(tmp_path, "ov.yaml", "actions:\n  tap: {approach_speed_m_per_s: 0.02}\n")
    base, cfg = load_config(), load_config(overlays=[ov])
    assert cfg.actions.tap.approach_speed_m_per_s == 0.02
    assert base.actions.tap.approach_speed_m_per_s == 0.05  # config/hman.yaml's value
    assert cfg.actions.tap.timeout_s == base.actions.tap.timeout_s == 2.0  # a sibling key is kept
    assert cfg.actions.indentation == base.actions.indentation


def test_later_overlays_win(tmp_path: Path) -> None:
    a = write(tmp_path, "a.yaml", "safety: {max_normal_force_n: 12.0, max_speed_m_per_s: 0.2}\n")
    b = write(tmp_path, "b.yaml", "safety: {max_normal_force_n: 7.0}\n")
    cfg = load_config(overlays=[a, b])
    assert (cfg.safety.max_normal_force_n, cfg.safety.max_speed_m_per_s) == (7.0, 0.2)


def test_first_run_limits_are_the_overlays() -> None:
    cfg = load_config(overlays=[FIRST_RUN])
    assert cfg.safety.max_normal_force_n == 10.0
    assert cfg.safety.max_speed_m_per_s == 0.15
    assert cfg.safety.workspace_normal_m == (-0.005, 0.07)
    assert cfg.safety.workspace_tangential_m == (-0.02, 0.06)
    assert cfg.drives.max_torque_permille == 600
    assert cfg.controller.saturation_n == (8.0, 8.0)


@pytest.mark.parametrize(
    ("unsafe", "message"),
    [
        ({"force_normal": 12.0}, r"normal force 12.0 N above safety.max_normal_force_n = 10.0 N"),
        ({"v_normal": 0.2}, r"above safety.max_speed_m_per_s = 0.15"),
        ({"v_tangential": -0.2}, r"above safety.max_speed_m_per_s = 0.15"),
        ({"x_normal": 0.08}, r"x⊥ = 0.0800 m outside safety.workspace_normal_m \[-0.005, 0.07\]"),
        ({"x_normal": -0.007}, r"x⊥ = -0.0070 m outside safety.workspace_normal_m \[-0.005, 0.07\]"),
        ({"x_tangential": 0.07}, r"x∥ = 0.0700 m outside safety.workspace_tangential_m \[-0.02, 0.06\]"),
        ({"x_tangential": -0.03}, r"x∥ = -0.0300 m outside safety.workspace_tangential_m \[-0.02, 0.06\]"),
    ],
)
def test_each_first_run_limit_stops_with_the_overlay_and_not_without(unsafe: dict, message: str) -> None:  # type: ignore[type-arg]
    st = state(**unsafe)
    Supervisor(load_config().safety, [1, 2]).check(st, [])  # inside hman.yaml's limits
    with pytest.raises(SafetyStop, match=message):
        Supervisor(load_config(overlays=[FIRST_RUN]).safety, [1, 2]).check(st, [])


def test_the_first_run_controller_saturates_at_8_n() -> None:
    """10 mm behind the reference at KP = 1000 N/m asks for 10 N: above 8 N, below hman.yaml's 15 N."""
    args = ((0.0, 0.0), (0.0, 0.0), (0.01, 0.0), (0.0, 0.0), (0.0, 0.0))
    base = InteractionController(load_config().controller)(*args)
    first = InteractionController(load_config(overlays=[FIRST_RUN]).controller)(*args)
    assert (base.u_normal, base.saturated_normal) == (pytest.approx(10.0), False)
    assert (first.u_normal, first.saturated_normal) == (8.0, True)


@pytest.mark.parametrize(("overlays", "permille"), [((), 750), ((FIRST_RUN,), 600)])
def test_the_first_run_torque_limit_clips_the_rpdo(
    bus_frames: list[tuple[int, bytes]], overlays: tuple[Path, ...], permille: int
) -> None:
    """u⊥ = 20 N: τ = Jᵀ F with J = (r/2)[[1, 1], [1, −1]] (docs/conventions.md), r = 15 mm, is
    0.15 N·m per motor = 750 ‰ of the 0.2 N·m rated torque; drives.max_torque_permille = 600
    clips it. RPDO1 = 0x200 + node (CiA 301) carries 0x6071 target torque, INTEGER16 ‰."""
    cfg = load_config(overlays=list(overlays))
    bus, _emu = inline_emulator(cfg)
    try:
        with HMan(cfg, bus=bus) as robot:
            robot.setup()
            bus_frames.clear()
            robot.write(Command(u_normal=20.0))
            frames = list(bus_frames)  # before the shutdown's zero torque
    finally:
        bus.shutdown()
    sent = [int.from_bytes(d[:2], "little", signed=True) for cid, d in frames if cid in (0x201, 0x202)]
    assert sorted(abs(v) for v in sent) == [permille, permille]


def test_a_value_out_of_bounds_names_the_overlay(tmp_path: Path) -> None:
    good = write(tmp_path, "good.yaml", "safety: {max_speed_m_per_s: 0.2}\n")
    bad = write(tmp_path, "bad.yaml", "safety: {max_normal_force_n: -1.0}\n")
    with pytest.raises(ConfigError) as exc:
        load_config(overlays=[good, bad])
    assert exc.value.file == str(bad)
    assert exc.value.key == "safety.max_normal_force_n"
    assert str(exc.value).startswith(f"{bad}: safety.max_normal_force_n = -1.0: expected")


def test_a_speed_limit_below_the_way_home_names_the_home_speed(tmp_path: Path) -> None:
    ov = write(tmp_path, "slow.yaml", "safety: {max_speed_m_per_s: 0.04}\n")
    with pytest.raises(ConfigError) as exc:
        load_config(overlays=[ov])
    assert exc.value.key == "actions.home.speed_m_per_s"
    assert "below safety.max_speed_m_per_s = 0.04 m/s" in str(exc.value)


def test_an_error_from_the_main_config_is_not_blamed_on_an_overlay(tmp_path: Path) -> None:
    main_cfg = write(
        tmp_path,
        "main.yaml",
        (config_dir() / "hman.yaml").read_text().replace("rate_hz: 1000.0", "rate_hz: -5"),
    )
    ov = write(tmp_path, "ov.yaml", "safety: {max_speed_m_per_s: 0.2}\n")
    with pytest.raises(ConfigError) as exc:
        load_config(main_cfg, overlays=[ov])
    assert (exc.value.file, exc.value.key) == (str(main_cfg), "loop.rate_hz")


def test_a_list_item_error_names_the_overlay_that_gave_the_list(tmp_path: Path) -> None:
    ov = write(tmp_path, "ov.yaml", "controller: {saturation_n: [8.0, -2.0]}\n")
    with pytest.raises(ConfigError) as exc:
        load_config(overlays=[ov])
    assert exc.value.file == str(ov)
    assert exc.value.key.startswith("controller.saturation_n")


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("- 1\n- 2\n", "a mapping of config keys at the top level, not a list"),
        ("safety: {max_normal_forse_n: 5}\n", "max_normal_forse_n"),
    ],
)
def test_bad_overlays_are_one_line_naming_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, expected: str
) -> None:
    ov = write(tmp_path, "ov.yaml", text)
    assert main(["run", "--dry-run", "--no-record", "--config-overlay", str(ov)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(ov) in err and expected in err, err


def test_a_missing_overlay_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gone = tmp_path / "nope.yaml"
    assert main(["check", "--config-overlay", str(gone)]) == 2
    assert f"--config-overlay {gone}: no such file" in capsys.readouterr().err


def test_a_trial_on_a_soft_object_completes_within_the_first_run_limits(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from recognition.recording import load

    path = tmp_path / "first.mcap"
    rc = main(
        ["run", "--object", "sponge", "--pace", "flat-out", "--indentation-s", "4",
         "--config-overlay", str(FIRST_RUN), "--record", str(path)]
    )  # fmt: skip
    assert rc == 0, capsys.readouterr().out
    rec = load(path)
    assert rec.trial["config_overlays"] == str(FIRST_RUN.resolve())
    assert rec.resolved_config["safety"]["max_normal_force_n"] == 10.0  # what replay reloads
    assert 1.0 < float(rec["f_n"].max()) <= 10.0  # it pressed, within the first-run limit
    assert float(rec["x_t"].min()) >= -0.02 and float(rec["x_t"].max()) <= 0.06


def test_a_first_trial_on_steel_completes_within_the_first_run_limits(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The stiffest object of the library: the tap's impact is the peak (10.6 N at the 0.03 m/s
    approach first-run.yaml had before, a stop); at 0.015 m/s the trial completes."""
    from recognition.recording import load

    path = tmp_path / "steel.mcap"
    near = write(tmp_path, "near.yaml", "plant: {surface_distance_m: 0.008}\n")  # a shorter search: CI time
    argv = ["run", "--object", "steel", "--pace", "flat-out", "--indentation-s", "1", "--sliding-s", "0.5"]
    rc = main([*argv, "--config-overlay", str(FIRST_RUN), "--config-overlay", str(near), "--record", str(path)])
    assert rc == 0, capsys.readouterr().out
    rec = load(path)
    assert rec.status["status"] == "completed" and rec.restitution is not None
    assert 3.0 < float(rec["f_n"].max()) < 10.0  # the tap did hit the plate, below the limit
