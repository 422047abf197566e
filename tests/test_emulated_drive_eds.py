"""The emulated drive playing vendors' own EDS files, CiA 301 error behaviour, stale torque and the
bring-up behaviours of real drives.

SDO exchanges are byte-level frames written by hand from CiA 301 (expedited upload request
``0x40 idx-lo idx-hi sub 00 00 00 00``; abort ``0x80 idx-lo idx-hi sub`` + abort code little-endian;
expedited upload response ``0x43``/``0x4B``/``0x4F`` for 4/2/1 data bytes), against the drive
playing the vendor EDS files in ``tests/fixtures/eds`` (provenance in their README); canopen's
``RemoteNode`` is the foreign master for the rest. Everything runs synchronously (frames handed to
the drive, its replies read back with ``recv(timeout=0)``): no thread, no sleep.
"""

from __future__ import annotations

import re
import time
import uuid
from dataclasses import replace
from pathlib import Path

import can
import canopen
import pytest
from canopen.sdo import SdoAbortedError

from hman_driver.cia402 import DriveState
from hman_driver.config import DriveNodeConfig, DrivesConfig, load_config, resolve
from sim_backend import inline_emulator
from sim_backend.nodes import EmulatedDrive

S = DriveState
FIXTURES = Path(__file__).parent / "fixtures" / "eds"
EPOS4 = FIXTURES / "maxon_epos4_50-5.eds"
NANOTEC = FIXTURES / "nanotec_c5-e-2-09.eds"
OURS = resolve(None, DrivesConfig().eds_file)
CFG = DrivesConfig()  # rated_torque_nm 0.2, max_torque_permille 3000
MASTER_HB = 0x700 + CFG.master_node_id


class Bench:
    """One emulated drive (node 1) on a virtual bus, driven by direct calls; ``rx`` hears it."""

    def __init__(self, channel: str, eds: Path | str, **kwargs: object) -> None:
        self.channel = channel
        self.rx = can.Bus(interface="virtual", channel=channel)
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.network = canopen.Network(self.bus)
        self.drive = EmulatedDrive(self.network, DriveNodeConfig("m1", 1), CFG, eds, **kwargs)
        self.sdo = self.drive.node.sdo  # local access to its dictionary

    def frames(self) -> list[can.Message]:
        out = []
        while (msg := self.rx.recv(timeout=0)) is not None:
            out.append(msg)
        return out

    def request(self, data: bytes) -> bytes | None:
        """One SDO request frame to node 1; the drive's answer (or None)."""
        self.frames()
        self.network.notify(0x601, bytearray(data), 0.0)
        answers = [m for m in self.frames() if m.arbitration_id == 0x581]
        assert len(answers) <= 1
        return bytes(answers[0].data) if answers else None

    def nmt(self, command: int) -> None:
        self.network.notify(0x000, bytearray((command, 1)), 0.0)

    def enable(self) -> None:
        self.sdo[0x6060].raw = 10
        for cw in (0x06, 0x07, 0x0F):
            self.sdo[0x6040].raw = cw
        assert self.drive.state is S.OPERATION_ENABLED

    def close(self) -> None:
        self.drive.close()
        self.bus.shutdown()
        self.rx.shutdown()


@pytest.fixture
def bench(request: pytest.FixtureRequest):
    benches: list[Bench] = []

    def make(eds: Path | str, **kwargs: object) -> Bench:
        channel = f"{re.sub(r'[^A-Za-z0-9_]', '_', request.node.name)}-{uuid.uuid4().hex[:8]}"
        benches.append(Bench(channel, eds, **kwargs))
        return benches[-1]

    yield make
    for b in benches:
        b.close()


def upload(index: int, sub: int) -> bytes:
    return bytes((0x40, index & 0xFF, index >> 8, sub, 0, 0, 0, 0))


# ------------------------------------------------------------------ the vendor's dictionary
def test_epos4_has_no_max_torque_object(bench):
    b = bench(EPOS4)
    assert b.request(upload(0x6072, 0)) == bytes.fromhex("8072600000000206")  # 0x06020000


def test_nanotec_has_no_rated_torque_object(bench):
    b = bench(NANOTEC)
    assert b.request(upload(0x6076, 0)) == bytes.fromhex("8076600000000206")


