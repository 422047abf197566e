"""Smoke tests that prove the vcan harness gives a real kernel SocketCAN vcan0.

Each test tags its frames with a random 4-byte token and ignores frames without it, so other
traffic on a developer's shared vcan0 cannot confuse the counts. Waits are event-driven with
generous bounds (``vcan_timeout``); no test asserts wall-clock timing (under TCG the VM is
10-20x slower). Where a test must show a frame did *not* arrive, it sends a later sentinel
frame instead of waiting: SocketCAN delivers in order, so once the sentinel is in, anything
before it that was going to arrive has arrived.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import select
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import pytest

pytestmark = pytest.mark.vcan

CAN_EFF_FLAG = 0x80000000
CAN_ERR_FLAG = 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF
CAN_FRAME = struct.Struct("=IB3x8s")  # struct can_frame
ARPHRD_CAN = 280


@pytest.fixture
def token() -> bytes:
    """Random tag carried in data[0:4] of every frame a test sends."""
    return secrets.token_bytes(4)


def tagged(token: bytes, index: int, arbitration_id: int, extended: bool = False) -> can.Message:
    """A frame carrying ``token`` and ``index`` (data = token + index byte)."""
    return can.Message(arbitration_id=arbitration_id, is_extended_id=extended, data=token + bytes([index]))


def recv_tagged(
    bus: can.BusABC,
    token: bytes,
    timeout: float,
    want: Callable[[can.Message], bool] = lambda m: True,
) -> can.Message:
    """Next frame on ``bus`` with our token (and matching ``want``); fail after ``timeout``."""
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=left)
        if msg is not None and bytes(msg.data[:4]) == token and want(msg):
            return msg
    pytest.fail(f"no tagged frame within {timeout:.0f} s")


def raw_recv_tagged(sock: socket.socket, token: bytes, timeout: float) -> tuple[int, bytes]:
    """Next (can_id with flags, data) with our token straight off a raw CAN socket."""
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        readable, _, _ = select.select([sock], [], [], left)
        if not readable:
            break
        can_id, dlc, data = CAN_FRAME.unpack(sock.recv(CAN_FRAME.size))
        payload = data[:dlc]
        if payload[:4] == token or (can_id & CAN_ERR_FLAG and payload[4:8] == token):
            return can_id, payload
    pytest.fail(f"no tagged frame on the raw socket within {timeout:.0f} s")


class LineReader:
    """Read lines from a child's stdout pipe with a timeout (select on the raw fd)."""

    def __init__(self, proc: subprocess.Popen[bytes]) -> None:
        assert proc.stdout is not None
        self.fd = proc.stdout.fileno()
        self.buf = b""

    def readline(self, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while b"\n" not in self.buf:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self.fd], [], [], left)[0]:
                pytest.fail(f"child printed no line within {timeout:.0f} s (so far: {self.buf!r})")
            chunk = os.read(self.fd, 4096)
            if not chunk:
                pytest.fail(f"child closed stdout (so far: {self.buf!r})")
            self.buf += chunk
        line, self.buf = self.buf.split(b"\n", 1)
        return line.decode()


ECHO_CHILD = r"""
import json, sys
import can
channel, token, count, timeout = sys.argv[1], bytes.fromhex(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
with can.Bus(interface="socketcan", channel=channel) as bus:
    print("READY", flush=True)
    for _ in range(count):
        while True:
            msg = bus.recv(timeout)
            if msg is None:
                print("TIMEOUT", flush=True)
                sys.exit(1)
            if bytes(msg.data[:4]) == token:
                break
        bus.send(can.Message(arbitration_id=msg.arbitration_id + 1,
                             is_extended_id=msg.is_extended_id, data=msg.data))
        print(json.dumps({"id": msg.arbitration_id, "ext": msg.is_extended_id,
                          "data": msg.data.hex()}), flush=True)
"""


def test_vcan0_is_a_kernel_can_interface(vcan_channel: str) -> None:
    """The harness gives a real SocketCAN netdev, not python-can's in-process virtual bus."""
    net = Path("/sys/class/net", vcan_channel)
    assert int((net / "type").read_text()) == ARPHRD_CAN
    assert int((net / "flags").read_text(), 16) & 0x1, "vcan0 must be up"


