"""Pins what ``sim_backend/nodes/slave.py`` relies on in canopen's ``LocalNode`` (the only module
that depends on how canopen builds it), so a canopen release that changes it fails here.

SDO frames are written by hand from CiA 301 (see ``test_emulated_drive_eds.py``).
"""

from __future__ import annotations

import re
import uuid

import can
import canopen
import pytest
from canopen.nmt import NmtSlave
from canopen.sdo import SdoAbortedError

from hman_driver.config import DrivesConfig, resolve
from sim_backend.nodes.slave import SlaveNode

EDS = str(resolve(None, DrivesConfig().eds_file))


class RecordingNmt(NmtSlave):
    writes: list[int]

    def on_write(self, index: int, data: bytes, **kwargs: object) -> None:
        self.writes.append(index)


def make_nmt(node_id: int, node: canopen.LocalNode) -> RecordingNmt:
    nmt = RecordingNmt(node_id, node)
    nmt.writes = []
    return nmt


@pytest.fixture
def buses(request: pytest.FixtureRequest):
    channel = f"{re.sub(r'[^A-Za-z0-9_]', '_', request.node.name)}-{uuid.uuid4().hex[:8]}"
    rx = can.Bus(interface="virtual", channel=channel)
    bus = can.Bus(interface="virtual", channel=channel)
    yield rx, bus
    bus.shutdown()
    rx.shutdown()


def answers(rx: can.BusABC) -> list[bytes]:
    out = []
    while (msg := rx.recv(timeout=0)) is not None:
        out.append(bytes(msg.data))
    return out


def test_localnode_registers_the_nmt_it_assigned_for_0x1017():
    """LocalNode.__init__ assigns ``self.nmt`` before registering ``self.nmt.on_write``: the
    property setter's substitute is the one that hears 0x1017 (no wall-clock periodic task)."""
    node = SlaveNode(1, EDS, make_nmt, lambda: True)
    assert isinstance(node.nmt, RecordingNmt)
    node.sdo[0x1017].raw = 10
    assert node.nmt.writes == [0x1017]


def test_the_replaced_sdo_server_is_the_one_subscribed(buses):
    rx, bus = buses
    allowed = [False]
    node = SlaveNode(1, EDS, make_nmt, lambda: allowed[0])
    network = canopen.Network(bus)
    network.add_node(node)  # LocalNode.associate_network subscribes node.sdo.on_request
    request = bytearray.fromhex("4000100000000000")  # upload 0x1000:00
    network.notify(0x601, request, 0.0)
    assert answers(rx) == []
    allowed[0] = True
    network.notify(0x601, request, 0.0)
    assert answers(rx) == [bytes.fromhex("4300100092010200")]  # 0x00020192 from config/drive.eds


def test_canopen_alone_is_lenient_and_slave_node_is_strict(buses):
    rx, bus = buses
    lenient = canopen.LocalNode(1, EDS)
    # What slave.py corrects: canopen resolves a sub-index of a plain variable to the variable
    # and invents members of an array.
    assert lenient.get_data(0x6040, 3) == lenient.get_data(0x6040, 0)
    assert 7 in lenient.object_dictionary[0x1016]
    strict = SlaveNode(1, EDS, make_nmt, lambda: True)
    network = canopen.Network(bus)
    network.add_node(strict)
    network.notify(0x601, bytearray.fromhex("4040600300000000"), 0.0)
    network.notify(0x601, bytearray.fromhex("4016100700000000"), 0.0)
    assert answers(rx) == [bytes.fromhex("8040600311000906"), bytes.fromhex("8016100711000906")]


def test_write_callbacks_run_before_the_store_and_abort_with_their_code(buses):
    rx, bus = buses
    node = SlaveNode(1, EDS, make_nmt, lambda: True)

    def refuse(index: int, subindex: int, od: object, data: bytes) -> None:
        if index == 0x6071:
            raise SdoAbortedError(0x06090030)

    node.add_write_callback(refuse)
    network = canopen.Network(bus)
    network.add_node(node)
    network.notify(0x601, bytearray.fromhex("2B7160000A000000"), 0.0)  # 0x6071 = 10
    assert answers(rx) == [bytes.fromhex("8071600030000906")]
    assert 0x6071 not in node.data_store
