"""``hman calibrate``: each calibration recovers a deliberately wrong value on the emulator.

The emulator's config is the robot as it really is (a wrong encoder offset, a reversed motor, an
axis the other way, a gauge offset, a sensor mounted askew), the master's is what it believes;
the expected values are worked out here by hand from the resolution, the noise and the geometry,
not taken from the code under test."""

from __future__ import annotations

import io
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from hman_driver.codecs.netft import Calibration
from hman_driver.config import ConfigError, load_config
from hman_driver.config.schema import PlantConfig
from hman_driver.netft import frame_correction
from hman_driver.robot import HMan
from realtime.calibrate import CalibrationError, Cycles, probe_sensor_sign
from realtime.calibrate_axes import NORMAL, TANGENTIAL, calibrate_axes
from realtime.calibrate_encoder import measure_encoder_zero
from realtime.calibrate_sensor import measure_sensor_bias, measure_sensor_rotation
from realtime.cli import main
from sim_backend import inline_emulator
from sim_backend.faults import safe_now
from sim_backend.nodes.netft import EmulatedNetFt

CFG = load_config()
INC = CFG.drives.encoder_increments_per_rev  # 40000 per motor revolution
R = CFG.kinematics.pulley_radius_m  # 15 mm
SIGMA_F = CFG.plant.force_noise_std_n  # 0.02 N per force channel


def nodes(**per_node: dict[str, Any]) -> dict[str, Any]:
    """``drives.nodes`` as an override gives it: the whole list, with ``motor2={...}`` changes."""
    out = [{"name": n.name, "node_id": n.node_id} for n in CFG.drives.nodes]
    for item in out:
        item.update(per_node.get(item["name"], {}))
    return {"drives": {"nodes": out}}


def on_emulator(
    truth: dict[str, Any],
    belief: dict[str, Any],
    fn: Callable[..., Any],
    obj: str | None = "sponge",
    before: Callable[[Any], None] | None = None,
    **setup: bool,
) -> Any:
    """``fn(robot, cfg, emulator)`` with the emulated robot as ``truth`` says, the master as ``belief``."""
    bus, emu = inline_emulator(load_config(overrides=truth), obj)
    try:
        if before is not None:
            before(emu)
        cfg = load_config(overrides=belief)
        with HMan(cfg, bus=bus) as robot:
            robot.setup(**setup)
            result = fn(robot, cfg, emu)
        assert safe_now(emu.drives)  # the calibration left no drive enabled (after shutdown)
        return result
    finally:
        bus.shutdown()


# ------------------------------------------------------------------ sensor-sign
def probe(master_overrides: dict, obj: str | None = "sponge"):  # type: ignore[no-untyped-def]
    return on_emulator({}, master_overrides, lambda r, c, e: probe_sensor_sign(r, c, "flat-out"), obj)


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
    short = {"actions": {"surface_search": {"max_travel_m": 0.005}}}  # 0.5 s of travel, not 8
    with pytest.raises(
        CalibrationError, match=r"no contact within actions\.surface_search\.max_travel_m = 0\.005 m"
    ):
        probe(short, obj=None)


# ------------------------------------------------------------------ encoder-zero
# One increment of one motor moves the carriage by (r/2)·2π/INC = 1.18 µm along x or y (p = J q).
# The saved zero is the count read at home (rounded once), the position read later is rounded
# once more: at most one increment per motor, both motors → 2.36 µm.
ONE_INCREMENT_M = R / 2 * 2 * math.pi / INC
ZERO_TOLERANCE_M = 2 * ONE_INCREMENT_M


