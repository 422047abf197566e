"""The emulated drive's PDO engine: CiA 301 PDO configuration, reception and transmission.

One :class:`PdoEngine` per drive holds the drive's RPDO and TPDO channels as its EDS declares them
(any number, any comm/mapping sub-indices), checks every SDO write to 0x1400-0x1BFF as a drive's
firmware does (aborts on invalid mappings, COB-IDs or transmission types), takes RPDOs with length
checks (EMCY 0x8210 / 0x8220), applies synchronous ones (types 0..240) at the next SYNC and
asynchronous ones (254/255) at once, sends TPDOs on SYNC (type 1..240: every n-th SYNC, 0: on change
at SYNC) and event-driven (254/255: on change, with inhibit time and event timer measured in
*simulated* time), and watches RPDO deadlines (the RPDO event timer, EMCY 0x8250).

It maps any whole, byte-aligned, PDO-mappable object of the EDS (a vendor's default mapping may
carry target position or digital inputs the plant does not use), packed with a ``struct`` built
from the EDS data types. The values live in one dict shared with the drive: key
:func:`value_key` (the index for sub-index 0, ``index << 8 | sub`` otherwise).
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Callable

import can
from canopen.objectdictionary import ObjectDictionary
from canopen.objectdictionary import datatypes as dt
from canopen.sdo import SdoAbortedError

from hman_driver.codecs.pdo import decode_mapping_entry

from .slave import (
    ABORT_INVALID_VALUE,
    ABORT_NOT_MAPPABLE,
    ABORT_PDO_LENGTH,
    ABORT_READ_ONLY,
    od_value,
    od_variable,
)

EMCY_PDO_LENGTH_SHORT = 0x8210  # PDO not processed due to length error
EMCY_PDO_LENGTH_LONG = 0x8220  # PDO length exceeded
EMCY_RPDO_TIMEOUT = 0x8250

PDO_INVALID = 1 << 31
_EPS_S = 1e-9  # simulated times are sums of float periods: 10 x 0.001 may fall short of 0.01

# struct format of the CiA 301 data types a PDO can carry whole (BOOLEAN travels as one byte).
_FORMATS = {
    dt.BOOLEAN: "B", dt.INTEGER8: "b", dt.UNSIGNED8: "B", dt.INTEGER16: "h", dt.UNSIGNED16: "H",
    dt.INTEGER32: "i", dt.UNSIGNED32: "I", dt.INTEGER64: "q", dt.UNSIGNED64: "Q", dt.REAL32: "f",
    dt.REAL64: "d",
}  # fmt: skip


def value_key(index: int, subindex: int = 0) -> int:
    """Key of an object in the drive's value dict: ``index`` for sub-index 0 (the hot-path objects
    are all variables), ``index << 8 | subindex`` for a record member (>= 0x100000, no clash)."""
    return index if subindex == 0 else index << 8 | subindex


def is_restricted_cob_id(can_id: int) -> bool:
    """CiA 301 table 3: ids that no PDO, SYNC, EMCY or SDO may use (NMT, heartbeats, LSS …)."""
    return (
        can_id <= 0x7F
        or 0x101 <= can_id <= 0x180
        or 0x581 <= can_id <= 0x5FF
        or 0x601 <= can_id <= 0x67F
        or 0x6E0 <= can_id <= 0x6FF
        or can_id >= 0x701
    )


class PdoChannel:
    """One PDO channel as the drive's firmware holds it: the OD values, decoded once."""

    __slots__ = (
        "cob_id", "comm", "count", "entries", "event_ms", "event_s", "inhibit", "inhibit_s",
        "keys", "last_data", "last_rx_t", "last_t", "last_values", "length_error", "mapped_values",
        "mapping", "msg", "number", "pack_values", "pending", "plain", "rx", "size", "struct",
        "sync", "sync_count", "timed_out", "trans", "valid",
    )  # fmt: skip

    def __init__(self, rx: bool, number: int, n_entries: int) -> None:
        self.rx = rx
        self.number = number
        self.comm = (0x1400 if rx else 0x1800) + number - 1
        self.mapping = self.comm + 0x200
        self.cob_id = 0
        self.valid = False
        self.trans = 255
        self.inhibit = 0  # 100 µs units
        self.event_ms = 0
        self.count = 0
        self.entries = [0] * n_entries
        self.struct: struct.Struct | None = None
        self.keys: tuple[int, ...] = ()  # value_key of each mapped object
        #: The TPDO's payload from the values dict, built with the mapping (no list per SYNC).
        self.pack_values: Callable[[dict[int, int]], bytes] = _pack_nothing
        #: the mapped values themselves (a bare value for one key, a tuple for several)
        self.mapped_values: Callable[[dict[int, int]], object] = _pack_nothing
        self.size = 0
        self.plain = True  # no mapped object needs a handler: apply with one dict.update
        self.sync = False
        self.inhibit_s = 0.0
        self.event_s = 0.0
        self.msg: can.Message | None = None
        self.reset_runtime()

    def reset_runtime(self) -> None:
        self.last_data: bytes | None = None
        #: the mapped values last_data was packed from (an event TPDO unchanged is not packed
        #: again), or _UNKNOWN: compare payloads
        self.last_values: object = _UNKNOWN
        self.last_t = -math.inf
        self.sync_count = 0
        self.pending: bytes | None = None
        self.last_rx_t: float | None = None
        self.length_error = False
        self.timed_out = False

    @property
    def label(self) -> str:
        return f"{'R' if self.rx else 'T'}PDO{self.number}"