def test_missing_sub_indices_abort(bench):
    b = bench(EPOS4)
    # TPDO1 comm record of the EPOS4: sub-indices 0..3, no event timer.
    assert b.request(upload(0x1800, 5)) == bytes.fromhex("8000180511000906")  # 0x06090011
    # Expedited download of 0x1800:05 = 100 (0x2B: 2 data bytes).
    assert b.request(bytes.fromhex("2B00180564000000")) == bytes.fromhex("8000180511000906")
    # A plain variable has no sub-index 1; 0x1016 (consumer heartbeat array) has 0..2 only.
    assert b.request(upload(0x6040, 1)) == bytes.fromhex("8040600111000906")
    assert b.request(upload(0x1016, 3)) == bytes.fromhex("8016100311000906")


def test_device_identity_from_the_eds(bench):
    nanotec = bench(NANOTEC)
    # 0x1000 = 0x00060192 (profile 402 in the low 16 bits), 4 bytes: 0x43.
    assert nanotec.request(upload(0x1000, 0)) == bytes.fromhex("4300100092010600")
    # 0x1018:01 vendor id 620 = 0x26C (the EDS's default).
    assert nanotec.request(upload(0x1018, 1)) == bytes.fromhex("43181001" "6c020000")
    epos4 = bench(EPOS4)
    # The EPOS4 EDS gives 0x1018 no default; [DeviceInfo] VendorNumber 0xFB, ProductNumber
    # 0x61500000, RevisionNumber 0x01700000.
    assert epos4.request(upload(0x1018, 1)) == bytes.fromhex("43181001fb000000")
    assert epos4.request(upload(0x1018, 2)) == bytes.fromhex("4318100200005061")
    assert epos4.request(upload(0x1018, 3)) == bytes.fromhex("4318100300007001")


def test_vendor_default_mappings_load_and_run(bench):
    """The EPOS4's default RPDO3 maps target position 0x607A, which the plant does not use."""
    b = bench(EPOS4)
    assert b.drive.rx_cob_ids == {0x201}  # RPDO2..4 are invalid by default ($NODEID+0x80000x00)
    b.sdo[0x1402][1].raw = 0x401
    b.nmt(0x01)
    b.enable()
    b.frames()
    b.drive.handle_frame(0x401, bytes.fromhex("0f00" "78563412"), 0.0)  # controlword + 0x607A
    b.drive.on_sync(0.001)
    assert b.sdo[0x607A].raw == 0x12345678
    assert b.drive.state is S.OPERATION_ENABLED


def test_foreign_master_sees_the_vendor_dictionary(bench):
    """canopen's RemoteNode with the EPOS4 EDS, against the drive answering from its own thread
    (canopen's notifier on the drive's network)."""
    b = bench(EPOS4)
    master = canopen.Network()
    master.connect(interface="virtual", channel=b.channel)
    b.network.notifier = can.Notifier(b.bus, b.network.listeners, 0.05)
    try:
        node = canopen.RemoteNode(1, str(EPOS4))
        node.sdo.RESPONSE_TIMEOUT = 2.0
        master.add_node(node)
        assert node.sdo[0x1018][1].raw == 0xFB
        assert node.sdo[0x6076].raw == round(CFG.rated_torque_nm * 1000)  # the emulated motor's
        with pytest.raises(SdoAbortedError, match="0x06010002"):
            node.sdo[0x1005].raw = 0x81  # COB-ID SYNC is const on the EPOS4
        with pytest.raises(SdoAbortedError, match="0x06020000"):
            node.sdo.upload(0x608F, 1)  # no position encoder resolution
        with pytest.raises(SdoAbortedError, match="0x06090011"):
            node.sdo.download(0x1800, 5, b"\x0a\x00")  # no TPDO event timer
        node.sdo[0x1800][1].raw = 0x80000181  # the PDO rules hold for a vendor's records too
        node.sdo[0x1A00][0].raw = 0
        node.sdo[0x1A00][1].raw = 0x60640020
        node.sdo[0x1A00][0].raw = 1
        node.sdo[0x1800][1].raw = 0x181
        assert b.drive.tx_cob_ids[0] == 0x181
    finally:
        b.network.notifier.stop()
        master.disconnect()


def test_torque_in_per_mille_of_rated_current(bench):
    """Nanotec: no 0x6076; 0x203B:01 (nominal current) defaults to 1000 mA, so with the config's
    0.2 N·m rated torque the emulated motor's constant is 0.2 N·m/A."""
    b = bench(NANOTEC)
    assert b.sdo[0x203B][1].raw == 1000
    b.enable()
    b.sdo[0x6071].raw = 500
    assert b.drive.torque_command_nm == pytest.approx(0.1)
    b.sdo[0x203B][1].raw = 2000  # twice the rated current: twice the torque per mille
    assert b.drive.torque_command_nm == pytest.approx(0.2)
    b.sdo[0x6072].raw = 100  # the Nanotec does have a max torque: 100 ‰ (its EDS default)
    assert b.drive.torque_command_nm == pytest.approx(100 * 2.0 * 0.2 / 1000)


