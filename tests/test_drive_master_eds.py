"""The master against real drives' EDS files: what configure() writes, skips and refuses; torque
scaling; safe enable; bring-up (boot-up, fault, STO); NMT state; EDS hygiene.

Expected values come from the standards and the vendor EDS files (tests/fixtures/eds, provenance in
its README), never from the code under test. Vendor drives are played by ``tests/eds_double.py``
(canopen's LocalNode from the vendor EDS); the stack's own drive by the current emulator.
"""

from __future__ import annotations

import logging
import re
import threading
import uuid
from pathlib import Path

import can
import canopen
import pytest
from canopen.objectdictionary import ODVariable
from eds_double import EdsDrive
from test_drive_canopen import Emulator, Master, wait_state

from hman_driver.cia402 import DriveState
from hman_driver.codecs.scaling import (
    milliamps_to_amps,
    permille_to_torque,
    rated_torque_from_wire,
    torque_per_thousand_from_current,
    torque_to_permille,
)
from hman_driver.config import DriveNodeConfig, DrivesConfig, resolve
from hman_driver.drive import Cia402Drive, DriveConfigError, DriveFaultError, DriveTimeoutError
from hman_driver.drive_eds import has, plan_configuration
from hman_driver.heartbeat import HeartbeatMonitor

S = DriveState
FIXTURES = Path(__file__).parent / "fixtures" / "eds"
EPOS4 = str(FIXTURES / "maxon_epos4_50-5.eds")
NANOTEC = str(FIXTURES / "nanotec_c5-e-2-09.eds")
OWN = str(resolve(None, DrivesConfig().eds_file))
ALL_EDS = [OWN, *sorted(str(p) for p in FIXTURES.glob("*.eds"))]
NODE = DriveNodeConfig("motor1", 1)
WHO = "drive motor1 (node 1)"

# Values a real drive reports where its EDS gives no default (EPOS4): device type 0x00020192
# (CiA 402 servo drive), the [DeviceInfo] numbers of its EDS, CST among its modes (0x6502 bit 9).
EPOS4_VALUES = {
    (0x1000, 0): 0x00020192,
    (0x1018, 1): 0x000000FB,
    (0x1018, 2): 0x61500000,
    (0x1018, 3): 0x01700000,
    (0x1018, 4): 0,
    (0x6502, 0): 0x00000380,  # CSP, CSV, CST (bits 7-9)
    (0x6061, 0): 0,
    (0x6064, 0): 0,
    (0x603F, 0): 0,
}
# Nanotec: encoder resolution (no default in its EDS) as set for the HMan motor; 2 A rated current.
NANOTEC_VALUES = {(0x1018, 4): 0, (0x6064, 0): 0, (0x603F, 0): 0, (0x608F, 1): 40000, (0x203B, 1): 2000}


@pytest.fixture
def channel(request: pytest.FixtureRequest) -> str:
    return f"{re.sub(r'[^A-Za-z0-9_]', '_', request.node.name)}-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def master(channel):
    m = Master(channel)
    yield m
    m.close()


def vendor(channel: str, eds: str, values: dict) -> EdsDrive:
    return EdsDrive(channel, 1, eds, values)


def client(master: Master, cfg: DrivesConfig, eds: str) -> Cia402Drive:
    c = Cia402Drive(master.network, cfg.nodes[0], cfg, eds)
    c.node.sdo.RESPONSE_TIMEOUT = 0.5
    return c


# ------------------------------------------------------------------ EDS hygiene
@pytest.mark.parametrize("eds", ALL_EDS, ids=lambda p: Path(p).name)
def test_every_eds_imports_and_declares_what_cst_needs(eds, caplog, recwarn):
    with caplog.at_level(logging.DEBUG, logger="canopen"):
        od = canopen.import_od(eds, 1)
    assert [r.getMessage() for r in caplog.records] == [] and len(recwarn) == 0  # imports cleanly
    for index in (0x6040, 0x6060, 0x6071):
        assert od[index].writable, hex(index)
    for index in (0x6071, 0x6064, 0x6041):
        assert isinstance(od[index], ODVariable) and od[index].pdo_mappable, hex(index)
    assert od[0x6061].readable and od[0x1000].access_type == "ro"
    assert 0x1400 in od and 0x1600 in od and 0x1800 in od and 0x1A00 in od