def test_encoder_zero_recovers_a_wrong_encoder_offset() -> None:
    truth = {"plant": {"encoder_offset_rad": [0.5, -1.25]}}
    found = on_emulator(truth, {}, lambda r, c, e: measure_encoder_zero(r, c, "flat-out"), zero=False)
    # 0.5 rad × 40000 / 2π = 3183.1 → 3183; −1.25 rad → −7957.7 → −7958 (motor noise may add one)
    assert abs(found.home_increments[0] - 3183) <= 1 and abs(found.home_increments[1] + 7958) <= 1
    saved = nodes(**{n.name: {"encoder_home_rad": h} for n, h in zip(CFG.drives.nodes, found.home_rad, strict=True)})

    def away_from_home(emu: Any) -> None:  # the robot starts 7 mm in, 3 mm aside: not at home
        emu.plant.reset(x_normal=0.007, x_tangential=-0.003)

    def position(robot: HMan, cfg: Any, emu: Any) -> tuple[float, float, float, float]:
        st = Cycles(robot, cfg, "flat-out").idle(1)
        return st.x_normal, st.x_tangential, emu.plant.x_normal, emu.plant.x_tangential

    xn, xt, true_n, true_t = on_emulator(truth, saved, position, before=away_from_home)
    assert abs(xn - true_n) <= ZERO_TOLERANCE_M and abs(xt - true_t) <= ZERO_TOLERANCE_M
    assert abs(true_n - 0.007) < 1e-4  # and it really was away from home
    # without the saved zero the set-up calls that pose home: 7 mm off
    xn, _, true_n, _ = on_emulator(truth, {}, position, before=away_from_home)
    assert abs(xn) <= ZERO_TOLERANCE_M and true_n > 0.0069


def test_encoder_zero_refuses_a_moving_finger() -> None:
    def moving(emu: Any) -> None:
        emu.plant.reset(v_normal=0.02)  # 0.02 m/s: 17 increments per cycle per motor

    with pytest.raises(CalibrationError, match=r"drive motor1 \(node 1\) moved \d+ increments"):
        on_emulator({}, {}, lambda r, c, e: measure_encoder_zero(r, c, "flat-out"), before=moving)


def test_a_saved_zero_is_on_every_drive_or_none(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"drives\.nodes\[1\]\.encoder_home_rad.*every drive or on none"):
        load_config(overrides=nodes(motor1={"encoder_home_rad": 0.1}))


# ------------------------------------------------------------------ axes
def watcher(emu: Any) -> Callable[[tuple[str, int]], tuple[str, int]]:
    """The operator, played by looking at the emulated finger itself (the plant's true finger
    frame): where it is relative to home, which the move of 5 mm dominates."""

    def operator(commanded: tuple[str, int]) -> tuple[str, int]:
        xn, xt = emu.plant.x_normal, emu.plant.x_tangential
        assert max(abs(xn), abs(xt)) > 0.004  # it did move about 5 mm
        return (NORMAL, 1 if xn > 0 else -1) if abs(xn) > abs(xt) else (TANGENTIAL, 1 if xt > 0 else -1)

    return operator


def axes(truth: dict[str, Any], watched: bool = True) -> Any:
    return on_emulator(
        truth, {}, lambda r, c, e: calibrate_axes(r, c, watcher(e) if watched else None, "flat-out")
    )


def test_a_motor_wired_with_reversed_polarity_is_found_without_a_person() -> None:
    found = axes(nodes(motor2={"torque_sign": -1}), watched=False)
    assert found.torque_sign == (1, -1)
    assert found.answers is None and (found.normal_axis, found.tangential_axis) == ("+x", "+y")
    # the +⊥ push: both motors torque +; motor 2's turns it backwards, so its encoder counts down
    push = found.pulses[0]
    assert push.torque_sign == (1, 1) and push.moved_increments[1] < -10


def test_the_right_polarity_and_axes_are_confirmed() -> None:
    found = axes({})
    assert found.torque_sign == (1, 1)
    assert found.answers == ((NORMAL, 1), (TANGENTIAL, 1))
    assert (found.normal_axis, found.tangential_axis) == ("+x", "+y")


def test_a_wrong_axis_sign_is_found_by_the_operator() -> None:
    # the robot's carriage −x is toward the object; the master believes +x
    found = axes({"kinematics": {"normal_axis": "-x"}})
    assert found.answers == ((NORMAL, -1), (TANGENTIAL, 1)) and found.torque_sign == (1, 1)
    assert (found.normal_axis, found.tangential_axis) == ("-x", "+y")


def test_a_motor_mounted_the_other_way_is_undone_by_the_axes() -> None:
    # motor 2 reversed, torque and encoder alike: the H-bot's x and y swap (worked out in
    # realtime/calibrate_axes.py); the encoders see nothing wrong, the operator does
    truth = nodes(motor2={"motor_sign": -1})
    found = axes(truth)
    assert found.torque_sign == (1, 1)
    assert found.answers == ((TANGENTIAL, 1), (NORMAL, 1))
    assert (found.normal_axis, found.tangential_axis) == ("+y", "+x")
    # with those axes, commanded +⊥ goes toward the object and the encoders read it right
    from realtime.calibrate_axes import move

    fixed = {"kinematics": {"normal_axis": "+y", "tangential_axis": "+x"}}

    def go(robot: HMan, cfg: Any, emu: Any) -> tuple[float, float]:
        st = move(Cycles(robot, cfg, "flat-out"), NORMAL, 0.005)
        return st.x_normal, emu.plant.x_normal

    measured, true = on_emulator(truth, fixed, go)
    assert abs(true - 0.005) < 5e-4 and abs(measured - true) <= ZERO_TOLERANCE_M


