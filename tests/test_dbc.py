"""config/hman.dbc agrees with the stack: every message, both directions.

Frames are made by the code that makes them on the bus (hman_driver.codecs for PDOs and the
ATI board, canopen's producers for NMT, SYNC and EMCY, the emulated drive's one-byte heartbeat),
decoded with cantools and compared with the values that went in and with the stack's own
decoding (tests/vcan/hman_dbc.py); then cantools encodes and the stack decodes. The set of DBC
messages must be exactly the configured traffic, so a new PDO in config/hman.yaml without a DBC
entry (or a stale DBC entry) fails here.
"""

from __future__ import annotations

import math
import random
import struct
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "vcan"))

from hman_dbc import dbc_decode, load_dbc, mismatches, reference_decoders

from hman_driver.codecs import netft as ft
from hman_driver.codecs.objects import spec
from hman_driver.codecs.pdo import PdoCodec
from hman_driver.codecs.scaling import rad_to_increments, torque_to_permille
from hman_driver.config import load_config

CFG = load_config()
DB = load_dbc()
REFS = reference_decoders(CFG)
RNG_SEED = 5
N_RANDOM = 200


class _Wire:
    """Stands in for canopen.Network: collects what a canopen producer would send."""

    def __init__(self) -> None:
        self.frames: list[tuple[int, bytes]] = []

    def send_message(self, can_id: int, data: Any) -> None:
        self.frames.append((can_id, bytes(data)))


def _canopen_frame(make: Callable[[Any], None]) -> bytes:
    wire = _Wire()
    make(wire)
    assert len(wire.frames) == 1
    return wire.frames[0][1]


def _nmt(cs: int, node: int) -> bytes:
    import canopen.nmt

    def send(wire: _Wire) -> None:
        nmt = canopen.nmt.NmtMaster(node)
        nmt.network = wire  # type: ignore[assignment]
        nmt.send_command(cs)

    return _canopen_frame(send)


def _sync() -> bytes:
    import canopen.sync

    def send(wire: _Wire) -> None:
        canopen.sync.SyncProducer(wire).transmit()  # type: ignore[arg-type]

    return _canopen_frame(send)


def _emcy(cob: int, code: int, register: int, vendor: bytes) -> bytes:
    import canopen.emcy

    def send(wire: _Wire) -> None:
        producer = canopen.emcy.EmcyProducer(cob)
        producer.network = wire  # type: ignore[assignment]
        producer.send(code, register, vendor)

    return _canopen_frame(send)


def _int(rng: random.Random, fmt: str) -> int:
    bits = 8 * spec_size(fmt)
    if fmt.islower():
        return rng.randint(-(1 << (bits - 1)), (1 << (bits - 1)) - 1)
    return rng.randint(0, (1 << bits) - 1)


def spec_size(fmt: str) -> int:
    return {"b": 1, "B": 1, "h": 2, "H": 2, "i": 4, "I": 4}[fmt]


def stack_frames(can_id: int, rng: random.Random) -> Iterator[tuple[bytes, dict[str, float]]]:
    """(frame made by the stack's encoder, the values that went in, in DBC units) for ``can_id``:
    the extremes of every field and ``N_RANDOM`` random ones."""
    drives = CFG.drives
    inc, rated = drives.encoder_increments_per_rev, drives.rated_torque_nm
    fs = CFG.force_sensor
    nodes = {n.node_id: n for n in drives.nodes}
    if can_id == 0x000:
        for cs in (0x01, 0x02, 0x80, 0x81, 0x82):
            for node in (0, *nodes):
                yield _nmt(cs, node), {"command": cs, "node_id": node}
        return
    if can_id == CFG.can.sync_cob_id:
        yield _sync(), {}
        return
    if can_id == 0x700 + CFG.drives.master_node_id:
        for state in (0x00, 0x05, 0x7F):
            yield bytes([state]), {"nmt_state": state, "toggle": 0}
        return
    for n in nodes:
        if can_id == 0x080 + n:
            cases = [
                (0x0000, 0, b"\0" * 5),
                (0xFFFF, 0xFF, b"\xff" * 5),
                (0x2310, 0x03, b"\x01\x02\x03\x04\x05"),
            ]
            cases += [(rng.getrandbits(16), rng.getrandbits(8), rng.randbytes(5)) for _ in range(N_RANDOM)]
            for code, reg, vendor in cases:
                values = {
                    "error_code": code,
                    "error_register": reg,
                    "vendor": int.from_bytes(vendor, "little"),
                }
                yield _emcy(can_id, code, reg, vendor), values
            return
        if can_id == 0x700 + n:
            for state in (0x00, 0x04, 0x05, 0x7F):  # boot-up, stopped, operational, pre-operational
                for toggle in (0, 1):
                    yield bytes([state | toggle << 7]), {"nmt_state": state, "toggle": toggle}
            return
        for pdo in drives.pdos:
            if pdo.cob_id_for(n) != can_id:
                continue
            codec = PdoCodec(pdo.objects)
            fmts = [spec(i).fmt for i in pdo.objects]
            rows = [[_lim(f, lo) for f in fmts] for lo in (True, False)]
            rows += [[_int(rng, f) for f in fmts] for _ in range(N_RANDOM)]
            for raws in rows:
                values: dict[str, float] = {}
                wire_raws = []
                for name, raw in zip(codec.names, raws, strict=True):
                    if name == "position_actual":
                        angle = raw * 2 * math.pi / inc
                        wire_raws.append(rad_to_increments(angle, inc))  # the emulator's encoder
                        values[name] = angle
                    elif name in ("torque_actual", "target_torque"):
                        torque = raw * rated / 1000
                        wire_raws.append(torque_to_permille(torque, rated))  # HMan.write's encoder
                        values[name] = torque
                    else:
                        wire_raws.append(raw)
                        values[name] = raw
                assert wire_raws == raws  # the SI round trip is exact on the counts
                yield codec.pack(*wire_raws), values
            return
    yield from sensor_frames(fs.base_id, can_id, rng)


