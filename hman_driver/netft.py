"""ATI F/T client (NETCANOEM board, manual 9610-05-1030): set-up sequence, gauge assembly, the
host-side calibration and bias, status supervision.

Frame-level only: the façade owns the bus. At set-up it hands :meth:`NetFtClient.setup` an
``exchange`` function (send one request, wait for its replies); in the cyclic phase it sends the
read-gauges request each cycle and feeds the received frames to :meth:`NetFtClient.feed`, so the
1 kHz path has no thread hand-off. Frames are decoded by :mod:`hman_driver.codecs.netft`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from .codecs.netft import (
    FORCE_UNITS,
    GAUGE_LIMIT,
    LEGACY_COUNTS_PER_UNIT,
    MATRIX_ROW_OPCODES,
    OP_COUNTS_PER_UNIT,
    OP_FIRMWARE,
    OP_GAUGES_B,
    OP_MATRIX_ROW,
    OP_READ_GAUGES,
    OP_SERIAL,
    OP_SET_CALIBRATION,
    OP_UNIT_CODES,
    STATUS_ANY_ERROR,
    TORQUE_UNITS,
    UNIT_N,
    UNIT_NM,
    Calibration,
    Firmware,
    Wrench,
    can_id,
    critical_conditions,
    decode_counts,
    decode_firmware,
    decode_gauges_first,
    decode_gauges_second,
    decode_matrix_row,
    decode_serial,
    decode_units,
    encode_request,
    gauge_order,
    status_conditions,
)
from .config.schema import ForceSensorConfig

log = logging.getLogger(__name__)

#: ``exchange(opcode, data, reply_opcodes)``: send one request, return its replies by opcode;
#: raises TimeoutError if they do not all arrive.
Exchange = Callable[[int, bytes, Sequence[int]], dict[int, bytes]]


_UNIT = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def axis_vector(axis: str) -> np.ndarray:
    """``"+z"`` → (0, 0, 1), ``"-x"`` → (−1, 0, 0)."""
    return (1.0 if axis[0] == "+" else -1.0) * np.array(_UNIT[axis[1]])


def _about(axis: int, angle: float) -> np.ndarray:
    """Right-handed rotation by ``angle`` about basis vector ``axis`` (0, 1, 2)."""
    c, s = np.cos(angle), np.sin(angle)
    i, j = (axis + 1) % 3, (axis + 2) % 3
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def nominal_axes(cfg: ForceSensorConfig) -> np.ndarray:
    """B: rows ⊥, ∥, vertical (= ⊥ × ∥) in sensor axes, as ``normal_axis``/``tangential_axis`` say."""
    n, t = axis_vector(cfg.normal_axis), axis_vector(cfg.tangential_axis)
    return np.vstack([n, t, np.cross(n, t)])


def finger_rotation(cfg: ForceSensorConfig) -> np.ndarray:
    """R = R_vertical · R_tangential · R_normal in the nominal finger basis (⊥, ∥, vertical):
    column k is where finger axis k really points, in nominal finger coordinates."""
    r = cfg.rotation
    return _about(2, r.about_vertical_rad) @ _about(1, r.about_tangential_rad) @ _about(0, r.about_normal_rad)


def finger_axes(cfg: ForceSensorConfig) -> np.ndarray:
    """Columns: the finger's ⊥, ∥ and vertical axes in sensor axes, rotation included (Bᵀ R).
    The one declaration of the mounting: the master's correction and the emulated sensor use it."""
    return nominal_axes(cfg).T @ finger_rotation(cfg)


def frame_correction(cfg: ForceSensorConfig) -> np.ndarray:
    """Q = Bᵀ (BᵀR)ᵀ: sensor axes → axes in which ``normal_axis``/``tangential_axis`` read the
    finger's ⊥ and ∥ (identity without a rotation)."""
    return nominal_axes(cfg).T @ finger_axes(cfg).T


def rotation_from_push(direction: np.ndarray, cfg: ForceSensorConfig) -> tuple[float, float]:
    """(about_vertical_rad, about_tangential_rad) that make ``direction`` (a push along the
    finger's ⊥, in the sensor's own axes) the finger's ⊥: with R as in :func:`finger_rotation`,
    R·e⊥ = (cos β cos γ, cos β sin γ, −sin β) in nominal finger coordinates; the rotation about
    ⊥ itself leaves e⊥ where it is, so one push cannot show it."""
    c = nominal_axes(cfg) @ np.asarray(direction, dtype=float)
    gamma = float(np.arctan2(c[1], c[0]))
    beta = float(np.arctan2(-c[2], np.hypot(c[0], c[1])))
    return gamma, beta


class SensorSetupError(RuntimeError):
    """The sensor's set-up failed; ``str()`` names the sensor, the step and what was wrong."""