_UNKNOWN = object()  # PdoChannel.last_values when the values behind last_data are not kept


def _pack_nothing(values: dict[int, int]) -> bytes:
    raise RuntimeError("PDO channel has no mapping")  # on_sync sends only channels with a mapping


def _values_packer(codec: struct.Struct | None, keys: tuple[int, ...]) -> Callable[[dict[int, int]], bytes]:
    """``values → payload`` for one mapping: ``itemgetter`` fetches the mapped values in one call
    (it returns a bare value for one key, a tuple for several)."""
    if codec is None:
        return _pack_nothing
    pack = codec.pack
    if len(keys) == 1:
        (key,) = keys
        return lambda values: pack(values[key])
    get = operator.itemgetter(*keys)
    return lambda values: pack(*get(values))


def _channels(od: ObjectDictionary, rx: bool) -> list[PdoChannel]:
    """The channels the EDS declares: comm record 0x1400/0x1800 + n with its mapping + 0x200."""
    base = 0x1400 if rx else 0x1800
    out = []
    for n in range(512):
        if base + n in od and base + n + 0x200 in od:
            mapping = od[base + n + 0x200]
            out.append(PdoChannel(rx, n + 1, max(s for s in mapping.subindices if s) if len(mapping) > 1 else 0))
    return out


