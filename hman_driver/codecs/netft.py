"""ATI six-axis F/T transducer on CAN: the "F/T CAN Bus interface for OEM" board (NETCANOEM),
ATI manual 9610-05-1030 (facts summarised in ``../shared/docs/ati-netcanoem.md``).

* 11-bit identifier = ``base << 4 | opcode``; ``base`` is 7 bits, the opcode 4 bits. A reply's
  opcode is in its identifier's low 4 bits, like the request's. Factory base 0x20 (0x200-0x20F).
* **All data big-endian.**
* The board sends *raw* strain gauges; calibration matrix, counts per unit, units and bias are the
  host's business (:class:`Calibration`).

Cross-checked with the two open drivers:

* ``griloHBG/ati-netcanoem-cpp`` (NetCANOEM_FTSensor.hpp/.cpp): identifiers ``baseID << 4u |
  opcode``, "Responses are big-endian!", gauges reordered sg0, sg2, sg4 (opcode 0, after the
  status) and sg1, sg3, sg5 (opcode 1), matrix coefficients as big-endian IEEE float32 pairs,
  counts per unit as two big-endian u32, firmware ``data[0], data[1], data[2] << 8 | data[3]``.
* ``ToyotaResearchInstitute/tri_hardware_drivers`` (ati_netcanoem_ft_driver.cpp): the same opcode
  set and reply lengths (8 + 6 bytes for the gauges, 3 × 8 for a matrix row, 1-byte calibration
  echo, 8-byte counts, 2-byte units, 4-byte firmware), the same status bits, and the matrix rows
  0-2 divided by counts per force, rows 3-5 by counts per torque. It differs from the manual in
  two places that this module does not follow: it builds identifiers with ``base << 7`` and
  deserialises with a host-order ``memcpy`` (little-endian on x86), and it takes the gauges of
  the first frame as sg0, sg1, sg2 without the manual's reordering.

The framing this module had before (a one-byte opcode sent to ``base``, replies on base+1..+6,
little-endian, already-calibrated values and a sensor-side bias command) is gone: no public source
documents such an ATI CAN protocol.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

import numpy as np

# -- opcodes (low 4 bits of the identifier) ---------------------------------------------------
OP_READ_GAUGES = 0x0  # request: no data; replies on opcodes 0x0 and 0x1
OP_GAUGES_B = 0x1  # second reply frame of a gauge read
OP_MATRIX_ROW = 0x2  # request: row 0-5; replies on opcodes 0x2, 0x3, 0x4
OP_SERIAL = 0x5
OP_SET_CALIBRATION = 0x6
OP_COUNTS_PER_UNIT = 0x7  # firmware >= 3.7
OP_UNIT_CODES = 0x8  # firmware >= 3.7
OP_DIAGNOSTIC_ADC = 0x9  # firmware >= 3.8
OP_RESET = 0xC
OP_SET_BASE_ID = 0xD
OP_SET_BIT_RATE = 0xE
OP_FIRMWARE = 0xF

MATRIX_ROW_OPCODES = (0x2, 0x3, 0x4)
#: Data length of every reply, by the opcode in its identifier (manual's opcode table).
REPLY_LENGTH: dict[int, int] = {
    OP_READ_GAUGES: 8,
    OP_GAUGES_B: 6,
    0x2: 8,
    0x3: 8,
    0x4: 8,
    OP_SERIAL: 8,
    OP_SET_CALIBRATION: 1,
    OP_COUNTS_PER_UNIT: 8,
    OP_UNIT_CODES: 2,
    OP_DIAGNOSTIC_ADC: 2,
    OP_SET_BASE_ID: 0,
    OP_SET_BIT_RATE: 0,
    OP_FIRMWARE: 4,
}
#: Request opcodes with a one-byte argument, and the values it may take.
REQUEST_ARGUMENT: dict[int, range | tuple[int, ...]] = {
    OP_MATRIX_ROW: range(6),
    OP_SET_CALIBRATION: range(16),
    OP_DIAGNOSTIC_ADC: (0, 2, 3, 4, 5),
    OP_SET_BASE_ID: range(0x80),
    OP_SET_BIT_RATE: range(0x100),
}
REQUEST_OPCODES = (
    OP_READ_GAUGES,
    OP_MATRIX_ROW,
    OP_SERIAL,
    OP_SET_CALIBRATION,
    OP_COUNTS_PER_UNIT,
    OP_UNIT_CODES,
    OP_DIAGNOSTIC_ADC,
    OP_RESET,
    OP_SET_BASE_ID,
    OP_SET_BIT_RATE,
    OP_FIRMWARE,
)
DIAGNOSTIC_ADC_CHANNELS = {0: "MID_VSG", 2: "thermistor", 3: "power", 4: "DAC", 5: "ground"}
FACTORY_BASE = 0x20
GAUGE_LIMIT = 32767  # a saturated gauge reads ±32767


def can_id(base: int, opcode: int) -> int:
    """The 11-bit identifier of ``opcode`` for a board at 7-bit ``base``."""
    if not 0 <= base <= 0x7F:
        raise ValueError(f"ATI base id 0x{base:X}: expected 7 bits (0x00..0x7F)")
    if not 0 <= opcode <= 0xF:
        raise ValueError(f"ATI opcode 0x{opcode:X}: expected 4 bits (0x0..0xF)")
    return base << 4 | opcode


def sensor_ids(base: int) -> range:
    """The 16 identifiers a board at ``base`` uses (requests and replies)."""
    return range(can_id(base, 0), can_id(base, 0xF) + 1)


def encode_request(opcode: int, argument: int | None = None) -> bytes:
    """Data of a request frame: empty, or one byte for the opcodes that take one."""
    allowed = REQUEST_ARGUMENT.get(opcode)
    if opcode not in REQUEST_OPCODES:
        raise ValueError(f"ATI opcode 0x{opcode:X} is not a request")
    if allowed is None:
        if argument is not None:
            raise ValueError(f"ATI opcode 0x{opcode:X} takes no argument")
        return b""
    if argument is None or argument not in allowed:
        raise ValueError(f"ATI opcode 0x{opcode:X}: argument {argument!r}, expected one of {list(allowed)}")
    return bytes([argument])


def decode_request(opcode: int, data: bytes) -> int | None:
    """The argument of a request (None for opcodes without one); ValueError if malformed."""
    allowed = REQUEST_ARGUMENT.get(opcode)
    if opcode not in REQUEST_OPCODES:
        raise ValueError(f"opcode 0x{opcode:X} is not a request")
    if allowed is None:
        if data:
            raise ValueError(f"opcode 0x{opcode:X}: {len(data)} data bytes, expected 0")
        return None
    if len(data) != 1 or data[0] not in allowed:
        raise ValueError(
            f"opcode 0x{opcode:X}: data {bytes(data).hex() or '(none)'}, expected 1 byte in {list(allowed)}"
        )
    return data[0]


# -- status word -------------------------------------------------------------------------------
# Names as in the manual's status table; True = critical (the board keeps sending data after a
# critical error: the receiver must act on it).
STATUS_BITS: dict[int, tuple[str, bool]] = {
    0: ("watchdog_reset", False),
    1: ("dac_adc_check_too_high", True),
    2: ("dac_adc_check_too_low", True),
    3: ("artificial_analog_ground_out_of_range", True),
    4: ("power_supply_too_high", True),
    5: ("power_supply_too_low", True),
    6: ("bad_active_calibration", True),
    7: ("eeprom_failure", True),
    8: ("configuration_invalid", False),
    11: ("sensor_temperature_too_high", True),
    12: ("sensor_temperature_too_low", True),
    14: ("can_bus_error", False),
    15: ("any_error", False),
}
CRITICAL_MASK = sum(1 << b for b, (_, critical) in STATUS_BITS.items() if critical)
STATUS_ANY_ERROR = 1 << 15


def status_conditions(status: int) -> tuple[str, ...]:
    """The named conditions set in a status word (reserved bits as ``bit<N>``)."""
    return tuple(STATUS_BITS.get(b, (f"bit{b}", False))[0] for b in range(16) if status >> b & 1)


def critical_conditions(status: int) -> tuple[str, ...]:
    """The critical conditions set in a status word."""
    return status_conditions(status & CRITICAL_MASK)


# -- replies -----------------------------------------------------------------------------------
_GAUGES_A = struct.Struct(">Hhhh")  # status, sg0, sg2, sg4
_GAUGES_B = struct.Struct(">hhh")  # sg1, sg3, sg5
_FLOAT_PAIR = struct.Struct(">ff")
_COUNTS = struct.Struct(">II")
_UNITS = struct.Struct(">BB")
_ADC = struct.Struct(">H")
_FIRMWARE = struct.Struct(">BBH")


#: Opcode 0's reply (8 bytes) → (status, sg0, sg2, sg4): decoded as it arrives, so the first half
#: of a gauge read is kept as numbers, not as a copy of its buffer (``struct.error`` on a wrong length).
decode_gauges_first = _GAUGES_A.unpack
#: Opcode 1's reply (6 bytes) → (sg1, sg3, sg5).
decode_gauges_second = _GAUGES_B.unpack


def gauge_order(
    first: tuple[int, int, int, int], second: tuple[int, int, int]
) -> tuple[int, tuple[int, int, int, int, int, int]]:
    """The two decoded halves → (status, (sg0 … sg5)) in gauge order (the manual's reordering)."""
    status, g0, g2, g4 = first
    g1, g3, g5 = second
    return status, (g0, g1, g2, g3, g4, g5)


def decode_gauges(first: bytes, second: bytes) -> tuple[int, tuple[int, int, int, int, int, int]]:
    """Opcode 0 (8 bytes) and opcode 1 (6 bytes) → (status, (sg0 … sg5)) in gauge order."""
    return gauge_order(decode_gauges_first(first), decode_gauges_second(second))


def encode_gauges(status: int, sg: tuple[int, ...] | list[int]) -> tuple[bytes, bytes]:
    """Sensor side of :func:`decode_gauges`."""
    return _GAUGES_A.pack(status & 0xFFFF, sg[0], sg[2], sg[4]), _GAUGES_B.pack(sg[1], sg[3], sg[5])


def decode_matrix_row(frames: tuple[bytes, bytes, bytes]) -> tuple[float, ...]:
    """Replies on opcodes 2, 3, 4 → the row's six coefficients (SG0 … SG5), float32 each."""
    return tuple(v for f in frames for v in _FLOAT_PAIR.unpack(f))


def encode_matrix_row(row: tuple[float, ...] | list[float]) -> tuple[bytes, bytes, bytes]:
    return (
        _FLOAT_PAIR.pack(row[0], row[1]),
        _FLOAT_PAIR.pack(row[2], row[3]),
        _FLOAT_PAIR.pack(row[4], row[5]),
    )


def decode_serial(data: bytes) -> str:
    """8 ASCII bytes; trailing NULs and blanks are padding."""
    try:
        return bytes(data).decode("ascii").rstrip("\x00 ")
    except UnicodeDecodeError:
        raise ValueError(f"serial number {bytes(data).hex()}: expected 8 ASCII bytes") from None


def encode_serial(serial: str) -> bytes:
    raw = serial.encode("ascii")
    if len(raw) > 8:
        raise ValueError(f"serial number {serial!r}: at most 8 ASCII characters")
    return raw.ljust(8, b" ")


def decode_counts(data: bytes) -> tuple[int, int]:
    """Counts per force unit, counts per torque unit (u32 each)."""
    return _COUNTS.unpack(data)  # type: ignore[return-value]


def encode_counts(per_force: int, per_torque: int) -> bytes:
    return _COUNTS.pack(per_force, per_torque)


def decode_units(data: bytes) -> tuple[int, int]:
    """Force unit code, torque unit code."""
    return _UNITS.unpack(data)  # type: ignore[return-value]


def encode_units(force: int, torque: int) -> bytes:
    return _UNITS.pack(force, torque)


def decode_adc(data: bytes) -> int:
    return _ADC.unpack(data)[0]


def encode_adc(value: int) -> bytes:
    return _ADC.pack(value)


class Firmware(NamedTuple):
    major: int
    minor: int
    build: int

    def at_least(self, major: int, minor: int) -> bool:
        return (self.major, self.minor) >= (major, minor)

    def __str__(self) -> str:
        return f"{self.major}.{self.minor} build {self.build}"


def decode_firmware(data: bytes) -> Firmware:
    return Firmware(*_FIRMWARE.unpack(data))


def encode_firmware(fw: Firmware) -> bytes:
    return _FIRMWARE.pack(*fw)


# -- units -------------------------------------------------------------------------------------
# From the definitions: 1 lbf = 0.45359237 kg × 9.80665 m/s² (exact); 1 in = 0.0254 m,
# 1 ft = 0.3048 m; 1 kgf = 9.80665 N.
_LBF = 0.45359237 * 9.80665
_KGF = 9.80665
#: Force unit codes → (name, newtons per unit).
FORCE_UNITS: dict[int, tuple[str, float]] = {
    1: ("lbf", _LBF),
    2: ("N", 1.0),
    3: ("klbf", 1000.0 * _LBF),
    4: ("kN", 1000.0),
    5: ("kgf", _KGF),
    6: ("gf", _KGF / 1000.0),
}
#: Torque unit codes → (name, newton-metres per unit).
TORQUE_UNITS: dict[int, tuple[str, float]] = {
    1: ("lbf·in", _LBF * 0.0254),
    2: ("lbf·ft", _LBF * 0.3048),
    3: ("N·m", 1.0),
    4: ("N·mm", 0.001),
    5: ("kgf·cm", _KGF * 0.01),
    6: ("kN·m", 1000.0),
}
UNIT_N, UNIT_NM = 2, 3
#: Firmware before 3.7 has no counts-per-unit or unit-code opcodes; the manual gives 1 000 000
#: counts per unit for both there. It gives no unit for that case: the calibration's own unit
#: is then unknown, and this stack assumes N and N·m (said in the set-up's log line).
LEGACY_COUNTS_PER_UNIT = 1_000_000


def unit_scales(force_code: int, torque_code: int) -> tuple[float, float]:
    """(N per force unit, N·m per torque unit); ValueError naming an unknown code."""
    if force_code not in FORCE_UNITS:
        raise ValueError(f"force unit code {force_code}: expected one of {sorted(FORCE_UNITS)}")
    if torque_code not in TORQUE_UNITS:
        raise ValueError(f"torque unit code {torque_code}: expected one of {sorted(TORQUE_UNITS)}")
    return FORCE_UNITS[force_code][1], TORQUE_UNITS[torque_code][1]


# -- from gauges to a wrench -------------------------------------------------------------------
class Wrench(NamedTuple):
    """One force/torque sample in the sensor's frame, SI. ``status`` is the board's status word;
    ``sample`` counts the samples this host received (the board has no sample counter).

    A named tuple (immutable, fields by name): one is built per sample at 1 kHz, and a frozen
    dataclass's ``__init__`` cost three times as much."""

    fx: float
    fy: float
    fz: float
    tx: float
    ty: float
    tz: float
    status: int = 0
    sample: int = 0

    def axis(self, name: str) -> float:
        """The force along a signed sensor axis such as ``"+z"`` or ``"-x"``."""
        index, sign = axis_index(name)
        return sign * self[index]


#: Sensor axis letter → the index of its force in :class:`Wrench`.
_AXIS_INDEX = {"x": 0, "y": 1, "z": 2}


def axis_index(name: str) -> tuple[int, float]:
    """A signed sensor axis such as ``"+z"`` → (its force's index in :class:`Wrench`, ±1.0)."""
    return _AXIS_INDEX[name[1]], 1.0 if name[0] == "+" else -1.0


class Calibration:
    """The active calibration as read from the board; ``si`` maps gauge counts to N and N·m.

    ``matrix``: the six rows (Fx, Fy, Fz, Tx, Ty, Tz) × (SG0 … SG5) in the calibration's units
    times counts per unit. Rows 0-2 are divided by counts per force, rows 3-5 by counts per
    torque, and scaled from the calibration's units to SI, once. ``frame``: the wrench in other
    axes than the sensor's (``si``; ``sensor_si`` stays in the sensor's own)."""

    def __init__(
        self,
        matrix: np.ndarray | list[list[float]],
        counts_per_force: float,
        counts_per_torque: float,
        force_unit: int = UNIT_N,
        torque_unit: int = UNIT_NM,
        frame: np.ndarray | None = None,
    ) -> None:
        m = np.asarray(matrix, dtype=float)
        if m.shape != (6, 6):
            raise ValueError(f"calibration matrix of shape {m.shape}, expected 6 × 6")
        if counts_per_force <= 0 or counts_per_torque <= 0:
            raise ValueError(f"counts per unit ({counts_per_force}, {counts_per_torque}): expected > 0")
        n_per, nm_per = unit_scales(force_unit, torque_unit)
        scale = np.array([n_per / counts_per_force] * 3 + [nm_per / counts_per_torque] * 3)
        self.matrix = m
        self.counts_per_force = counts_per_force
        self.counts_per_torque = counts_per_torque
        self.force_unit = force_unit
        self.torque_unit = torque_unit
        self.sensor_si = m * scale[:, None]  # gauges → wrench in the sensor's own axes
        # ``frame`` (3 × 3, orthogonal) turns forces and torques alike into other axes, once
        # (the finger mounting, hman_driver.netft.frame_correction): no cost per sample
        self.si = self.sensor_si
        if frame is not None and not np.array_equal(frame, np.eye(3)):
            rot = np.eye(6)
            rot[:3, :3] = rot[3:, 3:] = frame
            self.si = rot @ self.sensor_si
        self._coefficients = tuple(self.si.ravel().tolist())  # for wrench(): 36 floats, row-major, not numpy

    @property
    def units(self) -> tuple[str, str]:
        return FORCE_UNITS[self.force_unit][0], TORQUE_UNITS[self.torque_unit][0]

    def wrench(
        self, sg: tuple[int, ...], bias: np.ndarray | tuple[float, ...], status: int = 0, sample: int = 0
    ) -> Wrench:
        """``C · (sg − bias)`` in N and N·m."""
        # Plain Python, each row summed left to right: in the 1 kHz loop, with numpy's code cold
        # between cycles, the numpy product cost ~10-20 µs a sample (a tenth of a flat-out cycle),
        # this ~1 µs; and the floats no longer depend on which BLAS kernel the CPU picks (the
        # same file from the same seed on every machine). Written out with the 36 coefficients
        # as locals: a loop over the rows (or a list comprehension's own frame) cost half as much
        # again. Same operations in the same order as the loop: the same bits.
        b0, b1, b2, b3, b4, b5 = bias.tolist() if isinstance(bias, np.ndarray) else bias
        g0, g1, g2, g3, g4, g5 = sg
        d0, d1, d2, d3, d4, d5 = g0 - b0, g1 - b1, g2 - b2, g3 - b3, g4 - b4, g5 - b5
        (
            m00, m01, m02, m03, m04, m05,
            m10, m11, m12, m13, m14, m15,
            m20, m21, m22, m23, m24, m25,
            m30, m31, m32, m33, m34, m35,
            m40, m41, m42, m43, m44, m45,
            m50, m51, m52, m53, m54, m55,
        ) = self._coefficients  # fmt: skip
        return _new_tuple(
            Wrench,
            (
                m00 * d0 + m01 * d1 + m02 * d2 + m03 * d3 + m04 * d4 + m05 * d5,
                m10 * d0 + m11 * d1 + m12 * d2 + m13 * d3 + m14 * d4 + m15 * d5,
                m20 * d0 + m21 * d1 + m22 * d2 + m23 * d3 + m24 * d4 + m25 * d5,
                m30 * d0 + m31 * d1 + m32 * d2 + m33 * d3 + m34 * d4 + m35 * d5,
                m40 * d0 + m41 * d1 + m42 * d2 + m43 * d3 + m44 * d4 + m45 * d5,
                m50 * d0 + m51 * d1 + m52 * d2 + m53 * d3 + m54 * d4 + m55 * d5,
                status,
                sample,
            ),
        )


#: ``Wrench``'s generated ``__new__`` is a Python function; the tuple's own is the same object
#: without that call (all eight fields given).
_new_tuple = tuple.__new__