def test_answers_that_contradict_each_other_are_refused() -> None:
    with pytest.raises(CalibrationError, match="both moves went along ⊥"):
        on_emulator({}, {}, lambda r, c, e: calibrate_axes(r, c, lambda d: (NORMAL, 1), "flat-out"))


# ------------------------------------------------------------------ sensor-bias
# The mean of N samples of a channel with noise σ is within 5σ/√N of its offset; the gauges' 1-count
# rounding (1/571 N at most) is dithered by noise of ~11 counts and averages out with it.
BIAS_N = 500


def test_sensor_bias_recovers_a_wrong_gauge_offset() -> None:
    truth = {"plant": {"sensor_bias_n": [1.5, -2.0, 0.8]}}
    found = on_emulator(truth, {}, lambda r, c, e: measure_sensor_bias(r, c, "flat-out", BIAS_N), bias=False)
    tol_f = 5 * SIGMA_F / math.sqrt(BIAS_N)  # 4.5 mN
    tol_t = 5 * CFG.plant.torque_noise_std_nm / math.sqrt(BIAS_N)
    np.testing.assert_allclose(found.bias[:3], [1.5, -2.0, 0.8], atol=tol_f)
    np.testing.assert_allclose(found.bias[3:], [0.0, 0.0, 0.0], atol=tol_t)
    assert found.samples == BIAS_N

    saved = {"force_sensor": {"bias": "saved", "saved_bias": list(found.bias)}}

    def unloaded(robot: HMan, cfg: Any, emu: Any) -> np.ndarray:
        cycles = Cycles(robot, cfg, "flat-out")
        return np.mean([[w.fx, w.fy, w.fz] for w in (cycles.idle(1).wrench for _ in range(100)) if w], axis=0)

    # the set-up took no bias (it would have hidden a wrong saved one): the saved one reads ~0 N
    np.testing.assert_allclose(on_emulator(truth, saved, unloaded), 0.0, atol=tol_f + 5 * SIGMA_F / 10)
    wrong = {"force_sensor": {"bias": "saved"}}  # saved_bias all zero: the offset shows
    np.testing.assert_allclose(on_emulator(truth, wrong, unloaded), [1.5, -2.0, 0.8], atol=0.01)


def test_sensor_bias_refuses_a_finger_that_moves() -> None:
    def drifting(emu: Any) -> None:
        emu.plant.reset(v_tangential=0.002)  # 2 mm/s: 0.25 mm in 125 cycles

    with pytest.raises(CalibrationError, match=r"the finger moved 0\.\d+ mm at zero torque"):
        on_emulator({}, {}, lambda r, c, e: measure_sensor_bias(r, c, "flat-out"), before=drifting, bias=False)


# ------------------------------------------------------------------ sensor-rotation
def test_the_emulated_sensor_mounted_askew_reads_by_hand() -> None:
    """About the vertical (⊥ × ∥ = z × x = +y) by 20°: ⊥ = +z turns towards +x, so a 10 N push
    along ⊥ reads fx = 10 sin 20°, fz = 10 cos 20° (right-handed rotation about +y)."""
    fs = load_config(overrides={"force_sensor": {"rotation": {"about_vertical_rad": math.radians(20)}}}).force_sensor
    quiet = PlantConfig(force_noise_std_n=0.0, torque_noise_std_nm=0.0, sensor_bias_n=(0.0, 0.0, 0.0))
    board = EmulatedNetFt(fs, quiet, np.random.default_rng(0), lambda i, d: None)
    w = board.calibration.sensor_si @ np.array(board.gauges(10.0, 0.0), dtype=float)
    # a gauge count is 1/800 N in x, 1/571 N in z: half a count on each of six gauges, < 5 mN
    np.testing.assert_allclose(w[:3], [10 * math.sin(math.radians(20)), 0.0, 10 * math.cos(math.radians(20))], atol=5e-3)
    # and the master configured with the same rotation reads it as a pure f⊥
    cal = board.calibration
    master = Calibration(cal.matrix, cal.counts_per_force, cal.counts_per_torque, 2, 4, frame=frame_correction(fs))
    got = master.wrench(tuple(board.gauges(10.0, 0.0)), np.zeros(6))
    assert got.axis("+z") == pytest.approx(10.0, abs=5e-3) and abs(got.axis("+x")) < 5e-3