def objdictgen_rejections(text: str) -> list[str]:
    """Lines CanFestival's objdictgen (eds_utils.ParseEDSFile) refuses, from its source: in every
    section, a line that is neither a comment nor a ``key=value``; and, for a ``key=value`` whose
    key is alphanumeric (others it ignores), a value that starts with ``0x`` / ``-0x`` but is not
    a hexadecimal number (it does ``int(value, 16)`` on it), or is all digits with a leading 0 but
    not octal (``int(value, 8)``)."""
    bad = []
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith((";", "[")):
            continue
        key, sep, value = line.partition("=")
        value = value.strip()
        try:
            if not sep or not key:
                raise ValueError
            if not key.isalnum():
                continue
            if value.startswith(("0x", "-0x")):
                int(value, 16)
            elif value.lstrip("-").isdigit() and value.lstrip("-").startswith("0"):
                int(value, 8)
        except ValueError:
            bad.append(line)
    return bad


def test_own_eds_passes_the_objdictgen_rules():
    assert objdictgen_rejections(Path(OWN).read_text()) == []


def test_the_objdictgen_check_finds_a_comment_starting_with_0x():
    text = "[Comments]\nLines=1\nLine1=0x608F is the encoder resolution\n[1000]\nDefaultValue=0x00020192\n"
    assert objdictgen_rejections(text) == ["Line1=0x608F is the encoder resolution"]


def test_own_eds_has_the_optional_objects_the_master_uses():
    od = canopen.import_od(OWN, 1)
    assert od[0x6072].pdo_mappable and od[0x608F][1].default == 40000
    assert isinstance(od[0x100A].default, str)
    assert 0x1029 not in od  # the stack's own drive does not model the CiA 301 error behaviour


# ------------------------------------------------------------------ what configure() plans
def plan(eds: str, cfg: DrivesConfig) -> list[tuple[int, int]]:
    od = canopen.import_od(eds, 1)
    return [(s.index, s.subindex) for s in plan_configuration(od, cfg, cfg.torque_for(cfg.nodes[0]), WHO)]


def test_epos4_skips_torque_limit_encoder_and_tpdo_event_timer():
    # EPOS4 EDS: no 0x6072, no 0x608F, TPDO records 0x1800-0x1803 with sub-indices 0-3 only.
    assert plan(EPOS4, DrivesConfig()) == [(0x6072, 0), (0x608F, 1), (0x1801, 5)]


def test_own_eds_skips_only_the_error_behaviour():
    assert plan(OWN, DrivesConfig()) == [(0x1029, 1)]


def test_nanotec_needs_rated_current_scaling():
    # No 0x6076 in the Nanotec EDS: per mille of the rated torque is impossible there.
    with pytest.raises(ValueError, match=r"0x6076:00 is not in the EDS; needed for torque scaling"):
        plan(NANOTEC, DrivesConfig())
    cfg = DrivesConfig(torque_reference="rated_current", torque_constant_nm_per_a=0.05)
    assert plan(NANOTEC, cfg) == []


def without_section(eds: str, index: int, tmp_path: Path) -> str:
    """The EDS with object ``index`` (and its sub-indices) removed, as a vendor without it."""
    text = Path(eds).read_text()
    name = f"{index:04X}"
    text = re.sub(rf"^\[{name}(sub[0-9A-Fa-f]+)?\]\n(?:(?!\[).*\n)*", "", text, flags=re.M)
    text = re.sub(rf"^\d+=0x{name}\n", "", text, flags=re.M | re.I)
    out = tmp_path / f"without_{name}.eds"
    out.write_text(text)
    return str(out)


def test_drive_without_cst_is_refused_before_any_sdo_and_never_enabled(channel, master, tmp_path):
    cfg = DrivesConfig()
    emu = Emulator(channel, cfg).start()
    try:
        eds = without_section(OWN, 0x6071, tmp_path)
        c = client(master, cfg, eds)
        with pytest.raises(DriveConfigError) as err:
            c.configure()
        msg = str(err.value)
        assert msg.startswith("drive motor1 (node 1): refused before any enable: 0x6071:00 is not in the EDS")
        assert "cyclic synchronous torque: the torque command by RPDO" in msg and "without_6071.eds" in msg
        assert emu.drives[0].state is S.SWITCH_ON_DISABLED and emu.drives[0].mode_display == 0
        assert emu.drives[0].nmt_state == "PRE-OPERATIONAL" and c.read(0x1017) == 0  # nothing written
    finally:
        emu.stop()