def test_torque_constant_and_rated_current_given(bench):
    b = bench(NANOTEC, rated_current_a=2.5, torque_constant_nm_per_a=0.04)
    b.enable()
    b.sdo[0x6072].raw = 1000
    b.sdo[0x6071].raw = 400
    assert b.drive.torque_command_nm == pytest.approx(0.4 * 2.5 * 0.04)
    assert b.sdo[0x6075].raw == 2500  # CiA 402 motor rated current, mA


def test_no_max_torque_object_means_no_clipping(bench):
    b = bench(EPOS4)
    b.enable()
    b.sdo[0x6071].raw = 5000  # 5 x rated: the config's 3000 ‰ limit has no object to live in
    assert b.drive.torque_command_nm == pytest.approx(5.0 * CFG.rated_torque_nm)
    ours = bench(OURS)
    ours.enable()
    ours.sdo[0x6071].raw = 5000
    assert ours.drive.torque_command_nm == pytest.approx(3.0 * CFG.rated_torque_nm)  # 0x6072


def test_eds_without_a_torque_reference_is_refused(bench, tmp_path):
    text = NANOTEC.read_text(encoding="latin-1").replace("[203B]", "[2F3B]").replace("[203Bsub", "[2F3Bsub")
    eds = tmp_path / "no_current.eds"
    eds.write_text(text, encoding="latin-1")
    with pytest.raises(ValueError, match=r"no_current\.eds has no rated torque 0x6076 and no rated current"):
        bench(eds)


# ------------------------------------------------------------------ CiA 301 error behaviour
def watch_master(b: Bench, t0: float, timeout_ms: int = 100) -> None:
    """Consumer 0x1016:01 on the master's heartbeat, OPERATIONAL, one heartbeat seen at ``t0``."""
    b.sdo[0x1016][1].raw = CFG.master_node_id << 16 | timeout_ms
    b.nmt(0x01)
    b.drive.poll(t0)
    b.drive.handle_frame(MASTER_HB, b"\x05", 0.0)
    b.drive.heartbeat_received(t0)


def silence(b: Bench, t0: float, seconds: float) -> None:
    """Poll every 20 ms (the emulator's pace) while the master says nothing."""
    steps = round(seconds / 0.02)
    for k in range(1, steps + 1):
        b.drive.poll(t0 + 0.02 * k)


@pytest.mark.parametrize(("behaviour", "nmt_after"), [(0, "PRE-OPERATIONAL"), (1, "OPERATIONAL"), (2, "STOPPED")])
def test_error_behaviour_on_heartbeat_timeout(bench, behaviour, nmt_after):
    b = bench(NANOTEC)  # has 0x1029:01, default 0
    b.sdo[0x1029][1].raw = behaviour
    b.sdo[0x6007].raw = 3  # quick stop
    b.enable()
    watch_master(b, 100.0)
    b.frames()
    silence(b, 100.0, 0.08)
    assert b.drive.nmt_state == "OPERATIONAL" and b.drive.consumer_timeouts == 0
    silence(b, 100.08, 0.06)  # 140 ms after the last heartbeat
    assert b.drive.consumer_timeouts == 1
    assert b.drive.nmt_state == nmt_after
    assert b.drive.state is S.SWITCH_ON_DISABLED  # 0x6007 = 3: quick stop (option 2), then 12
    emcy = [m for m in b.frames() if m.arbitration_id == 0x081]
    assert [bytes(m.data) for m in emcy] == [bytes.fromhex("3081117f00000000")]  # 0x8130, reg 0x11, node 0x7F
    hb = [m for m in b.frames() if m.arbitration_id == 0x701]
    assert hb == []  # no producer configured (0x1017 = 0)


def test_error_behaviour_default_from_the_eds(bench):
    b = bench(NANOTEC)  # 0x1029:01 DefaultValue 0: pre-operational
    b.sdo[0x1017].raw = 10
    watch_master(b, 50.0)
    silence(b, 50.0, 0.14)
    assert b.drive.nmt_state == "PRE-OPERATIONAL"
    b.frames()
    b.drive.poll(50.2)
    assert [bytes(m.data) for m in b.frames() if m.arbitration_id == 0x701] == [b"\x7f"]