@dataclass(frozen=True)
class SensorInfo:
    """What the set-up read from the board (reported by ``hman check`` and in recordings)."""

    serial: str
    firmware: Firmware
    calibration_slot: int
    counts_per_force: int
    counts_per_torque: int
    force_unit: str
    torque_unit: str
    units_from_sensor: bool  # False: firmware < 3.7, counts 1e6 and units assumed N / N·m

    def lines(self) -> list[str]:
        src = "" if self.units_from_sensor else " (firmware < 3.7: manual's default counts, units assumed)"
        return [
            f"serial {self.serial!r}, firmware {self.firmware}, calibration slot {self.calibration_slot}",
            f"counts per unit: {self.counts_per_force} per {self.force_unit}, "
            f"{self.counts_per_torque} per {self.torque_unit}{src}",
        ]

    def metadata(self) -> dict[str, str]:
        return {
            "force_sensor_serial": self.serial,
            "force_sensor_firmware": str(self.firmware),
            "force_sensor_calibration_slot": str(self.calibration_slot),
            "force_sensor_counts_per_force": str(self.counts_per_force),
            "force_sensor_counts_per_torque": str(self.counts_per_torque),
            "force_sensor_units": f"{self.force_unit}, {self.torque_unit}"
            + ("" if self.units_from_sensor else " (assumed: firmware < 3.7)"),
        }


@dataclass
class NetFtStats:
    samples: int = 0
    gaps: int = 0  # requests whose two replies did not both arrive before the next request
    critical: int = 0  # samples with a critical status bit
    saturated: int = 0  # samples with a gauge at ±32767
    error_status: int = 0  # samples with the "any error" bit
    last_conditions: tuple[str, ...] = field(default_factory=tuple)