def with_key(index: int, key: str, value: str, tmp_path: Path) -> str:
    """Our EDS with ``key`` of object ``index`` set to ``value``, as another vendor's might read."""
    text = re.sub(
        rf"(\[{index:04X}\]\n(?:(?!\[).*\n)*?){key}=\S+", rf"\g<1>{key}={value}", Path(OWN).read_text()
    )
    out = tmp_path / f"{index:04X}_{key}.eds"
    out.write_text(text)
    return str(out)


@pytest.mark.parametrize(
    ("index", "key", "value", "message"),
    [
        (0x6064, "PDOMapping", "0", r"0x6064:00 is not PDO-mappable in the EDS .*position feedback"),
        (
            0x6502,
            "DefaultValue",
            "0x00000100",
            r"0x6502:00 .*0x00000100 .*bit 9 \(cyclic synchronous torque\) is clear",
        ),
        (
            0x6071,
            "AccessType",
            "ro",
            r"0x6071:00 is not writable in the EDS \(AccessType ro\); needed for cyclic",
        ),
    ],
)
def test_eds_without_what_cst_needs_is_refused(tmp_path, index, key, value, message):
    with pytest.raises(ValueError, match=message):
        plan(with_key(index, key, value, tmp_path), DrivesConfig())


# ------------------------------------------------------------------ against the vendor doubles
def test_epos4_set_up_writes_only_what_its_eds_has(channel, master, caplog):
    drive = vendor(channel, EPOS4, EPOS4_VALUES)
    try:
        c = client(master, DrivesConfig(), EPOS4)
        assert c.await_boot() == "answers SDO"
        with caplog.at_level(logging.WARNING, logger="hman_driver.drive"):
            c.configure()
        lines = [r.getMessage() for r in caplog.records if r.name == "hman_driver.drive"]
        assert len(lines) == 3
        assert lines[0].startswith(
            "drive motor1 (node 1): 0x6072:00 max torque: not in the EDS; the software torque"
        )
        assert "0x608F:01 position encoder resolution" in lines[1] and "40000" in lines[1]
        assert lines[2].startswith(
            "drive motor1 (node 1): 0x1801:05 TPDO2 event timer: not in the EDS; TPDO2 is sent"
        )
        written = {(i, s) for i, s, _ in drive.writes}
        assert not any(i in (0x6072, 0x608F) for i, _ in written) and (0x1801, 5) not in written
        assert drive.wrote(0x6076) == [200]  # 0.2 N·m rated torque in mN·m (CiA 402-2)
        assert drive.wrote(0x1029, 1) == [0]  # communication error → PRE-OPERATIONAL
        assert drive.wrote(0x1016, 1) == [0x007F0064]  # master node 0x7F, 100 ms (CiA 301 layout)
        assert drive.wrote(0x6060) == [10] and drive.get(0x6061) == 10
        assert c.identity == {
            "device type": 0x00020192,
            "vendor": 0xFB,
            "product": 0x61500000,
            "revision": 0x01700000,
        }
        assert c.describe() == [
            "motor1 (node 1): device type 0x00020192 (profile 402); vendor 0x000000FB, product 0x61500000, "
            "revision 0x01700000; no software version 0x100A",
            "  EDS maxon_epos4_50-5.eds; torque at 1000 per mille: 0.2 N·m (rated_torque)",
            *[f"  skipped {line.split(': ', 1)[1]}" for line in lines],
        ]
        c.enable()
        assert drive.get(0x6041) == 0x0237
        # 0x6071 = 0 before the first controlword of the walk
        first_cw = next(k for k, (i, _, _) in enumerate(drive.writes) if i == 0x6040)
        zero = [k for k, (i, _, v) in enumerate(drive.writes) if i == 0x6071 and v == 0]
        assert zero and zero[0] < first_cw
    finally:
        drive.close()