# The push is 2 × probe_force_n = 2 N, averaged over N = 300 samples; each angle's error is the
# noise across the push, σ on each of the push's and the unloaded mean: √2 σ / (2 N · √300) =
# 0.82 mrad (0.047°); 5 σ = 4.1 mrad.
ROT_N = 300
ROT_TOL = 5 * math.sqrt(2) * SIGMA_F / (2 * CFG.actions.surface_search.probe_force_n * math.sqrt(ROT_N))


@pytest.mark.parametrize("about_normal", [0.0, math.radians(15)])
def test_sensor_rotation_recovers_a_sensor_mounted_askew(about_normal: float) -> None:
    gamma, beta = math.radians(20), math.radians(-8)
    truth = {
        "force_sensor": {
            "rotation": {"about_vertical_rad": gamma, "about_tangential_rad": beta, "about_normal_rad": about_normal}
        },
        "plant": {"surface_distance_m": 0.005},  # the object 5 mm away: a short approach
    }
    found = on_emulator(truth, {}, lambda r, c, e: measure_sensor_rotation(r, c, "flat-out", ROT_N))
    assert abs(found.about_vertical_rad - gamma) < ROT_TOL and abs(found.about_tangential_rad - beta) < ROT_TOL
    assert found.std_rad < ROT_TOL / 3  # its own error estimate is of the noise's order
    assert found.force_n == pytest.approx(2.0, abs=0.1)  # pressed with twice the probe force
    # the rotation about ⊥ does not move ⊥: the same answer whatever it is (not measured)


# ------------------------------------------------------------------ the command and its overlay
def cli(*argv: str) -> int:
    return main(["calibrate", *argv, "--object", "sponge", "--pace", "flat-out", "--yes"])


