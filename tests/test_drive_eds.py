"""config/drive.eds: parseable by canopen, and typed as the stack's codecs expect."""

from __future__ import annotations

from pathlib import Path

import canopen
import pytest
from canopen.objectdictionary import ODArray, ODRecord, ODVariable, datatypes

from hman_driver.codecs.objects import OBJECTS
from hman_driver.codecs.pdo import PdoCodec, decode_mapping_entry
from hman_driver.config import DrivesConfig, resolve

EDS = str(resolve(None, DrivesConfig().eds_file))

# struct format character (objects.py) -> CANopen data type
FMT_TO_TYPE = {
    "b": datatypes.INTEGER8,
    "B": datatypes.UNSIGNED8,
    "h": datatypes.INTEGER16,
    "H": datatypes.UNSIGNED16,
    "i": datatypes.INTEGER32,
    "I": datatypes.UNSIGNED32,
}


@pytest.fixture(scope="module")
def od():
    return canopen.import_od(EDS, 1)


def test_device_type_is_a_402_servo_drive(od):
    assert od[0x1000].default == 0x00020192
    assert od[0x1000].access_type == "ro"


@pytest.mark.parametrize("index", sorted(OBJECTS), ids=lambda i: f"0x{i:04X}")
def test_process_objects_have_the_codec_types(od, index):
    var = od[index]
    assert isinstance(var, ODVariable)
    assert var.data_type == FMT_TO_TYPE[OBJECTS[index].fmt]
    assert len(var) == OBJECTS[index].bits


def test_mappable_and_access(od):
    for index in (0x6040, 0x6060, 0x6071, 0x6072):
        assert od[index].pdo_mappable and od[index].writable
    for index in (0x603F, 0x6041, 0x6061, 0x6064, 0x606C, 0x6077):
        assert od[index].pdo_mappable and od[index].access_type == "ro"
    assert not od[0x6076].pdo_mappable  # rated torque: configuration, not process data


def test_communication_objects(od):
    assert od[0x1001].data_type == datatypes.UNSIGNED8
    assert od[0x1005].default == 0x80
    assert od[0x1017].data_type == datatypes.UNSIGNED16
    assert isinstance(od[0x1018], ODRecord) and set(od[0x1018].subindices) == {0, 1, 2, 3, 4}
    assert od.device_information.nr_of_RXPDO == 4 and od.device_information.nr_of_TXPDO == 4


@pytest.mark.parametrize("base", [0x1400, 0x1800])
@pytest.mark.parametrize("n", range(4))
def test_pdo_communication_records(od, base, n):
    rec = od[base + n]
    assert isinstance(rec, ODRecord)
    assert set(rec.subindices) == {0, 1, 2, 3, 5}
    assert rec[1].data_type == datatypes.UNSIGNED32 and rec[2].data_type == datatypes.UNSIGNED8
    assert rec[3].data_type == datatypes.UNSIGNED16 and rec[5].data_type == datatypes.UNSIGNED16
    predefined = (0x200 if base == 0x1400 else 0x180) + 0x100 * n + 1  # $NODEID resolved
    assert rec[1].default & 0x7FF == predefined


@pytest.mark.parametrize("base", [0x1600, 0x1A00])
@pytest.mark.parametrize("n", range(4))
def test_default_mappings_are_valid(od, base, n):
    rec = od[base + n]
    assert set(rec.subindices) == set(range(9))
    count = rec[0].default
    objects = []
    for sub in range(1, count + 1):
        index, subindex, bits = decode_mapping_entry(rec[sub].default)
        assert subindex == 0 and bits == OBJECTS[index].bits and od[index].pdo_mappable
        objects.append(index)
    if objects:
        PdoCodec(objects)  # fits a frame


def test_modes_and_encoder(od):
    assert od[0x6502].default & 0x200  # cyclic synchronous torque supported
    assert od[0x605A].data_type == datatypes.INTEGER16
    enc = od[0x608F]
    assert isinstance(enc, ODArray) and set(enc.subindices) == {0, 1, 2}
    assert enc[1].data_type == enc[2].data_type == datatypes.UNSIGNED32
    assert enc[1].default == DrivesConfig().encoder_increments_per_rev and enc[2].default == 1
    assert od[0x6076].default == round(DrivesConfig().rated_torque_nm * 1000)  # mN·m


def test_shared_od_is_parsed_once_per_file_version_and_node(tmp_path):
    """drive_eds.shared_od: one parse per (file, mtime, node id); $NODEID stays per node; an
    edited file is parsed anew (CiA 306: RPDO1's COB-ID default $NODEID+0x200)."""
    import os

    from hman_driver.drive_eds import shared_od

    eds = tmp_path / "drive.eds"
    eds.write_bytes(Path(EDS).read_bytes())
    a = shared_od(eds, 1)
    assert shared_od(eds, 1) is a
    b = shared_od(eds, 2)
    assert b is not a
    assert a[0x1400][1].default == 0x201 and b[0x1400][1].default == 0x202
    st = os.stat(eds)
    os.utime(eds, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    assert shared_od(eds, 1) is not a