def test_guest_environment(tmp_path: Path) -> None:
    """What later vcan tests rely on, natively and in the VM: writable /tmp and HOME set."""
    probe = Path(tempfile.gettempdir(), f"hman-vcan-{secrets.token_hex(4)}")
    probe.write_text("ok")
    probe.unlink()
    (tmp_path / "x").write_text("ok")
    assert os.environ.get("HOME", "").startswith("/")
    if os.environ.get("HMAN_VCAN_IN_VM") == "1":
        # The host's root under a tmpfs overlay: the checkout is writable in the guest (a .pyc
        # one child writes serves the next; nothing reaches the host), and the same venv.
        assert not sys.dont_write_bytecode
        mark = Path(__file__).with_name(f".hman-vcan-{secrets.token_hex(4)}")
        mark.write_text("ok")
        mark.unlink()
        assert Path(sys.prefix, "pyvenv.cfg").is_file() or sys.prefix == sys.base_prefix


def test_send_recv_between_processes(
    vcan_bus: Callable[..., can.BusABC], vcan_channel: str, token: bytes, vcan_timeout: float
) -> None:
    """A Bus in a child process receives our frames and echoes them back (id + 1)."""
    bus = vcan_bus()
    frames = [(0x123, False), (0x1ABCDE0, True), (0x7FE, False)]
    child = subprocess.Popen(
        [sys.executable, "-c", ECHO_CHILD, vcan_channel, token.hex(), str(len(frames)),
         str(vcan_timeout)],
        stdout=subprocess.PIPE,
        bufsize=0,
    )  # fmt: skip
    try:
        out = LineReader(child)
        assert out.readline(vcan_timeout * 2) == "READY"  # importing python-can is slow under TCG
        for index, (arb, ext) in enumerate(frames):
            bus.send(tagged(token, index, arb, ext))
            echo = recv_tagged(bus, token, vcan_timeout, lambda m, a=arb: m.arbitration_id == a + 1)
            assert echo.is_extended_id == ext
            assert bytes(echo.data) == token + bytes([index])
            seen: dict[str, Any] = json.loads(out.readline(vcan_timeout))
            assert seen == {"id": arb, "ext": ext, "data": (token + bytes([index])).hex()}
        assert child.wait(timeout=vcan_timeout) == 0
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()


def test_kernel_filters_drop_other_ids(
    vcan_bus: Callable[..., can.BusABC], token: bytes, vcan_timeout: float
) -> None:
    """``can_filters`` become CAN_RAW_FILTER in the kernel: the socket itself never sees others.

    Reads the filtered bus's raw socket, below python-can's own software filtering, and
    compares with an unfiltered bus that sees every frame.
    """
    filtered = vcan_bus(
        can_filters=[
            {"can_id": 0x100, "can_mask": 0x7F0, "extended": False},  # 0x100..0x10F standard
            {"can_id": 0x18DAF110, "can_mask": CAN_EFF_MASK, "extended": True},  # exactly one
        ]
    )
    control = vcan_bus()
    sender = vcan_bus()
    plan = [
        (0x200, False), (0x101, False), (0x18DAF110, True), (0x300, False), (0x10F, False),
        (0x18DAF111, True), (0x0FF, False), (0x110, False), (0x100, True), (0x105, False),
    ]  # fmt: skip
    passes = {(0x101, False), (0x18DAF110, True), (0x10F, False), (0x105, False)}
    for index, (arb, ext) in enumerate(plan):
        sender.send(tagged(token, index, arb, ext))
    last = len(plan) - 1  # (0x105, std) passes the filter: the sentinel for both readers

    got_control = []
    while True:
        msg = recv_tagged(control, token, vcan_timeout)
        got_control.append((msg.arbitration_id, msg.is_extended_id))
        if msg.data[4] == last:
            break
    assert got_control == plan

    got_filtered = []
    while True:
        can_id, data = raw_recv_tagged(filtered.socket, token, vcan_timeout)
        ext = bool(can_id & CAN_EFF_FLAG)
        got_filtered.append((can_id & (CAN_EFF_MASK if ext else 0x7FF), ext))
        if data[4] == last:
            break
    assert got_filtered == [f for f in plan if f in passes]
    assert len(got_filtered) == 4


def test_receive_own_messages(vcan_bus: Callable[..., can.BusABC], token: bytes, vcan_timeout: float) -> None:
    """receive_own_messages=True loops our frame back; the default does not."""
    own = vcan_bus(receive_own_messages=True)
    own.send(tagged(token, 0, 0x321))
    back = recv_tagged(own, token, vcan_timeout, lambda m: m.data[4] == 0)
    assert back.arbitration_id == 0x321

    plain = vcan_bus()  # receive_own_messages defaults to False
    peer = vcan_bus()
    plain.send(tagged(token, 1, 0x322))
    recv_tagged(peer, token, vcan_timeout, lambda m: m.data[4] == 1)
    peer.send(tagged(token, 2, 0x323))  # sent only after peer saw ours: ordered after it
    first = recv_tagged(plain, token, vcan_timeout, lambda m: m.data[4] in (1, 2))
    assert first.data[4] == 2, "a bus without receive_own_messages got its own frame back"