def test_the_command_writes_a_reviewed_overlay_that_loads(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sensor.yaml"
    rc = cli("sensor-sign", "--out", str(out))
    assert rc == 0, capsys.readouterr().err
    assert yaml.safe_load(out.read_text()) == {"force_sensor": {"normal_axis": "+z"}}
    assert load_config(overlays=[out]).force_sensor.normal_axis == "+z"
    assert f"wrote {out}" in capsys.readouterr().out


def test_calibrations_merge_into_one_overlay_without_touching_each_other(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sim = tmp_path / "robot.yaml"
    sim.write_text("plant: {encoder_offset_rad: [0.25, 0.75], sensor_bias_n: [0.9, 0.1, -0.4]}\n")
    out = tmp_path / "calibration.yaml"
    assert cli("encoder-zero", "--sim-overlay", str(sim), "--out", str(out)) == 0, capsys.readouterr().err
    first = yaml.safe_load(out.read_text())
    assert cli("sensor-bias", "--sim-overlay", str(sim), "--out", str(out)) == 0, capsys.readouterr().err
    printed = capsys.readouterr().out
    data = yaml.safe_load(out.read_text())
    assert data["drives"] == first["drives"]  # the encoder zero kept as it was
    assert "force_sensor.bias: 'setup' → 'saved'" in printed and "kept from" in printed
    head = [ln for ln in out.read_text().splitlines() if ln.startswith("# hman calibrate")]
    assert [ln.split()[3] for ln in head] == ["encoder-zero", "sensor-bias"]
    cfg = load_config(overlays=[out])
    # 0.25 rad → 1591.5 increments, 0.75 → 4774.6: the saved zero within an increment (+ motor noise)
    homes = [n.encoder_home_rad for n in cfg.drives.nodes]
    assert abs(homes[0] - 0.25) <= 2 * math.pi / INC and abs(homes[1] - 0.75) <= 2 * math.pi / INC
    assert cfg.force_sensor.bias == "saved"
    np.testing.assert_allclose(cfg.force_sensor.saved_bias[:3], [0.9, 0.1, -0.4], atol=5 * SIGMA_F / math.sqrt(500))
    # run again: its own line and keys replaced, nothing added
    assert cli("sensor-bias", "--sim-overlay", str(sim), "--out", str(out)) == 0
    again = [ln for ln in out.read_text().splitlines() if ln.startswith("# hman calibrate")]
    assert [ln.split()[3] for ln in again] == ["encoder-zero", "sensor-bias"]


def test_preview_writes_nothing_and_a_foreign_file_is_not_merged_into(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "c.yaml"
    assert cli("sensor-bias", "--preview", "--out", str(out)) == 0
    assert not out.exists() and "not written" in capsys.readouterr().out
    mine = tmp_path / "mine.yaml"
    mine.write_text("# my limits\nsafety: {max_normal_force_n: 5.0}\n")
    assert cli("sensor-bias", "--out", str(mine)) == 2
    assert "was not written by hman calibrate" in capsys.readouterr().err
    assert cli("sensor-bias", "--out", str(mine), "--force") == 0
    assert yaml.safe_load(mine.read_text())["safety"] == {"max_normal_force_n": 5.0}


def test_sim_overlay_is_for_the_built_in_emulator(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sim = tmp_path / "robot.yaml"
    sim.write_text("plant: {encoder_offset_rad: [0.1, 0.1]}\n")
    argv = ["calibrate", "encoder-zero", "--interface", "virtual", "--channel", "x", "--sim-overlay", str(sim)]
    assert main([*argv, "--out", str(tmp_path / "o.yaml")]) == 2
    assert "--sim-overlay is for the built-in emulator" in capsys.readouterr().err


@pytest.mark.parametrize("what", ["sensor-sign", "axes", "sensor-rotation"])
def test_moving_without_a_terminal_needs_yes(
    what: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("sys.stdin", io.StringIO("y\n"))
    out = tmp_path / "sensor.yaml"
    assert main(["calibrate", what, "--object", "sponge", "--out", str(out)]) == 2
    assert "confirm on a terminal, or give --yes" in capsys.readouterr().err
    assert not out.exists()


def test_a_calibration_that_cannot_conclude_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r.yaml"
    short = tmp_path / "short.yaml"
    short.write_text("actions: {surface_search: {max_travel_m: 0.005}}\n")  # no object: 0.5 s of search
    argv = ["calibrate", "sensor-rotation", "--config-overlay", str(short), "--pace", "flat-out", "--yes"]
    assert main([*argv, "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("hman calibrate sensor-rotation: no contact within") and "\n" not in err
    assert not out.exists()


class Terminal(io.StringIO):
    """The operator's keyboard: typed lines, on a terminal."""

    def isatty(self) -> bool:
        return True


def test_the_operator_answers_on_a_terminal(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    sim = tmp_path / "robot.yaml"  # motor 2 mounted the other way round: +⊥ goes sideways (+∥)
    sim.write_text(yaml.safe_dump(nodes(motor2={"motor_sign": -1})))
    out = tmp_path / "axes.yaml"
    argv = ["calibrate", "axes", "--object", "sponge", "--pace", "flat-out", "--sim-overlay", str(sim)]
    # y: go ahead; then what the operator sees: +⊥ went sideways the sliding way, +∥ toward the object
    monkeypatch.setattr("sys.stdin", Terminal("y\ns\nt\n"))
    assert main([*argv, "--out", str(out)]) == 0, capsys.readouterr().err
    printed = capsys.readouterr().out
    assert "kinematics.normal_axis: '+x' → '+y'" in printed and "operator: +⊥ went +∥, +∥ went +⊥" in printed
    kin = load_config(overlays=[out]).kinematics
    assert (kin.normal_axis, kin.tangential_axis) == ("+y", "+x")
    monkeypatch.setattr("sys.stdin", Terminal("y\nq\n"))  # the operator stops it: nothing saved
    out.unlink()
    assert main([*argv, "--out", str(out)]) == 1
    assert capsys.readouterr().err.strip() == "hman calibrate axes: stopped by the operator; nothing saved"
    assert not out.exists()


def test_a_rotation_beyond_half_a_turn_names_its_key() -> None:
    with pytest.raises(ConfigError, match=r"force_sensor\.rotation\.about_vertical_rad.*radians in -3\.14159"):
        load_config(overrides={"force_sensor": {"rotation": {"about_vertical_rad": 4.0}}})