def test_nanotec_set_up_scales_torque_by_rated_current(channel, master):
    drive = vendor(channel, NANOTEC, NANOTEC_VALUES)
    try:
        cfg = DrivesConfig(torque_reference="rated_current", torque_constant_nm_per_a=0.05)
        c = client(master, cfg, NANOTEC)
        c.configure()  # device type 0x00060192 (the Nanotec EDS default) is a 402 device
        assert c.skipped == ()
        assert c.rated_torque_nm == pytest.approx(0.1)  # 2000 mA × 0.05 N·m/A
        assert c.identity["device type"] == 0x00060192 and c.identity["software"] == "FIR-v2213-B1031134"
        assert drive.wrote(0x6072) == [3000]
        assert c.describe() == [
            "motor1 (node 1): device type 0x00060192 (profile 402); vendor 0x0000026C, product 0x00000011, "
            "revision 0x08A50000; software 'FIR-v2213-B1031134'",
            "  EDS nanotec_c5-e-2-09.eds; torque at 1000 per mille: 0.1 N·m (rated_current)",
            "  skipped nothing: the EDS has every object used",
        ]
    finally:
        drive.close()


def test_nanotec_with_rated_torque_is_refused_naming_the_object(channel, master):
    drive = vendor(channel, NANOTEC, NANOTEC_VALUES)
    try:
        with pytest.raises(DriveConfigError, match=r"node 1.*0x6076:00 is not in the EDS; needed for torque"):
            client(master, DrivesConfig(), NANOTEC).configure()
        assert drive.writes == []
    finally:
        drive.close()


def test_drive_that_stays_switch_on_disabled_says_so(channel, master):
    drive = vendor(channel, EPOS4, EPOS4_VALUES)
    drive.ignore_controlword = True  # its enable input (STO) is off
    try:
        c = client(master, DrivesConfig(state_timeout_s=0.1), EPOS4)
        with pytest.raises(DriveTimeoutError) as err:
            c.enable()
        msg = str(err.value)
        assert "node 1" in msg and "stayed in SWITCH ON DISABLED" in msg and "STO" in msg
    finally:
        drive.close()


def test_drive_that_stays_in_fault_reports_code_and_emcy(channel, master):
    drive = vendor(channel, EPOS4, {**EPOS4_VALUES, (0x6041, 0): 0x0208, (0x603F, 0): 0x7305})
    drive.ignore_controlword = True  # the fault does not go away
    try:
        c = client(master, DrivesConfig(state_timeout_s=0.1), EPOS4)
        # EMCY 0x7305 (incremental sensor 1), error register 0x81 (generic + manufacturer)
        drive.network.send_message(0x81, bytes([0x05, 0x73, 0x81, 0, 0, 0, 0, 0]))
        c.wait_emcy(0x7305)
        with pytest.raises(DriveFaultError) as err:
            c.enable()
        msg = str(err.value)
        assert "still in FAULT" in msg and "0x603F = 0x7305" in msg and "last EMCY: node 1 EMCY 0x7305" in msg
        assert err.value.error_code == 0x7305
        assert drive.wrote(0x6040) == [0x00, 0x80]  # exactly one fault reset (rising edge of bit 7)
    finally:
        drive.close()


def test_the_master_sees_exactly_the_sub_indices_the_eds_declares():
    """drive_eds.has is also the emulated drive's look-up (test_emulated_drive_eds.py::
    test_missing_sub_indices_abort has its SDO aborts): canopen's ODArray invents any member
    1..255 on access, which made the master believe in 0x1016:03 the EPOS4 does not have."""
    od = canopen.import_od(EPOS4, 1)
    # From the EDS text: [1016] SubNumber=3 (sub 0..2, an ARRAY); [1800] SubNumber=4 (0..3, a
    # RECORD); 0x6040 a plain VAR; no [6072].
    assert has(od, 0x1016, 2) and not has(od, 0x1016, 3)
    assert has(od, 0x1800, 3) and not has(od, 0x1800, 5)
    assert has(od, 0x6040) and not has(od, 0x6040, 1)
    assert not has(od, 0x6072)
    assert len(od[0x1016].subindices) == 3  # asking did not add a member