class PdoEngine:
    """The PDO service of one drive on ``od``, reading and writing the shared ``values`` dict.

    ``setters`` are the drive's handlers for objects whose RPDO value is more than a store (the
    controlword runs the state machine); ``send`` puts a frame on the bus, ``emcy(code, vendor)``
    reports a PDO error. Only the emulator thread calls :meth:`receive`, :meth:`actuate` and
    :meth:`on_sync`.
    """

    def __init__(
        self,
        od: ObjectDictionary,
        values: dict[int, int],
        setters: dict[int, Callable[[int], None]],
        send: Callable[[can.Message], None],
        emcy: Callable[[int, bytes], None],
    ) -> None:
        self._od = od
        self.values = values
        self._setters = setters
        self._send = send
        self._emcy = emcy
        self.rpdos = _channels(od, rx=True)
        self.tpdos = _channels(od, rx=False)
        self._by_index = {i: ch for ch in (*self.rpdos, *self.tpdos) for i in (ch.comm, ch.mapping)}
        self.rpdo_by_cob: dict[int, tuple[PdoChannel, ...]] = {}
        self.tpdo_active: tuple[PdoChannel, ...] = ()
        self._rpdo_deadlines: tuple[PdoChannel, ...] = ()
        self.pending: list[PdoChannel] = []
        self.velocity_mapped = False  # _rebuild
        self.config_version = 0  # bumped whenever the PDO configuration changes
        #: Counters for tests and the emulator's statistics.
        self.rpdo_received = 0
        self.rpdo_length_errors = 0
        self.tpdo_sent = 0

    # ------------------------------------------------------------------ configuration
    def owns(self, index: int) -> bool:
        """True if ``index`` is one of this engine's comm or mapping records."""
        return index in self._by_index

    def load_defaults(self, source: str) -> None:
        """All channels to the EDS's values (power-on, reset communication); ``source`` names the
        EDS in the error for a default mapping the drive could not run."""
        od = self._od
        for ch in (*self.rpdos, *self.tpdos):
            raw = od_value(od, ch.comm, 1)
            ch.valid = not raw & PDO_INVALID
            ch.cob_id = raw & 0x7FF
            ch.trans = od_value(od, ch.comm, 2, 255)
            ch.inhibit = od_value(od, ch.comm, 3)
            ch.event_ms = od_value(od, ch.comm, 5)
            ch.entries = [od_value(od, ch.mapping, k) for k in range(1, len(ch.entries) + 1)]
            count = od_value(od, ch.mapping, 0)
            try:
                keys = self._validate_mapping(ch, count)
            except SdoAbortedError as exc:
                raise ValueError(f"EDS {source}: default mapping of {ch.label} is invalid: {exc}") from None
            ch.count = count
            self._set_codec(ch, keys)
            ch.reset_runtime()
        self.pending.clear()
        self._rebuild()

    def write(self, index: int, sub: int, value: int) -> None:
        """CiA 301 7.5.2.35-38 as a drive enforces it; raises SdoAbortedError to refuse."""
        ch = self._by_index[index]
        if index == ch.comm:
            self._write_comm(ch, sub, value)
        else:
            self._write_mapping(ch, sub, value)
        self._rebuild()

    def _write_comm(self, ch: PdoChannel, sub: int, value: int) -> None:
        if sub == 1:
            can_id = value & 0x7FF
            valid = not value & PDO_INVALID
            if value & 0x3FFFF800:  # 29-bit ids and reserved bits
                raise SdoAbortedError(ABORT_INVALID_VALUE)
            if valid and (
                (ch.valid and can_id != ch.cob_id)  # an existing PDO keeps its CAN-ID
                or is_restricted_cob_id(can_id)
                or ch.count == 0  # map first, then make valid
            ):
                raise SdoAbortedError(ABORT_INVALID_VALUE)
            if valid and not ch.valid:
                ch.reset_runtime()
            ch.cob_id, ch.valid = can_id, valid
        elif sub == 2:
            if 240 < value < 254:  # 241-251 reserved; 252/253 (RTR only) not supported
                raise SdoAbortedError(ABORT_INVALID_VALUE)
            ch.trans = value
            ch.sync_count = 0
        elif sub == 3:
            if ch.valid and not ch.rx:  # may not change while the TPDO exists
                raise SdoAbortedError(ABORT_INVALID_VALUE)
            ch.inhibit = value
        elif sub == 5:
            ch.event_ms = value
            ch.timed_out = False
        else:
            raise SdoAbortedError(ABORT_READ_ONLY)

    def _write_mapping(self, ch: PdoChannel, sub: int, value: int) -> None:
        if ch.valid:  # the mapping of an existing PDO is fixed
            raise SdoAbortedError(ABORT_INVALID_VALUE)
        if sub == 0:
            keys = self._validate_mapping(ch, value)
            ch.count = value
            self._set_codec(ch, keys)
        else:
            if ch.count != 0:  # entries change only while the mapping is disabled
                raise SdoAbortedError(ABORT_INVALID_VALUE)
            if value != 0:
                self._check_entry(ch, value)
            ch.entries[sub - 1] = value

    def _check_entry(self, ch: PdoChannel, entry: int) -> tuple[int, str]:
        """(value key, struct format) of a mapping entry, if this drive can map it in ``ch``."""
        index, sub, bits = decode_mapping_entry(entry)
        try:
            var = od_variable(self._od, index, sub)
        except SdoAbortedError:
            raise SdoAbortedError(ABORT_NOT_MAPPABLE) from None  # CiA 301: not mappable, whatever why
        fmt = _FORMATS.get(var.data_type)
        if (
            fmt is None
            or not var.pdo_mappable
            or bits != 8 * struct.calcsize(fmt)  # whole objects only
            or not (var.writable if ch.rx else var.readable)
        ):
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)
        return value_key(index, sub), fmt

    def _validate_mapping(self, ch: PdoChannel, count: int) -> list[tuple[int, str]]:
        if count > len(ch.entries):
            raise SdoAbortedError(ABORT_INVALID_VALUE)
        if 0 in ch.entries[:count]:
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)
        mapped = [self._check_entry(ch, e) for e in ch.entries[:count]]
        if struct.calcsize("<" + "".join(f for _, f in mapped)) > 8:
            raise SdoAbortedError(ABORT_PDO_LENGTH)
        return mapped

    def _set_codec(self, ch: PdoChannel, mapped: list[tuple[int, str]]) -> None:
        ch.struct = struct.Struct("<" + "".join(f for _, f in mapped)) if mapped else None
        ch.keys = tuple(k for k, _ in mapped)
        ch.size = ch.struct.size if ch.struct else 0
        ch.plain = not any(k in self._setters for k in ch.keys)
        ch.pack_values = _values_packer(ch.struct, ch.keys)
        ch.mapped_values = operator.itemgetter(*ch.keys) if ch.keys else _pack_nothing
        ch.last_values = _UNKNOWN  # another mapping: the old values say nothing about last_data
        for k in ch.keys:
            self.values.setdefault(k, 0)  # an object the drive did not track yet

    def _rebuild(self) -> None:
        """Re-derive the hot-path tables after any PDO configuration change."""
        by_cob: dict[int, list[PdoChannel]] = {}
        for ch in self.rpdos:
            ch.sync = ch.trans <= 240
            ch.event_s = ch.event_ms * 1e-3
            if ch.valid and ch.count:
                by_cob.setdefault(ch.cob_id, []).append(ch)
        self.rpdo_by_cob = {cob: tuple(chs) for cob, chs in by_cob.items()}
        self._rpdo_deadlines = tuple(ch for ch in self.rpdos if ch.valid and ch.count and ch.event_ms)
        for ch in self.tpdos:
            ch.inhibit_s = ch.inhibit * 1e-4
            ch.event_s = ch.event_ms * 1e-3
            if ch.valid and ch.count:
                ch.msg = can.Message(arbitration_id=ch.cob_id, is_extended_id=False, data=bytes(ch.size))
        self.tpdo_active = tuple(ch for ch in self.tpdos if ch.valid and ch.count)
        #: a TPDO maps velocity actual 0x606C: the drive keeps its value current at every SYNC
        self.velocity_mapped = any(0x606C in ch.keys for ch in self.tpdo_active)
        live = {ch for chs in self.rpdo_by_cob.values() for ch in chs}
        for ch in self.pending:
            if ch not in live or not ch.sync:
                ch.pending = None
        self.pending = [ch for ch in self.pending if ch.pending is not None]
        self.config_version += 1

    def restart(self) -> None:
        """Fresh start of the PDO service (entering OPERATIONAL): event TPDOs go out at the first
        SYNC, deadlines restart."""
        for ch in (*self.rpdos, *self.tpdos):
            ch.reset_runtime()
        self.pending.clear()

    def drop_pending(self) -> None:
        """Forget received synchronous RPDOs (leaving OPERATIONAL: they are never actuated)."""
        for ch in self.pending:
            ch.pending = None
        self.pending.clear()

    # ------------------------------------------------------------------ hot path
    def receive(self, channels: tuple[PdoChannel, ...], data: bytes | bytearray, t: float) -> None:
        """An RPDO frame for ``channels`` (the drive is OPERATIONAL): length check, then apply now
        (asynchronous) or at the next SYNC (synchronous). A wrong length is counted and not
        applied; the first of a run of bad frames raises EMCY 0x8210 (short) or 0x8220 (long)."""
        n = len(data)
        for ch in channels:
            if n != ch.size:
                self.rpdo_length_errors += 1
                if not ch.length_error:
                    ch.length_error = True
                    code = EMCY_PDO_LENGTH_SHORT if n < ch.size else EMCY_PDO_LENGTH_LONG
                    self._emcy(code, struct.pack("<BB", ch.number, n))
                continue
            ch.length_error = False
            ch.last_rx_t = t
            self.rpdo_received += 1
            if ch.sync:
                if ch.pending is None:
                    self.pending.append(ch)
                ch.pending = bytes(data)
            else:
                self._apply(ch, data)

    def actuate(self) -> None:
        """Apply the synchronous RPDOs received since the last SYNC (CiA 301: actuate at SYNC)."""
        pending = self.pending
        for ch in pending:
            data, ch.pending = ch.pending, None
            if data is not None:
                self._apply(ch, data)
        pending.clear()

    def _apply(self, ch: PdoChannel, data: bytes | bytearray) -> None:
        values = ch.struct.unpack(data)
        if ch.plain:
            keys = ch.keys
            if len(keys) == 1:  # e.g. the target torque RPDO, every cycle: no zip, no update
                self.values[keys[0]] = values[0]
            else:
                self.values.update(zip(keys, values, strict=True))
            return
        setters, v = self._setters, self.values
        for key, value in zip(ch.keys, values, strict=True):
            setter = setters.get(key)
            if setter is None:
                v[key] = value
            else:
                setter(value)

    def on_sync(self, t: float) -> int:
        """Send the TPDOs due at a SYNC at simulated time ``t``; watch RPDO deadlines. Returns the
        number of TPDOs sent."""
        v = self.values
        send = self._send
        sent = 0
        for ch in self.tpdo_active:
            tt = ch.trans
            if 0 < tt <= 240:
                ch.sync_count += 1
                if ch.sync_count < tt:
                    continue
                ch.sync_count = 0
                data = ch.pack_values(v)
                values = _UNKNOWN
            else:
                # The statusword's TPDO: its values rarely change, so compare them first and
                # pack only a change (equal values pack to equal payloads; a change that packs
                # to the same payload, e.g. a REAL32's rounding, is judged on the payload below).
                values = ch.mapped_values(v)
                if values == ch.last_values:  # no change: only the event timer sends it again
                    if tt == 0 or not ch.event_s or t - ch.last_t < ch.event_s - _EPS_S:
                        continue
                    data = ch.last_data
                else:
                    data = ch.pack_values(v)
                    if tt == 0:  # acyclic synchronous: at SYNC, when something changed
                        if data == ch.last_data:
                            continue
                    elif data != ch.last_data:  # event-driven: a change, unless inhibited
                        if t - ch.last_t < ch.inhibit_s - _EPS_S:
                            continue  # still differs at a later SYNC, so it goes out then
                    elif not ch.event_s or t - ch.last_t < ch.event_s - _EPS_S:
                        continue
            msg = ch.msg
            msg.data = data
            send(msg)
            ch.last_data = data
            ch.last_values = values
            ch.last_t = t
            sent += 1
        self.tpdo_sent += sent
        for ch in self._rpdo_deadlines:
            last = ch.last_rx_t
            if last is not None and not ch.timed_out and t - last > ch.event_s + _EPS_S:
                ch.timed_out = True  # reported once per silence; monitoring restarts on reception
                self._emcy(EMCY_RPDO_TIMEOUT, bytes((ch.number,)))
        return sent
