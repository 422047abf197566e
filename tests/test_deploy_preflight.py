"""``hman check [--json]``: the preflight on the emulator (healthy, each failure it must name, played
by ``--fault``, and no enable or torque on the bus) and the host/interface checks on facts
written from the kernel's and iproute2's formats.

Expected mapping entries are written from CiA 402 (0x6064 position actual value INTEGER32,
0x6077 torque actual value INTEGER16, 0x6071 target torque INTEGER16, 0x6040 controlword and
0x6041 statusword UNSIGNED16) and CiA 301 (entry = index << 16 | sub << 8 | bit length).
"""

from __future__ import annotations

import json
import resource
import shutil
from pathlib import Path

import pytest

from hman_driver.config import config_dir, load_config
from hman_driver.dryrun import DryRunHMan
from hman_driver.preflight import Preflight, check_drives_and_sensor
from realtime.cli import main
from realtime.host import HostView, check_can_interface, check_host, parse_cpu_list, preemption
from sim_backend import inline_emulator
from tests import test_deploy_dry_run as dry_run
from tests.test_bad_input import without_object
from tests.test_deploy_dry_run import ENABLE_OPERATION_BIT, SDO_RX, controlwords, torques

bus_frames = dry_run.bus_frames  # the fixture capturing what the master sends on the inline bus

SWITCH_ON_BIT = 0x0001  # CiA 402 controlword bit 0

EPOS4 = Path(__file__).parent / "fixtures" / "eds" / "maxon_epos4_50-5.eds"


def preflight(emulator_cfg=None, master_cfg=None, before=None) -> Preflight:  # type: ignore[no-untyped-def]
    """The preflight of a master (``master_cfg``) against the inline emulator (``emulator_cfg``);
    ``before(emulator)`` plays a failure first."""
    emu_cfg = emulator_cfg or load_config()
    bus, emu = inline_emulator(emu_cfg)
    try:
        if before is not None:
            before(emu)
        with DryRunHMan(master_cfg or emu_cfg, bus=bus) as robot:
            return check_drives_and_sensor(robot, wait_s=0.2)
    finally:
        bus.shutdown()