# ------------------------------------------------------------------ boot-up
class BootsOnReset(can.Listener):
    """A node that is silent (no SDO answer) until an NMT reset node, then sends its boot-up."""

    def __init__(self, channel: str, node_id: int, boots: bool) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.node_id, self.boots = node_id, boots
        self.nmt: list[bytes] = []
        self._cond = threading.Condition()
        self.notifier = can.Notifier(self.bus, [self], 0.02)

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == 0x000:
            with self._cond:
                self.nmt.append(bytes(msg.data))
                self._cond.notify_all()
            if self.boots and bytes(msg.data) == bytes([0x81, self.node_id]):
                self.bus.send(
                    can.Message(arbitration_id=0x700 + self.node_id, data=b"\x00", is_extended_id=False)
                )

    def nmt_commands(self, n: int, timeout: float = 3.0) -> list[bytes]:
        """The NMT commands received, once there are ``n`` (or ``timeout`` passed)."""
        with self._cond:
            self._cond.wait_for(lambda: len(self.nmt) >= n, timeout)
            return list(self.nmt)

    def close(self) -> None:
        self.notifier.stop(1.0)
        self.bus.shutdown()


@pytest.mark.parametrize("boots", [True, False])
def test_boot_wait_retries_once_with_nmt_reset_node(channel, master, boots):
    node = BootsOnReset(channel, 9, boots)
    cfg = DrivesConfig(boot_timeout_s=0.2, sdo_timeout_s=0.05)
    try:
        c = Cia402Drive(master.network, DriveNodeConfig("ghost", 9), cfg, OWN)
        if boots:
            assert c.await_boot() == "boot-up after NMT reset node"
        else:
            with pytest.raises(
                DriveTimeoutError, match=r"node 9\): no boot-up within 0.2 s, nor .* NMT reset node"
            ):
                c.await_boot()
        assert node.nmt_commands(1) == [bytes([0x81, 9])]  # CiA 301 NMT: command 0x81 reset node, node id
    finally:
        node.close()


def test_a_heard_boot_up_needs_no_probe(channel, master):
    c = Cia402Drive(master.network, DriveNodeConfig("m", 5), DrivesConfig(), OWN)
    sender = can.Bus(interface="virtual", channel=channel)
    try:
        sender.send(can.Message(arbitration_id=0x705, data=b"\x00", is_extended_id=False))
        master.log.wait(0x705)
        assert c.await_boot() == "boot-up"
    finally:
        sender.shutdown()


# ------------------------------------------------------------------ against the current emulator
@pytest.fixture
def emu(channel, master):
    e = Emulator(channel, DrivesConfig()).start()
    yield e
    e.stop()


def test_stale_target_torque_is_zeroed_before_enable(master, emu):
    cfg = DrivesConfig()
    c = client(master, cfg, OWN)
    c.configure()
    c.start()
    emu.drives[0].node.sdo[0x6071].raw = 500  # the drive kept a stale target torque (‰)
    assert c.read(0x6071) == 500
    c.enable()
    assert emu.drives[0].state is S.OPERATION_ENABLED
    assert c.read(0x6071) == 0 and emu.drives[0].torque_command_nm == 0.0
    master.sync()
    master.log.wait(0x181)
    assert emu.drives[0].torque_command_nm == 0.0  # no torque until the loop commands one


def test_mode_request_is_idempotent(master, emu):
    c = client(master, DrivesConfig(), OWN)
    drive = emu.drives[0]
    original = drive._sdo_setters[0x6060]
    calls: list[int] = []

    def counting(mode: int) -> None:
        calls.append(mode)
        original(mode)

    drive._sdo_setters[0x6060] = counting
    c.configure()
    c.request_cst()
    c.configure()  # a second set-up of a drive already in CST: no mode write, no error
    assert calls == [10] and drive.mode_display == 10


def test_error_behaviour_written_when_the_eds_has_it(channel, master):
    drive = vendor(channel, NANOTEC, {**NANOTEC_VALUES, (0x1029, 1): 2})  # someone left "stopped" there
    try:
        cfg = DrivesConfig(torque_reference="rated_current", torque_constant_nm_per_a=0.05)
        client(master, cfg, NANOTEC).configure()
        assert drive.wrote(0x1029, 1) == [0] and drive.get(0x1029, 1) == 0  # CiA 301: 0 = pre-operational
    finally:
        drive.close()


def test_fault_reset_once_then_enabled(master, emu):
    c = client(master, DrivesConfig(), OWN)
    c.configure()
    emu.drives[0].inject_fault(0x4310)
    wait_state(c, S.FAULT)
    c.enable()
    assert emu.drives[0].state is S.OPERATION_ENABLED


