"""The whole stack against the emulator playing each vendor's drive from its own EDS (issue 9):
``hman check --enable`` brings both drives up and reports what it skipped, and a tap trial runs through
the stack to a recorded restitution near the emulated object's truth.

The EDS files are the published ones (tests/fixtures/eds/README.md has their provenance) and
the stack's own config/drive.eds; the emulated drive builds its dictionary from the same file,
so an object the vendor lacks is an SDO abort on the bus exactly as on that drive."""

from __future__ import annotations

import uuid
from pathlib import Path

import can
import pytest
import yaml
from recorded import HEARTBEAT_TIMEOUT_S

from hman_driver.config import config_dir, default_config_path
from realtime.cli import main
from recognition.recording import load
from sim_backend import Emulator

FIXTURES = Path(__file__).parent / "fixtures" / "eds"

# name → (EDS, drives keys on top of config/hman.yaml, what `hman check` must say of motor1)
DRIVES = {
    "own": (config_dir() / "drive.eds", {}, ["device type 0x00020192 (profile 402)", "torque at 1000 per mille: 0.2 N·m"]),
    "epos4": (
        FIXTURES / "maxon_epos4_50-5.eds",
        {},
        [
            "vendor 0x000000FB, product 0x61500000",
            "skipped 0x6072:00 max torque: not in the EDS",
            "skipped 0x608F:01 position encoder resolution: not in the EDS",
            "skipped 0x1801:05 TPDO2 event timer",
        ],
    ),
    "nanotec": (
        FIXTURES / "nanotec_c5-e-2-09.eds",
        # its per-mille torques refer to the rated current: 0x6076 is not in its EDS
        {"torque_reference": "rated_current", "torque_constant_nm_per_a": 0.2},
        ["device type 0x00060192 (profile 402)", "vendor 0x0000026C", "(rated_current)"],
    ),
}


def emulated_restitution(obj: str) -> float:
    """The restitution the emulator draws for ``obj`` in trial 0 with the config's seed (what
    ``hman run`` plays), read from an emulator that is never started."""
    bus = can.Bus(interface="virtual", channel=f"truth-{uuid.uuid4().hex[:8]}")
    try:
        return Emulator(bus, object=obj).surface.restitution
    finally:
        bus.shutdown()


def vendor_config(tmp_path: Path, name: str) -> Path:
    eds, keys, _ = DRIVES[name]
    data = yaml.safe_load(default_config_path().read_text(encoding="utf-8"))
    data["drives"].update({"eds_file": str(eds), "heartbeat_timeout_s": HEARTBEAT_TIMEOUT_S, **keys})
    out = tmp_path / f"{name}.yaml"
    out.write_text(yaml.safe_dump(data), encoding="utf-8")
    return out


@pytest.mark.parametrize("name", sorted(DRIVES))
def test_check_brings_up_the_drive_its_eds_describes(name: str, tmp_path: Path, capsys) -> None:
    assert main(["check", "--enable", "--config", str(vendor_config(tmp_path, name))]) == 0
    out = capsys.readouterr().out
    motor1 = out[out.index("motor1 (node 1): device type") :].split("motor2 (node 2)")[0]
    for line in DRIVES[name][2]:
        assert line in motor1, f"{line!r} not in:\n{motor1}"
    assert "OPERATION ENABLED" in out and "hman check: OK" in out


@pytest.mark.parametrize("name", sorted(DRIVES))
def test_tap_trial_on_the_drive_its_eds_describes(name: str, tmp_path: Path) -> None:
    path = tmp_path / f"{name}.mcap"
    run = ["run", "--object", "sponge", "--actions", "tap", "--pace", "flat-out"]
    assert main([*run, "--config", str(vendor_config(tmp_path, name)), "--record", str(path)]) == 0
    rec = load(path)
    assert rec.status is not None and rec.status["status"] == "completed"
    truth = emulated_restitution("sponge")
    assert rec.restitution is not None
    assert rec.restitution["psi"] == pytest.approx(truth, rel=0.05)
    assert any(Path(n).name == DRIVES[name][0].name for n in rec.attachments)  # the EDS in use is recorded