def sensor_frames(base: int, can_id: int, rng: random.Random) -> Iterator[tuple[bytes, dict[str, float]]]:
    """The ATI board's frames from the codec's encoders (replies; requests without a reply)."""
    op = can_id - (base << 4)
    gauges = [(0, [0] * 6), (0xFFFF, [-32768] * 6), (0x8002, [32767, -32767, 1, -1, 256, -256])]
    gauges += [(rng.getrandbits(16), [rng.randint(-32768, 32767) for _ in range(6)]) for _ in range(N_RANDOM)]
    if op in (ft.OP_READ_GAUGES, ft.OP_GAUGES_B):
        for status, sg in gauges:
            a, b = ft.encode_gauges(status, sg)
            if op == ft.OP_READ_GAUGES:
                yield a, {"status": status, "sg0": sg[0], "sg2": sg[2], "sg4": sg[4]}
            else:
                yield b, {"sg1": sg[1], "sg3": sg[3], "sg5": sg[5]}
    elif op in ft.MATRIX_ROW_OPCODES:
        k = ft.MATRIX_ROW_OPCODES.index(op)
        rows = [[0.0] * 6, [1.5, -2.0, 0.25, 1e-7, -3.0e6, 700.0]]
        # float32-exact values, as the board sends
        rows += [[float(struct.unpack(">f", struct.pack(">f", rng.uniform(-1e4, 1e4)))[0]) for _ in range(6)] for _ in range(N_RANDOM)]
        for row in rows:
            frame = ft.encode_matrix_row(row)[k]
            yield frame, {f"sg{2 * k}_coefficient": row[2 * k], f"sg{2 * k + 1}_coefficient": row[2 * k + 1]}
    elif op == ft.OP_SERIAL:
        for serial in ("EMULATED", "FT12345", "A"):
            frame = ft.encode_serial(serial)
            yield frame, {"serial": int.from_bytes(frame, "big")}
    elif op == ft.OP_SET_CALIBRATION:
        for slot in range(16):
            yield ft.encode_request(op, slot), {"slot": slot}
    elif op == ft.OP_COUNTS_PER_UNIT:
        for pair in ((0, 0), (1_000_000, 1_000_000), (0xFFFFFFFF, 1)):
            yield ft.encode_counts(*pair), {"counts_per_force": pair[0], "counts_per_torque": pair[1]}
    elif op == ft.OP_UNIT_CODES:
        for f, t in zip(ft.FORCE_UNITS, ft.TORQUE_UNITS, strict=True):
            yield ft.encode_units(f, t), {"force_unit": f, "torque_unit": t}
    elif op == ft.OP_DIAGNOSTIC_ADC:
        for v in (0, 0x8000, 0xFFFF):
            yield ft.encode_adc(v), {"adc": v}
    elif op == ft.OP_RESET:
        yield ft.encode_request(op), {}
    elif op == ft.OP_SET_BASE_ID:
        for b in (0x00, 0x20, 0x68, 0x7F):
            yield ft.encode_request(op, b), {"base_id": b}
    elif op == ft.OP_SET_BIT_RATE:
        for d in (0, 1, 7, 255):
            yield ft.encode_request(op, d), {"divisor": d}
    elif op == ft.OP_FIRMWARE:
        for fw in (ft.Firmware(3, 7, 0), ft.Firmware(255, 0, 65535)):
            yield ft.encode_firmware(fw), fw._asdict()
    else:
        raise AssertionError(f"no stack encoder for 0x{can_id:03X}")