# ------------------------------------------------------------------ torque scaling, by hand
def test_torque_scaling_hand_computed():
    # rated torque 0x6076 = 200 mN·m → 0.2 N·m at 1000 ‰; 0.05 N·m is 250 ‰
    rated = rated_torque_from_wire(200)
    assert rated == 0.2 and torque_to_permille(0.05, rated) == 250
    # rated current 0x203B:01 = 2000 mA, k_t = 0.05 N·m/A → 0.1 N·m at 1000 ‰; 0.01 N·m is 100 ‰
    per_thousand = torque_per_thousand_from_current(milliamps_to_amps(2000), 0.05)
    assert per_thousand == pytest.approx(0.1)
    assert torque_to_permille(0.01, per_thousand) == 100 and torque_to_permille(-0.0333, per_thousand) == -333
    assert permille_to_torque(-333, per_thousand) == pytest.approx(-0.0333)
    # explicit: 1.5 N·m at 1000 ‰, 0.75 N·m is 500 ‰
    assert torque_to_permille(0.75, 1.5) == 500


def test_torque_scaling_per_node_override():
    cfg = DrivesConfig(
        nodes=(
            DriveNodeConfig("motor1", 1),
            DriveNodeConfig(
                "motor2", 2, eds_file="n.eds", torque_reference="rated_current", torque_constant_nm_per_a=0.07
            ),
        )
    )
    assert cfg.torque_for(cfg.nodes[0]).reference == "rated_torque"
    t2 = cfg.torque_for(cfg.nodes[1])
    assert (t2.reference, t2.torque_constant_nm_per_a) == ("rated_current", 0.07)
    with pytest.raises(
        ValueError, match="motor1: torque_reference rated_current needs torque_constant_nm_per_a"
    ):
        DrivesConfig(torque_reference="rated_current")
    with pytest.raises(ValueError, match="explicit needs rated_torque_nm"):
        DrivesConfig(torque_reference="explicit", rated_torque_nm=None)


# ------------------------------------------------------------------ NMT state from heartbeats
def test_heartbeat_monitor_reports_the_nmt_state_byte():
    hb = HeartbeatMonitor([1, 2], 0.1)
    hb.feed(0x701, b"\x05", 0.0)
    hb.feed(0x702, b"\x7f", 0.0)  # CiA 301: 0x7F pre-operational
    assert (hb.state_code(1), hb.state_code(2)) == (5, 127)
    assert hb.state(2) == "PRE-OPERATIONAL"
    hb.feed(0x702, b"\x84", 0.01)  # toggle bit 7 set, state 4 stopped
    assert hb.state(2) == "STOPPED"


def test_cli_reports_a_refused_drive_in_one_line(monkeypatch, capsys):
    import realtime.cli.check_cmd as check_cmd
    from realtime.cli import main

    message = "drive motor1 (node 1): refused before any enable: 0x6071:00 is not in the EDS; needed for ..."

    def refuse(args):  # what HMan.setup raises for such a drive
        raise DriveConfigError(message, 1)

    monkeypatch.setattr(check_cmd, "run", refuse)
    assert main(["check"]) == 1
    assert capsys.readouterr().err == f"hman check: {message}\n"


def test_torque_scaling_keys_from_yaml(tmp_path):
    from hman_driver.config import ConfigError, HManConfig
    from hman_driver.config.loader import load_dataclass

    good = tmp_path / "good.yaml"
    good.write_text(
        "drives:\n  nodes:\n    - {name: motor1, node_id: 1}\n"
        "    - {name: motor2, node_id: 2, eds_file: n.eds, torque_reference: rated_current,"
        " torque_constant_nm_per_a: 0.05}\n"
    )
    drives = load_dataclass(HManConfig, good).drives
    assert drives.torque_for(drives.nodes[1]).reference == "rated_current"
    assert drives.torque_for(drives.nodes[0]).reference == "rated_torque"
    typo = tmp_path / "typo.yaml"
    typo.write_text("drives:\n  torque_reference: rated_curent\n")
    with pytest.raises(
        ConfigError, match=r"typo.yaml: drives.torque_reference = 'rated_curent': expected one of"
    ):
        load_dataclass(HManConfig, typo)
    no_kt = tmp_path / "no_kt.yaml"
    no_kt.write_text("drives:\n  torque_reference: rated_current\n")
    with pytest.raises(
        ConfigError, match=r"drive motor1: torque_reference rated_current needs torque_constant"
    ):
        load_dataclass(HManConfig, no_kt)