def test_a_healthy_emulated_robot_is_ready(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ready"] is True and out["problems"] == []
    assert set(out) == {"ready", "problems", "nodes", "sensor", "bus", "host"}
    for n in ("1", "2"):
        node = out["nodes"][n]
        assert node["answering"] and node["heartbeat_seen"] and node["identity_matches_eds"]
        assert node["cst_supported"] is True
        assert node["device_type"] == "0x00020192"  # config/drive.eds: 0x1000, profile 402
        pdos = {p["pdo"]: p["objects"] for p in node["pdos"]}
        assert pdos == {
            "RPDO 1": ["0x6071:00/16"],
            "RPDO 2": ["0x6040:00/16"],
            "TPDO 1": ["0x6064:00/32", "0x6077:00/16"],
            "TPDO 2": ["0x6041:00/16"],
        }
        assert node["pdos"][2]["cob_id"] == f"0x18{n}"  # CiA 301 predefined TPDO1 = 0x180 + node
    assert out["sensor"]["serial"] == "EMULATED" and out["sensor"]["status_bits"] == []
    # docs/bus-budget.md: 764.75 bits + the SDO read-back of 0x6071 (2 frames × 135 bits every 20 cycles)
    assert out["bus"]["load_worst_case"] == pytest.approx(0.77825, abs=1e-4)  # 77.8 %


def check_json(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, dict]:  # type: ignore[type-arg]
    """``hman check --json ARGV`` on the built-in emulator: exit code and the JSON it printed."""
    rc = main(["check", "--json", *argv])
    return rc, json.loads(capsys.readouterr().out)


def test_plain_check_enables_nothing_and_sends_no_torque(
    bus_frames: list[tuple[int, bytes]], capsys: pytest.CaptureFixture[str]
) -> None:
    """CiA 402 controlword bit 0 is "switch on" and bit 3 "enable operation" (shutdown 0x06,
    switch on 0x07, enable operation 0x0F): neither is sent, and every target torque is 0."""
    assert main(["check"]) == 0
    out = capsys.readouterr().out
    assert "nothing is enabled, no torque is sent" in out.splitlines()[0]
    assert out.rstrip().endswith("hman check: ready")
    assert [cw for cw in controlwords(bus_frames) if cw & (SWITCH_ON_BIT | ENABLE_OPERATION_BIT)] == []
    assert set(torques(bus_frames)) <= {b"\x00\x00"}
    assert any(cid in SDO_RX for cid, _ in bus_frames)  # it did talk to the drives (SDO)


def test_check_enable_does_enable(bus_frames: list[tuple[int, bytes]], capsys: pytest.CaptureFixture[str]) -> None:
    """The detector above can fail: ``--enable`` sends the enable-operation controlword 0x000F."""
    assert main(["check", "--enable", "--cycles", "5"]) == 0
    assert "this ENABLES both drives" in capsys.readouterr().out
    assert 0x000F in controlwords(bus_frames)


def test_a_missing_node_is_named(capsys: pytest.CaptureFixture[str]) -> None:
    rc, out = check_json(capsys, "--fault", "node-missing:node=2")
    assert rc == 1 and out["ready"] is False
    assert [p["node"] for p in out["problems"]] == [2]
    assert "node 2 (motor2) does not answer" in out["problems"][0]["what"]
    assert out["nodes"]["2"]["answering"] is False and out["nodes"]["1"]["answering"] is True


def test_a_wrong_pdo_mapping_is_named(capsys: pytest.CaptureFixture[str]) -> None:
    """A drive that keeps another object than the one written (0x6041 statusword, UNSIGNED16)
    in TPDO 1's second entry."""
    rc, out = check_json(capsys, "--fault", "wrong-mapping:node=1")
    assert rc == 1
    assert [p["node"] for p in out["problems"]] == [1]
    assert out["problems"][0]["what"] == (
        "node 1 TPDO 1: maps 0x6064:00/32, 0x6041:00/16, config 0x6064:00/32, 0x6077:00/16"
    )


def test_a_drive_that_is_not_its_eds_device_is_named_and_not_configured(capsys: pytest.CaptureFixture[str]) -> None:
    """config/drive.eds [DeviceInfo]: ProductNumber=0x00000402 (VendorNumber 0: not checked); the
    fault's default is the EPOS4 50/5's ProductNumber=0x61500000 (its vendor EDS)."""
    rc, out = check_json(capsys, "--fault", "wrong-identity:node=2")
    assert rc == 1
    assert [(p["node"], p["what"]) for p in out["problems"]] == [
        (2, "node 2: 0x1018 product is 0x61500000, the EDS drive.eds [DeviceInfo] says 0x00000402")
    ]
    assert out["nodes"]["2"]["identity_matches_eds"] is False and "pdos" not in out["nodes"]["2"]


def test_an_eds_without_a_needed_object_is_a_problem_of_each_node(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """0x6077 (torque actual value) is mapped in TPDO 1 of config/hman.yaml: an EDS without it
    cannot be configured; the preflight names it per node instead of stopping at the first."""
    shutil.copy(config_dir() / "hman.yaml", tmp_path)
    (tmp_path / "drive.eds").write_text(without_object((config_dir() / "drive.eds").read_text(), "6077"))
    rc, out = check_json(capsys, "--config", str(tmp_path / "hman.yaml"))
    assert rc == 1
    assert [p["node"] for p in out["problems"]] == [1, 2]
    assert all("0x6077:00 is not in the EDS" in p["what"] for p in out["problems"])


def test_a_sensor_status_bit_is_named(capsys: pytest.CaptureFixture[str]) -> None:
    rc, out = check_json(capsys, "--fault", "sensor-status:bit=6")
    assert rc == 1
    assert [p["node"] for p in out["problems"]] == ["sensor"]
    assert out["problems"][0]["what"].startswith("force sensor: status bit 6 bad_active_calibration (critical")
    assert out["sensor"]["status"] == "0x8040"  # bit 6 and bit 15 "any error" (ATI manual status word)


@pytest.mark.parametrize(
    ("fault", "expected"),
    [
        ("error-frame", "bus: the CAN controller is error-passive (1 error frame(s))"),
        ("bus-off", "bus: a send failed: bus-off"),
    ],
)
def test_bus_error_passive_and_bus_off_are_named(
    fault: str, expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    rc, out = check_json(capsys, "--fault", fault)
    assert rc == 1
    assert [p["node"] for p in out["problems"]] == ["bus"]
    assert out["problems"][0]["what"].startswith(expected), out["problems"]


def test_each_problem_is_printed_with_its_fix(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", "--fault", "sensor-status:bit=6"]) == 1
    lines = capsys.readouterr().out.splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith("problem: force sensor: status bit 6"))
    assert lines[i + 1].startswith("  fix: see the ATI manual's status word table")
    assert lines[-1] == "hman check: NOT READY (1 problem(s))"


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["check", "--cycles", "5"], "--cycles: the zero-torque cycles of --enable"),
        (["check", "--enable", "--json"], "--enable is the bring-up test"),
        (["run", "--fault", "node-missing", "--no-record"], "a preflight fault, played by `hman check` only"),
    ],
)
def test_options_that_do_not_go_together_are_refused(
    argv: list[str], expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and expected in err, err


def test_a_drive_of_another_vendor_than_its_eds_is_named_and_not_configured() -> None:
    base = load_config()
    nodes = [
        {"name": "motor1", "node_id": 1, "motor_sign": 1},
        {"name": "motor2", "node_id": 2, "motor_sign": 1, "eds_file": str(EPOS4)},
    ]
    master = load_config(overrides={"drives": {"nodes": nodes}})
    pf = preflight(emulator_cfg=base, master_cfg=master)
    assert {p.node for p in pf.problems} == {2}
    assert (
        "node 2: 0x1018 vendor is 0x00000000, the EDS maxon_epos4_50-5.eds [DeviceInfo] says 0x000000FB"
        in [p.what for p in pf.problems]
    )
    assert "pdos" not in pf.nodes["2"]  # nothing written into a drive that is not the EDS's


# ---------------------------------------------------------------- host and interface
IP_HEALTHY = """3: can0: <NOARP,UP,LOWER_UP,ECHO> mtu 16 qdisc pfifo_fast state UP mode DEFAULT group default qlen 1000
    link/can  promiscuity 0 minmtu 0 maxmtu 0
    can state ERROR-ACTIVE (berr-counter tx 0 rx 0) restart-ms 100
          bitrate 1000000 sample-point 0.875
"""


def host_pf(tmp_path: Path, **view) -> Preflight:  # type: ignore[no-untyped-def]
    pf = Preflight()
    cfg = load_config(overrides={"loop": {"cpu": 1}})
    v = HostView(root=tmp_path, **view)
    check_host(cfg, pf, strict=True, view=v)
    check_can_interface(cfg, "can0", pf, strict=True, view=v)
    return pf


def sysfs(tmp_path: Path, isolated: str = "1", realtime: str | None = "1") -> Path:
    (tmp_path / "sys/devices/system/cpu").mkdir(parents=True)
    (tmp_path / "sys/devices/system/cpu/isolated").write_text(isolated + "\n")
    if realtime is not None:
        (tmp_path / "sys/kernel").mkdir(parents=True)
        (tmp_path / "sys/kernel/realtime").write_text(realtime + "\n")
    return tmp_path


GOOD_LIMITS = {"rtprio": (95, 95), "memlock": (resource.RLIM_INFINITY,) * 2, "euid": 1000}


def test_a_ready_host_and_interface(tmp_path: Path) -> None:
    pf = host_pf(sysfs(tmp_path), ip_details=IP_HEALTHY, uname_v="#1 SMP PREEMPT_RT", **GOOD_LIMITS)
    assert pf.problems == []
    assert pf.host["preemption"] == "PREEMPT_RT" and pf.host["isolated_cpus"] == [1]
    assert pf.bus["interface"] == {
        "channel": "can0", "up": True, "txqueuelen": 1000, "state": "ERROR-ACTIVE",
        "tx_errors": 0, "rx_errors": 0, "restart_ms": 100, "bitrate": 1000000,
    }  # fmt: skip


@pytest.mark.parametrize(
    ("ip", "expected"),
    [
        (IP_HEALTHY.replace("ERROR-ACTIVE (berr-counter tx 0 rx 0)", "ERROR-PASSIVE (berr-counter tx 128 rx 0)"),
         "bus: can0 is ERROR-PASSIVE (tx errors 128, rx errors 0)"),
        (IP_HEALTHY.replace("ERROR-ACTIVE (berr-counter tx 0 rx 0)", "BUS-OFF (berr-counter tx 248 rx 0)"),
         "bus: can0 is BUS-OFF (tx errors 248, rx errors 0)"),
        (IP_HEALTHY.replace("bitrate 1000000", "bitrate 500000"),
         "bus: can0 runs at 500000 bit/s, can.bitrate_bit_per_s is 1000000"),
        (IP_HEALTHY.replace("restart-ms 100", "restart-ms 0"), "bus: can0 restart-ms is 0"),
        (IP_HEALTHY.replace("qlen 1000", "qlen 10"), "bus: can0 txqueuelen 10 is below 100"),
        (IP_HEALTHY.replace("<NOARP,UP,LOWER_UP,ECHO>", "<NOARP,ECHO>"), "bus: can0 is down"),
    ],
)  # fmt: skip
def test_interface_problems_are_named(tmp_path: Path, ip: str, expected: str) -> None:
    pf = host_pf(sysfs(tmp_path), ip_details=ip, uname_v="#1 SMP PREEMPT_RT", **GOOD_LIMITS)
    assert [p.node for p in pf.problems] == ["bus"]
    assert pf.problems[0].what.startswith(expected), pf.problems[0].what


def test_host_problems_are_named(tmp_path: Path) -> None:
    pf = host_pf(
        sysfs(tmp_path, isolated="", realtime=None),
        ip_details=IP_HEALTHY,
        uname_v="#1 SMP PREEMPT_DYNAMIC Debian 6.1",
        rtprio=(0, 0),
        memlock=(8 << 20, 8 << 20),
        euid=1000,
    )
    whats = [p.what for p in pf.problems]
    assert whats == [
        "host: rtprio limit 0 is below loop.realtime_priority = 80",
        "host: memlock limit 8388608 B is not unlimited (loop.lock_memory is true)",
        "host: loop.cpu = 1 is not isolated (isolated: none)",
        "host: kernel preemption is dynamic:default",
    ]
    assert {p.node for p in pf.problems} == {"host"}


def test_cpu_lists_and_preemption_models(tmp_path: Path) -> None:
    assert parse_cpu_list("1,3-5\n") == {1, 3, 4, 5}
    assert parse_cpu_list("") == set()
    (tmp_path / "proc").mkdir()
    (tmp_path / "proc/cmdline").write_text("BOOT_IMAGE=/vmlinuz preempt=full quiet\n")
    assert preemption(HostView(root=tmp_path, uname_v="#1 SMP PREEMPT_DYNAMIC")) == "dynamic:full"
    assert preemption(HostView(root=tmp_path / "x", uname_v="#1 SMP PREEMPT Debian")) == "full"
    assert preemption(HostView(root=tmp_path / "x", uname_v="#1 SMP Debian")) == "none/voluntary"


def test_on_the_emulator_the_host_is_reported_not_required() -> None:
    pf = Preflight()
    check_host(
        load_config(overrides={"loop": {"cpu": 1}}),
        pf,
        strict=False,
        view=HostView(root=Path("/nonexistent"), uname_v="#1 SMP", rtprio=(0, 0), euid=1000),
    )
    assert pf.problems == [] and pf.host["preemption"] == "none/voluntary"


def test_config_dir_has_the_first_run_overlay() -> None:
    assert (config_dir() / "first-run.yaml").is_file()
