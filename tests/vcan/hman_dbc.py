"""config/hman.dbc and the stack's own decoding of the same frames, for comparing the two.

Used by tests/test_dbc.py (encode with the codecs, decode with cantools, and back) and by the
vcan stack tests (decode a candump capture of a real run both ways). :func:`reference_decoders`
builds, from the config, one decoder per CAN id the DBC describes, using only the stack's own
code: :mod:`hman_driver.codecs` (PDOs, scaling, the ATI board's frames), :mod:`hman_driver.emcy` and
:mod:`hman_driver.heartbeat`. NMT and SYNC have no codec in the stack (the master sends their two
fixed layouts inline), so their reference is the CiA 301 layout written out here.

Values are in the DBC's units: SI for positions (rad), torques (N·m), forces (N); raw integers
for words, counters and codes.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hman_driver.codecs import netft as ft
from hman_driver.codecs.pdo import PdoCodec
from hman_driver.codecs.scaling import increments_to_rad, permille_to_torque
from hman_driver.config import HManConfig, config_dir
from hman_driver.emcy import decode_emcy
from hman_driver.heartbeat import HeartbeatMonitor

DBC_PATH = config_dir() / "hman.dbc"
#: Ids of the traffic the DBC deliberately leaves out: SDO requests/responses per node.
SDO_TX, SDO_RX = 0x600, 0x580

Decoded = dict[str, Any]
Decoder = Callable[[bytes], Decoded]


def load_dbc(path: str | Path = DBC_PATH) -> Any:
    """The DBC as a ``cantools.database.can.Database`` (strict: overlapping signals are errors)."""
    import cantools

    return cantools.database.load_file(str(path), strict=True)


def _pdo_decoder(codec: PdoCodec, inc: int, rated: float) -> Decoder:
    def decode(data: bytes) -> Decoded:
        out: Decoded = {}
        for name, raw in zip(codec.names, codec.unpack(data), strict=True):
            if name == "position_actual" or name == "velocity_actual":
                out[name] = increments_to_rad(raw, inc)
            elif name in ("torque_actual", "target_torque"):
                out[name] = permille_to_torque(raw, rated)
            else:
                out[name] = raw
        return out

    return decode


def reference_decoders(cfg: HManConfig) -> dict[int, tuple[str, Decoder]]:
    """CAN id → (what, decoder) for every frame of the configured traffic the DBC describes."""
    dec: dict[int, tuple[str, Decoder]] = {}
    drives = cfg.drives
    inc, rated = drives.encoder_increments_per_rev, drives.rated_torque_nm
    dec[0x000] = ("NMT", lambda d: dict(zip(("command", "node_id"), struct.unpack("<BB", d), strict=True)))
    dec[cfg.can.sync_cob_id] = ("SYNC", lambda d: {} if not d else {"unexpected": d})
    for node in drives.nodes:
        n = node.node_id
        hb = HeartbeatMonitor([n], 1.0)

        def emcy(d: bytes, n: int = n) -> Decoded:
            e = decode_emcy(n, d)
            assert not e.malformed, f"EMCY of node {n}: {len(d)} bytes"
            return {
                "error_code": e.code,
                "error_register": e.register,
                "vendor": int.from_bytes(e.vendor, "little"),
            }

        def heartbeat(d: bytes, n: int = n, hb: HeartbeatMonitor = hb) -> Decoded:
            assert hb.feed(0x700 + n, d, 0.0) and len(d) == 1
            return {"nmt_state": hb.state_code(n), "toggle": d[0] >> 7}

        dec[0x080 + n] = (f"EMCY {node.name}", emcy)
        dec[0x700 + n] = (f"heartbeat {node.name}", heartbeat)
        for pdo in drives.pdos:
            kind = "TPDO" if pdo.direction == "tx" else "RPDO"
            dec[pdo.cob_id_for(n)] = (
                f"{kind}{pdo.number} {node.name}",
                _pdo_decoder(PdoCodec(pdo.objects), inc, rated),
            )
    if drives.master_heartbeat_ms > 0:  # the master's own heartbeat, which the drives consume
        m = drives.master_node_id
        mhb = HeartbeatMonitor([m], 1.0)

        def master_heartbeat(d: bytes, m: int = m, hb: HeartbeatMonitor = mhb) -> Decoded:
            assert hb.feed(0x700 + m, d, 0.0) and len(d) == 1
            return {"nmt_state": hb.state_code(m), "toggle": d[0] >> 7}

        dec[0x700 + m] = ("heartbeat master", master_heartbeat)
    for cid, (what, decode) in sensor_decoders(cfg.force_sensor.base_id).items():
        dec[cid] = (what, decode)
    return dec


def sensor_decoders(base: int) -> dict[int, tuple[str, Decoder]]:
    """The ATI board's frames as the stack decodes them (hman_driver.codecs.netft): the replies,
    and the requests that have no reply on their id (reset, set base, set bit rate)."""
    zero8 = bytes(8)

    def gauges_1(d: bytes) -> Decoded:
        status, sg = ft.decode_gauges(d, bytes(6))
        return {"status": status, "sg0": sg[0], "sg2": sg[2], "sg4": sg[4]}

    def gauges_2(d: bytes) -> Decoded:
        _, sg = ft.decode_gauges(zero8, d)
        return {"sg1": sg[1], "sg3": sg[3], "sg5": sg[5]}

    def matrix(k: int) -> Decoder:
        def decode(d: bytes) -> Decoded:
            frames = [zero8] * 3
            frames[k] = d
            row = ft.decode_matrix_row(tuple(frames))  # type: ignore[arg-type]
            return {f"sg{2 * k}_coefficient": row[2 * k], f"sg{2 * k + 1}_coefficient": row[2 * k + 1]}

        return decode

    def counts(d: bytes) -> Decoded:
        return dict(zip(("counts_per_force", "counts_per_torque"), ft.decode_counts(d), strict=True))

    def units(d: bytes) -> Decoded:
        return dict(zip(("force_unit", "torque_unit"), ft.decode_units(d), strict=True))

    def serial(d: bytes) -> Decoded:
        ft.decode_serial(d)  # must be ASCII; the DBC's signal is the 8 bytes as one integer
        return {"serial": int.from_bytes(d, "big")}

    def firmware(d: bytes) -> Decoded:
        return ft.decode_firmware(d)._asdict()

    def arg(name: str, opcode: int) -> Decoder:
        return lambda d: {name: ft.decode_request(opcode, d)}

    i = lambda op: ft.can_id(base, op)  # noqa: E731
    return {
        i(ft.OP_READ_GAUGES): ("force sensor gauges 1/2", gauges_1),
        i(ft.OP_GAUGES_B): ("force sensor gauges 2/2", gauges_2),
        **{i(op): (f"force sensor matrix row {k + 1}/3", matrix(k)) for k, op in enumerate(ft.MATRIX_ROW_OPCODES)},
        # 8 ASCII bytes as one big-endian integer (the DBC's signal)
        i(ft.OP_SERIAL): ("force sensor serial", serial),
        i(ft.OP_SET_CALIBRATION): ("force sensor calibration slot", arg("slot", ft.OP_SET_CALIBRATION)),
        i(ft.OP_COUNTS_PER_UNIT): ("force sensor counts per unit", counts),
        i(ft.OP_UNIT_CODES): ("force sensor unit codes", units),
        i(ft.OP_DIAGNOSTIC_ADC): ("force sensor diagnostic ADC", lambda d: {"adc": ft.decode_adc(d)}),
        i(ft.OP_RESET): ("force sensor reset", lambda d: {} if not d else {"unexpected": d}),
        i(ft.OP_SET_BASE_ID): ("force sensor set base id", arg("base_id", ft.OP_SET_BASE_ID)),
        i(ft.OP_SET_BIT_RATE): ("force sensor set bit rate", arg("divisor", ft.OP_SET_BIT_RATE)),
        i(ft.OP_FIRMWARE): ("force sensor firmware", firmware),
    }


def sensor_request(cfg: HManConfig, db: Any, can_id: int, data: bytes) -> bool:
    """On the force sensor's ids a request and its reply share the identifier; the DBC describes
    the reply (the request for reset, set base, set bit rate). A frame there whose length is not
    the DBC message's is the other direction (e.g. the 0-byte read-gauges request on opcode 0)."""
    return can_id in ft.sensor_ids(cfg.force_sensor.base_id) and len(data) != db.get_message_by_frame_id(can_id).length


def dbc_decode(db: Any, can_id: int, data: bytes) -> Decoded:
    """Decode with cantools in physical units; named values (VAL_) as their integers."""
    return dict(db.decode_message(can_id, data, decode_choices=False))


def mismatches(db: Any, refs: dict[int, tuple[str, Decoder]], can_id: int, data: bytes) -> list[str]:
    """Where cantools and the stack disagree on one frame (empty list: they agree).

    Tolerance: half a count of the signal's scale would already be a different raw value, so
    1e-9 relative (float rounding of the scale factor) is exact agreement.
    """
    what, ref = refs[can_id]
    want = ref(data)
    got = dbc_decode(db, can_id, data)
    if set(got) != set(want):
        return [f"0x{can_id:03X} ({what}): DBC signals {sorted(got)} vs stack fields {sorted(want)}"]
    bad = []
    for name, value in want.items():
        g = got[name]
        if abs(g - value) > 1e-9 * max(1.0, abs(value)):
            bad.append(f"0x{can_id:03X} ({what}) {name}: DBC {g!r}, stack {value!r}, data {data.hex()}")
    return bad
