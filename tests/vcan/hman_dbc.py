"""config/hman.dbc and the stack's own decoding of the same frames, for comparing the two.

Used by tests/test_dbc.py (encode with the codecs, decode with cantools, and back) and by the
vcan stack tests (decode a candump capture of a real run both ways). :func:`reference_decoders`
builds, from the config, one decoder per CAN id the DBC describes, using only the stack's own
code: :mod:`hman_driver.codecs` (PDOs, scaling, Net F/T), :mod:`hman_driver.emcy` and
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

from hman_driver.codecs.netft import NetFtCodec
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
    fs = cfg.force_sensor
    ft = NetFtCodec(
        fs.base_id,
        fs.counts_per_force,
        fs.counts_per_torque,
        fs.long_counts_per_force,
        fs.long_counts_per_torque,
    )
    zero = bytes(8)
    dec[fs.base_id] = (
        "Net F/T request",
        lambda d: dict(zip(("opcode",), struct.unpack("<B", d), strict=True)),
    )

    def short_xy(d: bytes) -> Decoded:
        w = ft.decode_short(d, zero)
        return {"Fx": w.fx, "Tx": w.tx, "Fy": w.fy, "Ty": w.ty}

    def short_z(d: bytes) -> Decoded:
        w = ft.decode_short(zero, d)
        return {"Fz": w.fz, "Tz": w.tz, "status": w.status, "sample": w.sample}

    def long_frame(k: int) -> Decoder:
        def decode(d: bytes) -> Decoded:
            frames = [zero] * 4
            frames[k] = d
            w = ft.decode_long(tuple(frames))  # type: ignore[arg-type]
            if k == 0:
                return {"status": w.status, "sample": w.sample}
            axis = "xyz"[k - 1]
            return {f"F{axis}": getattr(w, f"f{axis}"), f"T{axis}": getattr(w, f"t{axis}")}

        return decode

    for k, cid in enumerate(ft.long_ids):
        dec[cid] = (f"Net F/T long data {k + 1}/4", long_frame(k))
    dec[ft.short_ids[0]] = ("Net F/T short data 1/2", short_xy)
    dec[ft.short_ids[1]] = ("Net F/T short data 2/2", short_z)
    return dec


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
