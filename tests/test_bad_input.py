"""Bad input as a new user types it (issue 10, "Bad input"): every case is one line naming the file
and key or the option, an exit code, and no traceback; checked before anything runs."""

from __future__ import annotations

import errno
import gc
import json
import logging
import shutil
from pathlib import Path

import pytest

from hman_driver.config import ConfigError, config_dir, load_config, load_scenario
from hman_driver.config.bounds import BOUNDS, check_bus_budget
from hman_driver.config.schema import HManConfig
from hman_driver.transport import open_bus, socketcan_hint
from realtime.cli import main

# A mapping that is 4 + 2 + 2 = 8 bytes is the most a classic CAN frame carries (CiA 301 7.2.2):
# position actual 0x6064 (INTEGER32) + torque actual 0x6077 (INTEGER16) + velocity actual 0x606C
# (INTEGER32) is 10.
PDO_10_BYTES = """
drives:
  pdos:
    - {direction: rx, number: 1, objects: [0x6071]}
    - {direction: rx, number: 2, transmission: event, objects: [0x6040]}
    - {direction: tx, number: 1, objects: [0x6064, 0x6077, 0x606C]}
    - {direction: tx, number: 2, transmission: event, objects: [0x6041]}
"""
PDO_TWICE = """
drives:
  pdos:
    - {direction: rx, number: 1, objects: [0x6071]}
    - {direction: rx, number: 1, transmission: event, objects: [0x6040]}
    - {direction: tx, number: 1, objects: [0x6064, 0x6077]}
    - {direction: tx, number: 2, transmission: event, objects: [0x6041]}
"""

#: (YAML, the key the error must name, a piece of the message)
CONFIG_CASES = [
    (PDO_10_BYTES, "drives.pdos[2].objects", "8 bytes"),
    (PDO_TWICE, "drives.pdos[1].number", "not already used"),
    ("drives: {heartbeat_producer_ms: 0}\n", "drives.heartbeat_producer_ms", "= 0: expected"),
    (
        "drives: {sdo_timeout_s: -1}\n",
        "drives.sdo_timeout_s",
        "= -1.0: expected a positive number of seconds",
    ),
    ("kinematics: {pulley_radius_m: .inf}\n", "kinematics.pulley_radius_m", "finite"),
    ("loop: {rate_hz: .nan}\n", "loop.rate_hz", "finite"),
    ("loop: {rate_hz: nan}\n", "loop.rate_hz", "finite"),  # the string form: float() takes it
    ("plant: {mass_normal_kg: 0}\n", "plant.mass_normal_kg", "positive"),
    ("plant: {mass_tangential_kg: -1.5}\n", "plant.mass_tangential_kg", "positive"),
    ("plant: {substeps: 0}\n", "plant.substeps", "1..10000"),
    ("plant: {substeps: -3}\n", "plant.substeps", "1..10000"),
    ("estimator: {p_theta0: [5, -1, 5]}\n", "estimator.p_theta0[1]", "positive-definite"),
    ("estimator: {r_theta: 0}\n", "estimator.r_theta", "positive"),
    ("plant: {force_noise_std_n: -0.02}\n", "plant.force_noise_std_n", ">= 0"),
    ("estimator: {q_xi: [0, 0, -1, 0, 0]}\n", "estimator.q_xi[2]", ">= 0"),
    ("safety: {max_speed_m_per_s: -0.5}\n", "safety.max_speed_m_per_s", "positive"),
    ("safety: {workspace_normal_m: [0.12, -0.01]}\n", "safety.workspace_normal_m", "low < high"),
    ("loop: {spin_s: 0.002}\n", "loop.spin_s", "period"),
    ("loop: {rate_hz: 2000, spin_s: 0.0006}\n", "loop.spin_s", "0.0005 s"),
    ("loop: {realtime_priority: 200}\n", "loop.realtime_priority", "0..99"),
    # a constructor's own rule, reported at the key it names (not the whole block)
    (
        "drives:\n  nodes:\n    - {name: a, node_id: 300}\n    - {name: b, node_id: 2}\n",
        "drives.nodes[0].node_id",
        "1..127",
    ),
    ("can: {sync_cob_id: 0x800}\n", "can.sync_cob_id", "11-bit"),
]