def test_error_frames_reach_only_sockets_that_ask(
    vcan_bus: Callable[..., can.BusABC], vcan_channel: str, token: bytes, vcan_timeout: float
) -> None:
    """An error frame arrives as is_error_frame on python-can (which sets CAN_RAW_ERR_FILTER);
    a raw socket with the default error mask (none) never sees it."""
    raw = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    try:
        raw.bind((vcan_channel,))
        rx = vcan_bus()
        tx = vcan_bus()
        # CAN_ERR_CRTL (0x004) with data[1] = CAN_ERR_CRTL_RX_WARNING; our token in data[4:8].
        err = can.Message(arbitration_id=0x004, is_error_frame=True, data=bytes([0, 0x04, 0, 0]) + token)
        tx.send(err)
        tx.send(tagged(token, 9, 0x333))  # sentinel

        def is_ours(m: can.Message) -> bool:
            return m.is_error_frame and bytes(m.data[4:8]) == token

        deadline = time.monotonic() + vcan_timeout
        got = None
        while got is None and (left := deadline - time.monotonic()) > 0:
            msg = rx.recv(timeout=left)
            if msg is not None and is_ours(msg):
                got = msg
        assert got is not None, "python-can did not receive the error frame"
        assert got.arbitration_id == 0x004
        assert got.data[1] == 0x04

        can_id, data = raw_recv_tagged(raw, token, vcan_timeout)
        assert not can_id & CAN_ERR_FLAG, "a socket without an error mask got an error frame"
        assert (can_id, data[4]) == (0x333, 9)
    finally:
        raw.close()


CANDUMP_LINE = re.compile(r"^\((?P<ts>\d+\.\d+)\) (?P<ch>\S+) (?P<id>[0-9A-F]+)#(?P<data>[0-9A-F]*)$")


def test_candump_captures_python_can_frame(
    vcan_bus: Callable[..., can.BusABC],
    vcan_channel: str,
    token: bytes,
    vcan_timeout: float,
    require_tool: Callable[[str, str], str],
) -> None:
    """``candump -L`` in a subprocess logs a frame sent by python-can, id and data intact."""
    candump = require_tool("candump", "can-utils")
    bus = vcan_bus()
    # Kernel-side filter on our id (candump's "iface,id:mask") keeps foreign traffic out.
    proc = subprocess.Popen([candump, "-L", f"{vcan_channel},5A5:7FF"], stdout=subprocess.PIPE, bufsize=0)
    try:
        out = LineReader(proc)
        # candump has no "ready" signal: resend (new index each time) until one frame shows up.
        # Each wait is bounded and event-driven; no fixed sleeps.
        deadline = time.monotonic() + vcan_timeout * 2
        line = ""
        index = 0
        while not line:
            assert time.monotonic() < deadline, "candump printed nothing"
            bus.send(tagged(token, index % 256, 0x5A5))
            index += 1
            if select.select([out.fd], [], [], 0.5)[0] or b"\n" in out.buf:
                line = out.readline(vcan_timeout)
        m = CANDUMP_LINE.match(line)
        assert m, f"unexpected candump line {line!r}"
        assert m["ch"] == vcan_channel
        assert int(m["id"], 16) == 0x5A5
        data = bytes.fromhex(m["data"])
        assert data[:4] == token and data[4] < index
    finally:
        proc.kill()
        proc.wait()


def test_cansend_reaches_python_can(
    vcan_bus: Callable[..., can.BusABC],
    vcan_channel: str,
    token: bytes,
    vcan_timeout: float,
    require_tool: Callable[[str, str], str],
) -> None:
    """``cansend`` (can-utils) -> python-can, extended id: the other direction of interop."""
    cansend = require_tool("cansend", "can-utils")
    bus = vcan_bus()  # bound before cansend runs, so the frame cannot be missed
    subprocess.run(
        [cansend, vcan_channel, f"1F334455#{token.hex().upper()}AB"],
        check=True,
        timeout=vcan_timeout,
    )
    msg = recv_tagged(bus, token, vcan_timeout)
    assert (msg.arbitration_id, msg.is_extended_id) == (0x1F334455, True)
    assert bytes(msg.data) == token + b"\xab"
