"""The emulated ATI F/T transducer on its NETCANOEM CAN board (manual 9610-05-1030): answers every
request opcode on ``base << 4 | opcode`` with big-endian replies, from an emulated calibration.

**The calibration is emulated, not a real sensor's.** No real transducer's matrix or serial number
is used. The matrix is built as follows (:func:`emulated_compliance`):

* structure: a three-beam transducer (beams at 0°, 120°, 240°, two gauges per beam): the even
  gauge of beam k sees bending from Fz and from the in-plane torque ``Tx sin φk − Ty cos φk``, the
  odd one from the tangential force ``−Fx sin φk + Fy cos φk`` and from Tz. That is why a real
  Nano/Mini matrix has every row spread over all six gauges with alternating signs;
* magnitudes: an SI-25-0.25 (the paper's calibration: 25 N, 0.25 N·m) at full scale gives about
  20 000 of the ±32 767 gauge counts (800 counts/N in x, y; 571 counts/N in z; 80 000 counts/N·m);
* cross-coupling: every compliance entry perturbed by a fixed-seed normal draw of 3 % of the
  largest entry of its row among the force (or the torque) columns: real transducers are never
  ideal (``tests/test_netft_emulator.py`` checks it stays well-conditioned).

The board reports the inverse (gauges → wrench) as float32 rows in N and N·mm with 1 000 000 counts
per unit (so the host's unit conversion is exercised); the emulator inverts that same float32
matrix, so host and emulator agree to the float32 rounding. Gauge noise: the plant's force and
torque noise (``plant.force_noise_std_n``, ``torque_noise_std_nm``) added to the wrench before it
is mapped to gauges, then rounding to int16 counts and clipping at ±32 767 (saturation).
Status bits can be raised one by one (:meth:`EmulatedNetFt.raise_status`) for fault injection.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hman_driver.codecs.netft import (
    GAUGE_LIMIT,
    LEGACY_COUNTS_PER_UNIT,
    MATRIX_ROW_OPCODES,
    OP_COUNTS_PER_UNIT,
    OP_DIAGNOSTIC_ADC,
    OP_FIRMWARE,
    OP_GAUGES_B,
    OP_MATRIX_ROW,
    OP_READ_GAUGES,
    OP_RESET,
    OP_SERIAL,
    OP_SET_BASE_ID,
    OP_SET_BIT_RATE,
    OP_SET_CALIBRATION,
    OP_UNIT_CODES,
    REPLY_LENGTH,
    REQUEST_OPCODES,
    STATUS_ANY_ERROR,
    Calibration,
    Firmware,
    can_id,
    decode_request,
    encode_adc,
    encode_counts,
    encode_firmware,
    encode_gauges,
    encode_matrix_row,
    encode_serial,
    encode_units,
)
from hman_driver.config.schema import ForceSensorConfig, PlantConfig
from hman_driver.netft import finger_axes

EMULATED_SERIAL = "EMULATED"
EMULATED_FIRMWARE = Firmware(3, 8, 0)  # an emulated version with every opcode of the manual
EMULATED_UNITS = (2, 4)  # N, N·mm
_MATRIX_SEED = 9610  # fixed: every emulator run has the same calibration
# Diagnostic ADC: the manual gives no scaling; fixed mid-range raw values, emulated.
_ADC = {0: 0x8000, 2: 0x6000, 3: 0x9000, 4: 0x8000, 5: 0x0010}
NOISE_BLOCK = 1024  # gauge-noise samples drawn from the generator at once (EmulatedNetFt.gauges)


def emulated_compliance() -> np.ndarray:
    """Gauge counts per (N, N, N, N·m, N·m, N·m): the emulated transducer (module docstring)."""
    g_fxy, g_fz, g_t = 800.0, 20000.0 / 35.0, 80000.0
    s = np.zeros((6, 6))
    for k, phi in enumerate(np.deg2rad([0.0, 120.0, 240.0])):
        sin, cos = np.sin(phi), np.cos(phi)
        s[2 * k] = [0.0, 0.0, g_fz, g_t * sin, -g_t * cos, 0.0]
        s[2 * k + 1] = [-g_fxy * sin, g_fxy * cos, 0.0, 0.0, 0.0, g_t]
    # 3 % of the row's largest entry of the same kind (force columns in counts/N, torque columns
    # in counts/N·m: one scale for both would be a unit error).
    scale = np.hstack(
        [
            np.repeat(np.abs(s[:, :3]).max(axis=1, keepdims=True), 3, axis=1),
            np.repeat(np.abs(s[:, 3:]).max(axis=1, keepdims=True), 3, axis=1),
        ]
    )
    rng = np.random.default_rng(_MATRIX_SEED)
    return s + 0.03 * scale * rng.standard_normal((6, 6))


def emulated_calibration() -> Calibration:
    """What the emulated board reports: float32 rows in N and N·mm, 1e6 counts per unit."""
    c_si = np.linalg.inv(emulated_compliance())  # N (N·m) per gauge count
    units = np.array([1.0] * 3 + [1000.0] * 3)  # N·m → N·mm for the torque rows
    raw = (c_si * units[:, None] * LEGACY_COUNTS_PER_UNIT).astype(np.float32).astype(float)
    return Calibration(raw, LEGACY_COUNTS_PER_UNIT, LEGACY_COUNTS_PER_UNIT, *EMULATED_UNITS)


class EmulatedNetFt:
    """One board. ``send(can_id, data)`` puts a frame on the bus."""

    def __init__(
        self,
        cfg: ForceSensorConfig,
        plant: PlantConfig,
        rng: np.random.Generator,
        send: Callable[[int, bytes], None],
        firmware: Firmware = EMULATED_FIRMWARE,
    ) -> None:
        self.cfg = cfg
        self.base = cfg.base_id
        self.rng = rng
        self.send = send
        self.firmware = firmware
        self.calibration = emulated_calibration()
        self._to_gauges = np.linalg.inv(self.calibration.si)  # exactly the host's matrix, inverted
        self.noise = np.array([plant.force_noise_std_n] * 3 + [plant.torque_noise_std_nm] * 3)
        # the gauges' offset at power-up (what the host's bias removes)
        self.offset = self._to_gauges @ np.array([*plant.sensor_bias_n, 0.0, 0.0, 0.0])
        self._noise_gauges = self._to_gauges * self.noise
        # the finger's ⊥ and ∥ in sensor axes: the configured axes, turned by force_sensor.rotation
        # (a sensor mounted askew: its config is the truth the master's calibration must find)
        axes = finger_axes(cfg)
        self._normal_gauges = self._to_gauges[:, :3] @ axes[:, 0]
        self._tangential_gauges = self._to_gauges[:, :3] @ axes[:, 1]
        self._normal_list = self._normal_gauges.tolist()  # the hot path's plain-float copies
        self._tangential_list = self._tangential_gauges.tolist()
        self._noise_rows: list[list[float]] = []
        self._noise_at = 0
        self._ids: tuple[int, dict[int, int]] = (-1, {})  # (base, reply id by opcode), see _reply_ids
        self.slot = 0  # active calibration: 0 after power-up and reset (not stored)
        self.status = 0  # raised status bits (fault injection)
        self.echo_override: int | None = None  # fault injection: echo this instead of the slot
        self.pending_base: int | None = None  # set-base / set-rate act at the next power-up
        self.pending_divisor: int | None = None
        self.requests = 0  # read-gauge requests answered
        self.bad_requests = 0

    @property
    def offset(self) -> np.ndarray:
        """The gauges' offset at power-up (counts). Assign a new array to change it (fault
        injection: a gauge driven beyond its range); the hot path keeps a plain-float copy."""
        return self._offset

    @offset.setter
    def offset(self, value: np.ndarray) -> None:
        self._offset = np.array(value, dtype=float)
        self._offset_list = self._offset.tolist()

    # ------------------------------------------------------------------ fault injection
    def raise_status(self, bit: int) -> None:
        """Report status bit ``bit`` (0..15) in every reply from now on (with "any error")."""
        if not 0 <= bit <= 15:
            raise ValueError(f"status bit {bit}: expected 0..15")
        self.status |= 1 << bit

    def clear_status(self) -> None:
        self.status = 0

    # ------------------------------------------------------------------ bus side
    def gauges(self, f_normal: float, f_tangential: float) -> list[int]:
        """This sample's int16 gauges for the contact force (sensor axes), with noise and offset."""
        # G·(w + noise) + offset, with G's columns for the contact axes and G·diag(noise) ready.
        # Plain Python on the six floats: numpy's per-call overhead on 6-vectors costs more than
        # the arithmetic. The expression is the one numpy evaluated element by element
        # (noise + ((f⊥ g⊥ + f∥ g∥) + offset)), so the floats, and the rounded counts, are the same.
        # Written out for the board's six gauges: a loop over them cost twice as much.
        noise = self._noise_rows
        i = self._noise_at
        if i >= len(noise):
            noise = self._noise_rows = self._noise_block()
            i = 0
        self._noise_at = i + 1
        z0, z1, z2, z3, z4, z5 = noise[i]
        n0, n1, n2, n3, n4, n5 = self._normal_list
        t0, t1, t2, t3, t4, t5 = self._tangential_list
        o0, o1, o2, o3, o4, o5 = self._offset_list
        fn, ft = f_normal, f_tangential
        counts = [
            round(z0 + (fn * n0 + ft * t0 + o0)),
            round(z1 + (fn * n1 + ft * t1 + o1)),
            round(z2 + (fn * n2 + ft * t2 + o2)),
            round(z3 + (fn * n3 + ft * t3 + o3)),
            round(z4 + (fn * n4 + ft * t4 + o4)),
            round(z5 + (fn * n5 + ft * t5 + o5)),
        ]
        lim = GAUGE_LIMIT  # clipped as the board shows saturation
        if max(counts) > lim or min(counts) < -lim:
            counts = [lim if v > lim else -lim if v < -lim else v for v in counts]
        return counts

    def _noise_block(self) -> list[list[float]]:
        """The next :data:`NOISE_BLOCK` samples' gauge noise G·diag(σ)·z, one row per sample.

        numpy's Generator gives the same normals for one draw of 6·k values as for k draws of 6
        (as the plant's motor noise relies on), and the stacked ``matmul`` runs the same
        matrix-vector product per row as ``G @ z`` did per sample: bit-identical rows
        (tests/test_netft_sensor.py compares them with the per-sample product)."""
        z = self.rng.standard_normal((NOISE_BLOCK, 6))
        return np.matmul(self._noise_gauges, z[:, :, None])[:, :, 0].tolist()

    def _status_word(self) -> int:
        return self.status | STATUS_ANY_ERROR if self.status & ~STATUS_ANY_ERROR else self.status

    def on_frame(self, opcode: int, data: bytes, f_normal: float, f_tangential: float) -> bool:
        """Handle one frame on one of the board's 16 ids; returns False (and counts it) for a
        malformed request. Frames that are replies (another board's) are ignored."""
        if opcode == OP_READ_GAUGES and not data:  # the 1 kHz request: no checks below apply
            self.requests += 1
            a, b = encode_gauges(self._status_word(), self.gauges(f_normal, f_tangential))
            base, ids = self._ids
            if base != self.base:
                ids = self._reply_ids()
            send = self.send
            send(ids[OP_READ_GAUGES], a)
            send(ids[OP_GAUGES_B], b)
            return True
        if len(data) == REPLY_LENGTH.get(opcode, -1) and (
            opcode not in REQUEST_OPCODES or opcode == OP_READ_GAUGES
        ):
            return True  # another board's reply (gauges, matrix row 2/3, 3/3), not a request
        try:
            arg = decode_request(opcode, data)
        except ValueError:
            self.bad_requests += 1
            return False
        reply = self._reply
        if opcode == OP_READ_GAUGES:
            self.requests += 1
            a, b = encode_gauges(self._status_word(), self.gauges(f_normal, f_tangential))
            reply(OP_READ_GAUGES, a)
            reply(OP_GAUGES_B, b)
        elif opcode == OP_MATRIX_ROW:
            assert arg is not None
            for op, frame in zip(
                MATRIX_ROW_OPCODES, encode_matrix_row(self.calibration.matrix[arg].tolist()), strict=True
            ):
                reply(op, frame)
        elif opcode == OP_SERIAL:
            reply(OP_SERIAL, encode_serial(EMULATED_SERIAL))
        elif opcode == OP_SET_CALIBRATION:
            assert arg is not None
            self.slot = arg
            reply(OP_SET_CALIBRATION, bytes([arg if self.echo_override is None else self.echo_override]))
        elif opcode == OP_FIRMWARE:
            reply(OP_FIRMWARE, encode_firmware(self.firmware))
        elif opcode == OP_RESET:
            self.slot = 0  # no reply
        elif opcode == OP_SET_BASE_ID:
            self.pending_base = arg
            reply(OP_SET_BASE_ID, b"")
        elif opcode == OP_SET_BIT_RATE:
            self.pending_divisor = arg
            reply(OP_SET_BIT_RATE, b"")
        elif opcode == OP_COUNTS_PER_UNIT and self.firmware.at_least(3, 7):
            cal = self.calibration
            reply(OP_COUNTS_PER_UNIT, encode_counts(int(cal.counts_per_force), int(cal.counts_per_torque)))
        elif opcode == OP_UNIT_CODES and self.firmware.at_least(3, 7):
            reply(OP_UNIT_CODES, encode_units(*EMULATED_UNITS))
        elif opcode == OP_DIAGNOSTIC_ADC and self.firmware.at_least(3, 8):
            assert arg is not None
            reply(OP_DIAGNOSTIC_ADC, encode_adc(_ADC[arg]))
        # older firmware: no answer to the opcodes it does not have
        return True

    def _reply(self, opcode: int, data: bytes) -> None:
        self.send(self._reply_ids()[opcode], data)

    def _reply_ids(self) -> dict[int, int]:
        """The board's 16 ids by opcode, for the current ``base`` (built once per base)."""
        base, ids = self._ids
        if base != self.base:
            ids = {op: can_id(self.base, op) for op in range(16)}
            self._ids = (self.base, ids)
        return ids