def write(tmp_path: Path, text: str, name: str = "hman.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize(("text", "key", "what"), CONFIG_CASES)
def test_a_value_a_constructor_would_refuse_is_a_config_error_naming_the_key(
    tmp_path: Path, text: str, key: str, what: str
) -> None:
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert e.value.key == key
    msg = str(e.value)
    assert msg.startswith(f"{p}: {key}") and what in msg and "\n" not in msg


def test_a_scenario_names_the_key_under_its_config_block(tmp_path: Path) -> None:
    text = (
        "surface: {rest_force: 0, stiffness: 1000, viscosity: 5, friction: 0.3}\n"
        "config:\n  plant: {substeps: 0}\n"
    )
    p = write(tmp_path, text, "s.yaml")
    with pytest.raises(ConfigError) as e:
        load_scenario(p)
    assert (e.value.file, e.value.key) == (str(p), "config.plant.substeps")


def test_a_bit_rate_the_cycle_cannot_fit_names_the_bit_rate(tmp_path: Path) -> None:
    # 125 kbit/s: the default cycle's ~800 bits do not fit a 1 ms period at all
    cfg = load_config(write(tmp_path, "can: {bitrate_bit_per_s: 125000}\n"))
    with pytest.raises(ConfigError) as e:
        check_bus_budget(cfg, tmp_path / "hman.yaml")
    assert e.value.key == "can.bitrate_bit_per_s" and "loop.max_bus_load" in str(e.value)
    check_bus_budget(load_config(), None)  # the shipped config fits (77 % of 1 Mbit/s)


def test_every_bound_names_a_numeric_key_of_the_schema() -> None:
    """The table and the dataclasses must agree: a renamed key would silently lose its bound."""
    import dataclasses

    for key in BOUNDS:
        obj: object = HManConfig()
        declared = ""
        for part in key.split("."):
            name = part.removesuffix("[]")
            assert dataclasses.is_dataclass(obj), key
            fields = {f.name: f for f in dataclasses.fields(obj)}
            assert name in fields, key
            declared = str(fields[name].type)
            obj = getattr(obj, name)
            if part.endswith("[]"):
                assert isinstance(obj, tuple) and obj, key
                obj = obj[0]
        # a number, or None where the key is an optional number (loop.cpu, per-drive overrides)
        optional_number = declared.replace(" ", "") in ("int|None", "float|None")
        assert isinstance(obj, int | float) or (obj is None and optional_number), key


@pytest.mark.parametrize("kind", ["config", "scenario"])
def test_a_binary_file_is_named_as_such(tmp_path: Path, kind: str) -> None:
    p = tmp_path / "x.yaml"
    p.write_bytes(bytes(range(256)) * 8)
    with pytest.raises(ConfigError, match="UTF-8 text file") as e:
        load_config(p) if kind == "config" else load_scenario(p)
    assert e.value.file == str(p)


# ---------------------------------------------------------------------------- the command line
LONG = "a" * 300 + ".mcap"


def without_object(eds: str, index: str) -> str:
    """``eds`` without object ``index`` (its section, sub-index sections and list entry)."""
    out, skip = [], False
    for line in eds.splitlines():
        if line.startswith("["):
            skip = line[1:].upper().startswith(index)
        if not skip and line.split("=")[-1].strip().upper() != f"0X{index}":
            out.append(line)
    return "\n".join(out) + "\n"


def cli_cases(tmp: Path) -> list[tuple[list[str], str]]:
    """(argv, what the one line must name); ``tmp`` holds the files some cases need."""
    binary = tmp / "binary.yaml"
    binary.write_bytes(b"\x00\xff\xfe" * 100)
    unknown = write(tmp, "loop: {rate_hzz: 1}\n", "unknown.yaml")
    wrong = write(tmp, "loop: {rate_hz: fast}\n", "wrong.yaml")
    slow = write(tmp, "can: {bitrate_bit_per_s: 125000}\n", "slow.yaml")
    no_eds = tmp / "no-eds"
    no_eds.mkdir(exist_ok=True)
    shutil.copy(config_dir() / "hman.yaml", no_eds)
    short_eds = tmp / "short-eds"
    short_eds.mkdir(exist_ok=True)
    shutil.copy(config_dir() / "hman.yaml", short_eds)
    (short_eds / "drive.eds").write_text(without_object((config_dir() / "drive.eds").read_text(), "6077"))
    rec = tmp / "in.mcap"
    rec.write_bytes(b"not read: the output is checked first")
    return [
        (["run", "--indentation-s", "nan"], "--indentation-s"),
        (["run", "--indentation-s", "inf"], "--indentation-s"),
        (["run", "--indentation-s", "0"], "--indentation-s"),
        (["run", "--indentation-s", "-2"], "--indentation-s"),
        (["run", "--sliding-s", "nan"], "--sliding-s"),
        (["run", "--sliding-s", "-1"], "--sliding-s"),
        (["run", "--progress", "inf"], "--progress"),
        (["run", "--seed", "-1"], "--seed"),
        (["run", "--trial", "-1"], "--trial"),
        (["run", "--actions", "tap,jump"], "--actions"),
        (["run", "--actions", ","], "--actions"),
        (["run", "--pace", "flat-out", "--interface", "socketcan", "--channel", "can0"], "--pace"),
        (["run", "--interface", "socketcan"], "--channel"),
        (["run", "--pace", "realtime", "--record-in-process"], "--record-in-process"),
        (["check", "--interface", "socketcan"], "--channel"),
        (["run", "--object", "nosuch"], "--object"),
        (["run", "--record", "/proc/hman/x.mcap"], "--record"),
        (["run", "--record", str(tmp / LONG)], "--record"),
        (["check", "--cycles", "0"], "--cycles"),
        (["check", "--cycles", "-5"], "--cycles"),
        (["bench", "cycle", "--cycles", "0"], "--cycles"),
        (["bench", "cycle", "--cycles", "-5"], "--cycles"),
        (["bench", "loop", "--duration", "nan"], "--duration"),
        (["bench", "loop", "--duration", "inf"], "--duration"),
        (["bench", "loop", "--duration", "0"], "--duration"),
        (["bench", "estimator", "--scenario", "paper_stiff", "--seeds", "0"], "--seeds"),
        (["bench", "estimator", "--scenario", str(binary)], str(binary)),
        (["check", "--config", str(binary)], str(binary)),
        (["check", "--config", str(unknown)], "loop.rate_hzz"),
        (["check", "--config", str(wrong)], "loop.rate_hz"),
        (["check", "--config", str(tmp / "missing.yaml")], "missing.yaml"),
        (["check", "--config", str(slow)], "can.bitrate_bit_per_s"),
        (["check", "--config", str(no_eds / "hman.yaml")], "drives.eds_file"),
        (["check", "--enable", "--config", str(short_eds / "hman.yaml")], "0x6077"),  # the preflight: a problem
        (["campaign", "--out", str(tmp / "c"), "--trials", "0"], "--trials"),
        (["campaign", "--out", str(tmp / "c"), "--seed", "-1"], "--seed"),
        (["campaign", "--out", str(tmp / "c"), "--objects", "foo"], "--objects"),
        (["campaign", "--out", "/proc/hman/campaign"], "--out"),
        (["recognise", str(tmp), "--repeats", "0"], "--repeats"),
        (["recognise", str(tmp), "--plot", "/proc/hman/plots"], "--plot"),
        (["inspect", str(rec), "--plot", "/proc/hman/x.png"], "--plot"),
        (["recover", str(rec), "-o", "/proc/hman/out.mcap"], "-o"),
        (["recover", str(rec), "-o", str(tmp / LONG)], "-o"),
        (["sim", "--seed", "-1"], "--seed"),
        (["sim", "--object", "nosuch"], "--object"),
    ]


@pytest.mark.parametrize("case", range(len(cli_cases(Path("/tmp")))))
def test_bad_command_lines_get_one_line_naming_the_option(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], case: int
) -> None:
    argv, named = cli_cases(tmp_path)[case]
    rc = main(argv)
    out, err = capsys.readouterr()
    assert rc != 0, (argv, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and named in lines[0], (argv, err)
    assert "Traceback" not in out + err


def test_recognise_checks_the_plot_folder_before_the_analysis(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from recognition import report

    def analysis(*a: object, **k: object) -> None:
        raise AssertionError("the analysis ran before --plot was checked")

    monkeypatch.setattr(report, "build_table", analysis)
    assert main(["recognise", str(tmp_path), "--plot", str(tmp_path / ("p" * 300))]) == 2
    assert "--plot" in capsys.readouterr().err


def test_an_unknown_object_names_the_library_in_use(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    other = tmp_path / "cfg"
    shutil.copytree(config_dir(), other)
    monkeypatch.setenv("HMAN_CONFIG_DIR", str(other))
    assert main(["run", "--object", "teapot"]) == 2
    err = capsys.readouterr().err
    assert str(other / "objects.yaml") in err and "sponge" in err
    assert "config/objects.yaml" not in err.replace(str(other / "objects.yaml"), "")


# ---------------------------------------------------------------------------- the bus
@pytest.mark.parametrize(
    ("code", "channel", "wanted", "unwanted"),
    [
        (errno.EAFNOSUPPORT, "vcan0", "EAFNOSUPPORT", "ip link"),
        (errno.ENODEV, "vcan0", "ip link add dev vcan0 type vcan && ip link set up vcan0", "bitrate"),
        (errno.ENODEV, "can0", "ip link set can0 up type can bitrate 1000000", "vcan"),
        (errno.ENODEV, "can0; rm -rf ~", "ip link set 'can0; rm -rf ~' up", "set can0;"),
    ],
)
def test_the_socketcan_hint_fits_the_error_and_the_device(
    code: int, channel: str, wanted: str, unwanted: str
) -> None:
    import can

    wrapped = can.CanInitializationError("bind failed")  # python-can may wrap the OSError
    wrapped.__cause__ = OSError(code, "from the kernel")
    for exc in (OSError(code, "from the kernel"), wrapped):
        hint = socketcan_hint(channel, 1_000_000, exc)
        assert wanted in hint and unwanted not in hint, hint


def test_a_socketcan_bus_that_cannot_open_says_what_to_do() -> None:
    """On this machine: no kernel CAN (errno 97) or no vcan device; either way a ConnectionError
    whose hint matches the real errno python-can saw."""
    from hman_driver.config.schema import CanConfig

    channel = "hmannotthere0"
    with pytest.raises(ConnectionError) as e:
        open_bus(CanConfig(), [0x181], interface="socketcan", channel=channel).shutdown()
    msg = str(e.value)
    if "Errno 97" in msg:
        assert "EAFNOSUPPORT" in msg and "ip link" not in msg
    else:
        assert f"ip link set {channel} up type can bitrate" in msg


# ---------------------------------------------------------------------------- Ctrl-C, early failures
def test_ctrl_c_during_set_up_is_one_line_and_130(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    from hman_driver.robot import HMan

    def interrupted(self: HMan, *a: object, **k: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(HMan, "setup", interrupted)
    with caplog.at_level(logging.INFO, logger="hman"):
        assert main(["-v", "check", "--enable"]) == 130
    err = capsys.readouterr().err
    assert err.strip().splitlines()[-1] == "hman check: interrupted" and "Traceback" not in err
    assert any("drives shut down" in r.getMessage() for r in caplog.records)


def test_a_drive_refusing_set_up_is_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from hman_driver.drive import DriveFaultError
    from hman_driver.robot import HMan

    def fault(self: HMan, *a: object, **k: object) -> None:
        raise DriveFaultError("node 1: FAULT (statusword 0x0008) while enabling", 1, 0x2310)

    monkeypatch.setattr(HMan, "setup", fault)
    assert main(["check", "--enable"]) == 1
    err = capsys.readouterr().err
    assert err.strip() == "hman check: node 1: FAULT (statusword 0x0008) while enabling"


def test_an_early_failure_shuts_the_inline_bus_down(caplog: pytest.LogCaptureFixture) -> None:
    """The emulator refusing its object used to leave python-can's "InlineBus was not properly
    shut down" warning behind."""
    from sim_backend import inline_emulator

    with caplog.at_level(logging.WARNING), pytest.raises(KeyError, match="teapot"):
        inline_emulator(load_config(), "teapot")
    gc.collect()
    assert not [r for r in caplog.records if "not properly shut down" in r.getMessage()]


# ---------------------------------------------------------------------------- the feature cache
@pytest.mark.parametrize(
    "content",
    [
        "[1, 2, 3]",
        '{"version": "V", "files": []}',
        '{"version": "V", "files": {"a.mcap": 5}}',
        '{"version": "V", "files": {"a.mcap": {"size": 1, "mtime_ns": 2, "row": {"object": 3}}}}',
        '"just a string"',
    ],
)
def test_a_feature_cache_of_the_wrong_shape_is_ignored_with_a_warning(tmp_path: Path, content: str) -> None:
    from recognition import report

    cache = tmp_path / report.CACHE_NAME
    cache.write_text(content.replace('"V"', json.dumps(report._code_version())))
    warnings: list[str] = []
    assert report.read_cache(cache, report._code_version(), warnings.append) == {}
    assert len(warnings) == 1 and str(cache) in warnings[0]
    table = report.build_table(tmp_path, warn=warnings.append)  # no traceback from the folder either
    assert table.objects == []