class NetFtClient:
    """One board at ``cfg.base_id``."""

    def __init__(self, cfg: ForceSensorConfig) -> None:
        self.cfg = cfg
        self.base = cfg.base_id
        self.request_id = can_id(self.base, OP_READ_GAUGES)
        self.request_payload = encode_request(OP_READ_GAUGES)
        self.calibration: Calibration | None = None
        self.info: SensorInfo | None = None
        self.bias = np.zeros(6)
        self.stats = NetFtStats()
        self.replies: dict[int, bytes] = {}  # set-up replies by opcode (not gauges)
        self.last_gauges: tuple[int, ...] | None = None
        self.fault = ""  # why the last sample is unusable ("" = fine)
        self._first: tuple[int, int, int, int] | None = None  # (status, sg0, sg2, sg4) of the pending read
        self._pending = False

    def name(self) -> str:
        return f"force sensor at base 0x{self.base:02X} (ids 0x{self.request_id:03X}-0x{self.request_id + 15:03X})"

    # ------------------------------------------------------------------ set-up
    def setup(self, exchange: Exchange) -> SensorInfo:
        """After power-up or reset: firmware, active calibration (echo checked), the six matrix
        rows, counts per unit and units (firmware >= 3.7), serial number."""
        fw = decode_firmware(self._ask(exchange, "read firmware version", OP_FIRMWARE)[OP_FIRMWARE])
        slot = self.cfg.calibration_slot
        echo = self._ask(exchange, "set active calibration", OP_SET_CALIBRATION, slot)[OP_SET_CALIBRATION]
        if echo[0] != slot:
            raise SensorSetupError(
                f"{self.name()}: set active calibration {slot} was echoed as {echo[0]}; expected the "
                f"same slot (force_sensor.calibration_slot): is calibration {slot} loaded on the board?"
            )
        rows = []
        for r in range(6):
            rep = self._ask(exchange, f"read matrix row {r}", OP_MATRIX_ROW, r, MATRIX_ROW_OPCODES)
            rows.append(decode_matrix_row(tuple(rep[op] for op in MATRIX_ROW_OPCODES)))  # type: ignore[arg-type]
        if fw.at_least(3, 7):
            cpf, cpt = decode_counts(
                self._ask(exchange, "read counts per unit", OP_COUNTS_PER_UNIT)[OP_COUNTS_PER_UNIT]
            )
            fu, tu = decode_units(self._ask(exchange, "read unit codes", OP_UNIT_CODES)[OP_UNIT_CODES])
            from_sensor = True
        else:
            cpf = cpt = LEGACY_COUNTS_PER_UNIT
            fu, tu = UNIT_N, UNIT_NM
            from_sensor = False
            log.warning(
                "%s: firmware %s has no counts-per-unit/unit-code requests (>= 3.7): using the manual's "
                "%d counts per unit and assuming N and N·m",
                self.name(),
                fw,
                LEGACY_COUNTS_PER_UNIT,
            )
        serial = decode_serial(self._ask(exchange, "read serial number", OP_SERIAL)[OP_SERIAL])
        try:
            self.calibration = Calibration(rows, cpf, cpt, fu, tu, frame=frame_correction(self.cfg))
        except ValueError as exc:
            raise SensorSetupError(f"{self.name()}: calibration slot {slot}: {exc}") from None
        self.info = SensorInfo(
            serial, fw, slot, cpf, cpt, FORCE_UNITS[fu][0], TORQUE_UNITS[tu][0], from_sensor
        )
        return self.info

    def _ask(
        self,
        exchange: Exchange,
        what: str,
        opcode: int,
        argument: int | None = None,
        replies: Sequence[int] | None = None,
    ) -> dict[int, bytes]:
        self.replies.clear()
        try:
            return exchange(opcode, encode_request(opcode, argument), replies or (opcode,))
        except TimeoutError:
            raise SensorSetupError(
                f"{self.name()}: no answer to '{what}' (opcode 0x{opcode:X}) within "
                f"{self.cfg.setup_timeout_s} s (force_sensor.setup_timeout_s): is the board at this base "
                "and bit rate?"
            ) from None

    @property
    def bias(self) -> np.ndarray:
        """The host-side bias subtracted from every gauge vector (counts)."""
        return self._bias_array

    @bias.setter
    def bias(self, gauges: np.ndarray) -> None:
        self._bias_array = np.asarray(gauges, dtype=float).reshape(6)
        self._bias = tuple(self._bias_array.tolist())  # what second_gauges hands to Calibration.wrench

    def set_bias(self, gauges: np.ndarray) -> None:
        """The host-side bias: a gauge vector taken at rest (the board has no bias command)."""
        self.bias = gauges

    def sensor_wrench(self, gauges: np.ndarray) -> np.ndarray:
        """C·gauges in N and N·m in the sensor's own axes (no rotation, no bias); set up first."""
        assert self.calibration is not None, "set_up() first"
        return self.calibration.sensor_si @ np.asarray(gauges, dtype=float)

    def set_saved_bias(self, wrench: Sequence[float]) -> None:
        """The bias from a wrench in the sensor's own axes (``force_sensor.saved_bias``): the
        gauge vector C⁻¹·w that the calibration maps to it."""
        assert self.calibration is not None, "set_up() first"
        self.set_bias(np.linalg.solve(self.calibration.sensor_si, np.asarray(wrench, dtype=float)))

    # ------------------------------------------------------------------ cyclic
    def begin(self) -> None:
        """A new read-gauges request goes out: forget any half of the previous reply."""
        if self._pending:
            self.stats.gaps += 1
        self._pending = True
        self._first = None

    def feed(self, can_id: int, data: bytes) -> Wrench | None:
        """Take one reply frame (its length already checked against REPLY_LENGTH); returns the
        sample when the second gauge frame completes it."""
        return self.reply_handler(can_id & 0xF)(data)

    def reply_handler(self, opcode: int) -> Callable[[bytes], Wrench | None]:
        """What takes a reply on ``opcode``: the gauge read's two halves, else a set-up reply
        (the master binds it once per reply id instead of going through :meth:`feed`)."""
        if opcode == OP_READ_GAUGES:
            return self.first_gauges
        if opcode == OP_GAUGES_B:
            return self.second_gauges
        return partial(self.set_up_reply, opcode)

    def set_up_reply(self, opcode: int, data: bytes) -> None:
        """A reply on any other opcode (a set-up request's): kept by opcode for :meth:`setup`."""
        self.replies[opcode] = bytes(data)

    def first_gauges(self, data: bytes) -> None:
        """The gauge read's first reply (opcode 0, 8 bytes): kept decoded until the second."""
        self._first = decode_gauges_first(data)

    def second_gauges(self, data: bytes) -> Wrench | None:
        """The gauge read's second reply (opcode 1, 6 bytes): the sample, or None without its
        first half (a stale or foreign reply) or before set-up."""
        first, self._first = self._first, None
        if first is None:
            return None
        self._pending = False
        status, sg = gauge_order(first, decode_gauges_second(data))
        self.last_gauges = sg
        if status or max(sg) >= GAUGE_LIMIT or min(sg) <= -GAUGE_LIMIT:
            self.fault = self._judge(status, sg)
        elif self.fault:
            self.fault = ""
        cal = self.calibration
        if cal is None:  # not set up: gauges without a matrix are no wrench
            return None
        s = self.stats
        s.samples += 1
        return cal.wrench(sg, self._bias, status, s.samples)

    def _judge(self, status: int, sg: tuple[int, ...]) -> str:
        """The fault of a sample with status bits or a gauge at the limit ("" if none critical)."""
        s = self.stats
        faults = []
        crit = critical_conditions(status)
        if crit:
            s.critical += 1
            faults.append(f"critical status {', '.join(crit)} (status word 0x{status:04X})")
        sat = [f"sg{i}" for i, g in enumerate(sg) if g >= GAUGE_LIMIT or g <= -GAUGE_LIMIT]
        if sat:
            s.saturated += 1
            faults.append(f"gauge {', '.join(sat)} saturated (±{GAUGE_LIMIT})")
        if status & STATUS_ANY_ERROR:
            s.error_status += 1
        if status:
            s.last_conditions = status_conditions(status)
        return "; ".join(faults)