def test_no_error_behaviour_object_no_nmt_change(bench):
    b = bench(OURS)  # config/drive.eds has no 0x1029
    assert b.request(upload(0x1029, 1)) == bytes.fromhex("8029100100000206")
    watch_master(b, 10.0)
    silence(b, 10.0, 0.14)
    assert b.drive.consumer_timeouts == 1 and b.drive.nmt_state == "OPERATIONAL"


def test_error_behaviour_values_outside_cia301_are_refused(bench):
    b = bench(NANOTEC)
    # Expedited download 0x1029:01 = 3 (1 byte: 0x2F) → abort 0x06090030.
    assert b.request(bytes.fromhex("2F29100103000000")) == bytes.fromhex("8029100130000906")
    assert b.request(bytes.fromhex("2F29100102000000")) == bytes.fromhex("6029100100000000")


# ------------------------------------------------------------------ stale torque
def test_stale_target_torque_acts_on_enable(bench):
    """A drive keeps its last 0x6071 across disable and enable and applies it in CST as soon as
    it is OPERATION ENABLED, unless something zeroes it first (the master's job)."""
    b = bench(OURS)
    b.enable()
    b.sdo[0x6071].raw = 300
    assert b.drive.torque_command_nm == pytest.approx(0.3 * CFG.rated_torque_nm)
    b.sdo[0x6040].raw = 0x06  # shutdown: no torque while not enabled
    assert b.drive.torque_command_nm == 0.0
    assert b.sdo[0x6071].raw == 300
    b.sdo[0x6040].raw = 0x07
    b.sdo[0x6040].raw = 0x0F
    assert b.drive.torque_command_nm == pytest.approx(0.06)


def test_sync_rpdo_zero_acts_only_at_the_next_sync(bench):
    b = bench(OURS)
    b.nmt(0x01)
    b.enable()
    b.sdo[0x6071].raw = 300
    rpdo = 0x401  # RPDO3 of config/drive.eds: controlword + 0x6071, synchronous
    b.drive.handle_frame(rpdo, bytes.fromhex("0f00" "0000"), 0.0)
    assert b.drive.torque_command_nm == pytest.approx(0.06)  # received, not yet actuated
    b.drive.on_sync(0.001)
    assert b.drive.torque_command_nm == 0.0


# ------------------------------------------------------------------ bring-up behaviours
def test_sto_off_cannot_leave_switch_on_disabled(bench):
    b = bench(OURS, enable_input=False)
    assert b.drive.state is S.SWITCH_ON_DISABLED
    assert b.drive.statusword & 0x10 == 0  # voltage enabled: no
    b.sdo[0x6040].raw = 0x06
    assert b.drive.state is S.SWITCH_ON_DISABLED
    b.drive.set_enable_input(True)
    b.enable()
    b.sdo[0x6071].raw = 100
    b.drive.set_enable_input(False)
    assert b.drive.state is S.SWITCH_ON_DISABLED and b.drive.torque_command_nm == 0.0
    assert b.drive.statusword & 0x6F == 0x40


def test_boot_into_fault(bench):
    b = bench(OURS, boot=False, boot_fault=0x2310)
    b.frames()
    b.drive.boot()
    frames = [(m.arbitration_id, bytes(m.data)) for m in b.frames()]
    assert (0x701, b"\x00") in frames
    assert (0x081, bytes.fromhex("1023030000000000")) in frames  # 0x2310, register 0x03
    assert b.drive.state is S.FAULT
    assert b.request(upload(0x603F, 0)) == bytes.fromhex("4b3f600010230000")


def test_fault_that_a_reset_does_not_clear(bench):
    b = bench(OURS, boot=False, boot_fault=0x3210, fault_persists=True)
    b.drive.boot()
    b.frames()
    b.sdo[0x6040].raw = 0x00
    b.sdo[0x6040].raw = 0x80  # fault reset (rising edge)
    assert b.drive.state is S.FAULT and b.drive.error_code == 0x3210
    assert [bytes(m.data) for m in b.frames() if m.arbitration_id == 0x081] == [bytes.fromhex("1032050000000000")]
    b.drive.clear_fault_cause()
    b.sdo[0x6040].raw = 0x00
    b.sdo[0x6040].raw = 0x80
    assert b.drive.state is S.SWITCH_ON_DISABLED and b.drive.error_code == 0