def _lim(fmt: str, low: bool) -> int:
    bits = 8 * spec_size(fmt)
    if fmt.islower():
        return -(1 << (bits - 1)) if low else (1 << (bits - 1)) - 1
    return 0 if low else (1 << bits) - 1


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-9 * max(1.0, abs(b))


def test_dbc_describes_exactly_the_configured_traffic() -> None:
    in_dbc = {m.frame_id for m in DB.messages}
    configured = set(REFS)
    assert in_dbc == configured, (
        f"in the DBC only: {sorted(map(hex, in_dbc - configured))}; "
        f"configured only: {sorted(map(hex, configured - in_dbc))}"
    )
    assert all(not m.is_extended_frame for m in DB.messages)


def test_dbc_lengths_and_scales_follow_the_config() -> None:
    drives, fs = CFG.drives, CFG.force_sensor
    for n in drives.nodes:
        for pdo in drives.pdos:
            m = DB.get_message_by_frame_id(pdo.cob_id_for(n.node_id))
            codec = PdoCodec(pdo.objects)
            assert m.length == codec.size, m.name
            assert [s.name for s in m.signals] == list(codec.names), m.name
            for s, index in zip(m.signals, pdo.objects, strict=True):
                o = spec(index)
                assert (s.length, s.is_signed, s.byte_order) == (o.bits, o.fmt.islower(), "little_endian"), (
                    s.name
                )
    scale = {s.name: s.scale for m in DB.messages for s in m.signals if m.frame_id in range(0x181, 0x300)}
    assert scale["position_actual"] == pytest.approx(
        2 * math.pi / drives.encoder_increments_per_rev, rel=1e-15
    )
    assert scale["torque_actual"] == pytest.approx(drives.rated_torque_nm / 1000, rel=1e-15)
    for op, length in ft.REPLY_LENGTH.items():  # the board's replies, by the manual's table
        if length:  # 0-byte replies (set base, set rate) share their id with a 1-byte request
            assert DB.get_message_by_frame_id(ft.can_id(fs.base_id, op)).length == length, hex(op)
    for s in DB.get_message_by_frame_id(ft.can_id(fs.base_id, ft.OP_READ_GAUGES)).signals:
        assert s.byte_order == "big_endian", s.name
    assert DB.get_message_by_frame_id(CFG.can.sync_cob_id).length == 0


@pytest.mark.parametrize("can_id", sorted(REFS), ids=lambda i: DB.get_message_by_frame_id(i).name)
def test_stack_frames_decode_with_cantools(can_id: int) -> None:
    """Stack encoder → cantools: the values that went in, and what the stack itself decodes."""
    rng = random.Random(RNG_SEED * 4096 + can_id)
    n = 0
    for frame, values in stack_frames(can_id, rng):
        assert len(frame) == DB.get_message_by_frame_id(can_id).length
        got = dbc_decode(DB, can_id, frame)
        assert set(got) == set(values)
        bad = {k: (got[k], v) for k, v in values.items() if not _close(got[k], v)}
        assert not bad, f"0x{can_id:03X} {frame.hex()}: (DBC, encoded) {bad}"
        assert mismatches(DB, REFS, can_id, frame) == []
        n += 1
    assert n > 0


@pytest.mark.parametrize("can_id", sorted(REFS), ids=lambda i: DB.get_message_by_frame_id(i).name)
def test_cantools_frames_decode_in_the_stack(can_id: int) -> None:
    """cantools encoder → the stack's decoders, for the same values: the reverse direction."""
    rng = random.Random(RNG_SEED * 8192 + can_id)
    msg = DB.get_message_by_frame_id(can_id)
    _, ref = REFS[can_id]
    for frame, values in stack_frames(can_id, rng):
        encoded = msg.encode(values, scaling=True, strict=True)
        assert encoded == frame, f"0x{can_id:03X}: cantools {encoded.hex()} vs stack {frame.hex()}"
        back = ref(encoded)
        assert set(back) == set(values)
        assert all(_close(back[k], v) for k, v in values.items()), (back, values)