def test_boot_up_only_after_reset_node(bench):
    b = bench(OURS, boot_on_reset_only=True)
    assert b.frames() == []
    assert b.request(upload(0x1000, 0)) is None  # not booted: no SDO server
    b.nmt(0x01)  # start remote node: ignored before boot-up
    assert b.frames() == [] and b.drive.nmt_state == "INITIALISING"
    b.nmt(0x81)  # reset node
    assert [(m.arbitration_id, bytes(m.data)) for m in b.frames()] == [(0x701, b"\x00")]
    assert b.drive.nmt_state == "PRE-OPERATIONAL" and b.drive.state is S.SWITCH_ON_DISABLED


def test_late_boot_up(bench):
    b = bench(OURS, boot_delay_s=5.0)
    now = time.monotonic()
    b.drive.poll(now)
    assert b.frames() == []
    b.drive.poll(now + 5.1)
    assert [(m.arbitration_id, bytes(m.data)) for m in b.frames()] == [(0x701, b"\x00")]


def test_leaving_operational_mid_run(bench):
    b = bench(OURS)
    b.sdo[0x1017].raw = 10
    b.nmt(0x01)
    b.enable()
    assert b.drive.on_sync(0.001) > 0
    b.drive.leave_operational()
    assert b.drive.on_sync(0.002) == 0  # no PDOs outside OPERATIONAL
    b.frames()
    b.drive.poll(1.0)
    assert [bytes(m.data) for m in b.frames() if m.arbitration_id == 0x701] == [b"\x7f"]
    b.drive.leave_operational("STOPPED")
    assert b.request(upload(0x1000, 0)) is None  # STOPPED: no SDO
    with pytest.raises(ValueError, match="'OPERATIONAL'"):
        b.drive.leave_operational("OPERATIONAL")


def test_fault_option_then_stopped_sends_the_emcy_first(bench):
    b = bench(NANOTEC)
    b.sdo[0x1029][1].raw = 2  # stopped
    b.sdo[0x6007].raw = 1  # fault signal
    b.enable()
    watch_master(b, 20.0)
    b.frames()
    silence(b, 20.0, 0.14)
    assert b.drive.nmt_state == "STOPPED"
    assert b.drive.state in (S.FAULT_REACTION_ACTIVE, S.FAULT) and b.drive.error_code == 0x8130
    # EMCY 0x8130, error register 0x11 (generic + communication), lost node 0x7F.
    assert [bytes(m.data) for m in b.frames() if m.arbitration_id == 0x081] == [bytes.fromhex("3081117f00000000")]


def test_a_node_watched_twice_is_refused(bench):
    b = bench(EPOS4)  # 0x1016:01 and :02
    b.sdo[0x1016][1].raw = 0x007F0064
    # Expedited download 0x1016:02 = 0x007F00C8 (node 0x7F again) → 0x06040043 (CiA 301 7.5.2.32).
    assert b.request(bytes.fromhex("23161002c8007f00")) == bytes.fromhex("8016100243000406")
    assert b.request(bytes.fromhex("23161002c8007e00")) == bytes.fromhex("6016100200000000")


def test_late_boot_set_before_the_emulator_boots(bench):
    b = bench(OURS, boot=False)
    b.drive.boot_delay_s = 1.0  # what fault injection does between construction and boot
    b.drive.boot()
    assert b.frames() == [] and b.drive.nmt_state == "INITIALISING"
    b.nmt(0x81)  # a reset node brings it up at once
    assert [(m.arbitration_id, bytes(m.data)) for m in b.frames()] == [(0x701, b"\x00")]


def test_the_emulator_plays_a_vendor_eds_per_node():
    """The whole emulator with node 1 an EPOS4 and node 2 a Nanotec (per-node ``eds_file``)."""
    cfg = load_config(None)
    n1, n2 = cfg.drives.nodes
    nodes = (replace(n1, eds_file=str(EPOS4)), replace(n2, eds_file=str(NANOTEC)))
    cfg = replace(cfg, drives=replace(cfg.drives, nodes=nodes))
    bus, emu = inline_emulator(cfg, None, seed=1)
    try:
        d1, d2 = emu.drives
        assert d1.eds_path == str(EPOS4) and d2.eds_path == str(NANOTEC)
        assert d1.node.sdo[0x1018][1].raw == 0xFB and d2.node.sdo[0x1000].raw == 0x00060192
        assert d1.nmt_state == d2.nmt_state == "PRE-OPERATIONAL"
    finally:
        bus.shutdown()
