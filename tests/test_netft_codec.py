"""The ATI NETCANOEM codec against frames written by hand from the manual's tables
(9610-05-1030, summary in ../shared/docs/ati-netcanoem.md): identifiers base << 4 | opcode, data
lengths, big-endian byte order. No expected frame here was produced by the codec."""

from __future__ import annotations

import numpy as np
import pytest

from hman_driver.codecs import netft as ft


def test_identifiers_follow_the_manuals_example_base_0x20() -> None:
    # The manual's example: base 0x20, read gauges on 0x200, reset on 0x20C.
    assert ft.can_id(0x20, ft.OP_READ_GAUGES) == 0x200
    assert ft.can_id(0x20, ft.OP_RESET) == 0x20C
    assert ft.can_id(0x20, ft.OP_FIRMWARE) == 0x20F
    assert ft.can_id(0x20, ft.OP_MATRIX_ROW) == 0x202
    assert list(ft.sensor_ids(0x20)) == list(range(0x200, 0x210))
    # the stack's default base
    assert ft.can_id(0x68, ft.OP_GAUGES_B) == 0x681
    assert ft.FACTORY_BASE == 0x20


@pytest.mark.parametrize("base", [0x80, -1, 0x100])
def test_base_must_be_seven_bits(base: int) -> None:
    with pytest.raises(ValueError, match="7 bits"):
        ft.can_id(base, 0)


def test_opcode_numbers_are_the_manuals() -> None:
    assert (ft.OP_READ_GAUGES, ft.OP_MATRIX_ROW, ft.OP_SERIAL, ft.OP_SET_CALIBRATION) == (0x0, 0x2, 0x5, 0x6)
    assert (ft.OP_COUNTS_PER_UNIT, ft.OP_UNIT_CODES, ft.OP_DIAGNOSTIC_ADC) == (0x7, 0x8, 0x9)
    assert (ft.OP_RESET, ft.OP_SET_BASE_ID, ft.OP_SET_BIT_RATE, ft.OP_FIRMWARE) == (0xC, 0xD, 0xE, 0xF)
    assert ft.MATRIX_ROW_OPCODES == (0x2, 0x3, 0x4)


def test_requests_data() -> None:
    assert ft.encode_request(ft.OP_READ_GAUGES) == b""  # no data
    assert ft.encode_request(ft.OP_SERIAL) == b""
    assert ft.encode_request(ft.OP_FIRMWARE) == b""
    assert ft.encode_request(ft.OP_RESET) == b""
    assert ft.encode_request(ft.OP_MATRIX_ROW, 5) == b"\x05"  # row Tz
    assert ft.encode_request(ft.OP_SET_CALIBRATION, 15) == b"\x0f"
    assert ft.encode_request(ft.OP_DIAGNOSTIC_ADC, 2) == b"\x02"  # thermistor
    assert ft.encode_request(ft.OP_SET_BASE_ID, 0x68) == b"\x68"
    assert ft.encode_request(ft.OP_SET_BIT_RATE, 1) == b"\x01"  # 2 Mbit/s / (1 + 1) = 1 Mbit/s


@pytest.mark.parametrize(
    ("opcode", "arg", "what"),
    [
        (ft.OP_MATRIX_ROW, 6, "argument 6"),
        (ft.OP_MATRIX_ROW, None, "argument None"),
        (ft.OP_SET_CALIBRATION, 16, "argument 16"),
        (ft.OP_DIAGNOSTIC_ADC, 1, "argument 1"),  # channel 1 is not in the manual's list
        (ft.OP_SET_BASE_ID, 0x80, "argument 128"),
        (ft.OP_READ_GAUGES, 1, "takes no argument"),
        (ft.OP_GAUGES_B, None, "not a request"),
    ],
)
def test_bad_requests_are_refused(opcode: int, arg: int | None, what: str) -> None:
    with pytest.raises(ValueError, match=what):
        ft.encode_request(opcode, arg)


def test_decode_request_refuses_malformed_frames() -> None:
    assert ft.decode_request(ft.OP_MATRIX_ROW, b"\x03") == 3
    assert ft.decode_request(ft.OP_READ_GAUGES, b"") is None
    for opcode, data in (
        (ft.OP_MATRIX_ROW, b""),
        (ft.OP_MATRIX_ROW, b"\x09"),
        (ft.OP_READ_GAUGES, b"\x00"),
        (0x3, b""),
    ):
        with pytest.raises(ValueError):
            ft.decode_request(opcode, data)


def test_gauges_are_big_endian_and_reordered() -> None:
    # opcode 0: status 0x8001, sg0 = -2, sg2 = 1, sg4 = 258; opcode 1: sg1 = 0x1234, sg3 = -32767, sg5 = 32767
    first = bytes.fromhex("8001 fffe 0001 0102")
    second = bytes.fromhex("1234 8001 7fff")
    status, sg = ft.decode_gauges(first, second)
    assert status == 0x8001
    assert sg == (-2, 0x1234, 1, -32767, 258, 32767)
    assert ft.encode_gauges(0x8001, [-2, 0x1234, 1, -32767, 258, 32767]) == (first, second)
    assert (ft.REPLY_LENGTH[ft.OP_READ_GAUGES], ft.REPLY_LENGTH[ft.OP_GAUGES_B]) == (8, 6)


def test_matrix_row_is_three_frames_of_two_big_endian_float32() -> None:
    # IEEE 754 single: 1.5 = 3fc00000, -2.0 = c0000000, 0.25 = 3e800000, 100.0 = 42c80000, -1.0 = bf800000
    frames = (
        bytes.fromhex("3fc00000c0000000"),
        bytes.fromhex("3e80000000000000"),
        bytes.fromhex("42c80000bf800000"),
    )
    assert ft.decode_matrix_row(frames) == (1.5, -2.0, 0.25, 0.0, 100.0, -1.0)
    assert ft.encode_matrix_row([1.5, -2.0, 0.25, 0.0, 100.0, -1.0]) == frames


def test_serial_is_eight_ascii_bytes() -> None:
    assert ft.decode_serial(b"ABC12345") == "ABC12345"
    assert ft.decode_serial(b"AB12\x00\x00\x00\x00") == "AB12"
    assert ft.encode_serial("AB12") == b"AB12    "
    with pytest.raises(ValueError, match="ASCII"):
        ft.decode_serial(b"\xff" * 8)


def test_calibration_echo_counts_units_adc_firmware() -> None:
    assert ft.decode_request(ft.OP_SET_CALIBRATION, b"\x03") == 3  # the echo has the request's layout
    assert ft.decode_counts(bytes.fromhex("000f4240000003e8")) == (1_000_000, 1000)
    assert ft.decode_units(b"\x01\x04") == (1, 4)  # lbf, N·mm
    assert ft.decode_adc(bytes.fromhex("1234")) == 0x1234
    fw = ft.decode_firmware(bytes.fromhex("03070102"))
    assert fw == (3, 7, 258) and fw.at_least(3, 7) and not fw.at_least(3, 8)
    assert not ft.decode_firmware(bytes.fromhex("03060000")).at_least(3, 7)
    assert ft.REPLY_LENGTH[ft.OP_FIRMWARE] == 4 and ft.REPLY_LENGTH[ft.OP_SET_CALIBRATION] == 1


# Written from the definitions: 1 lbf = 0.45359237 kg × 9.80665 m/s² = 4.4482216152605 N,
# 1 in = 0.0254 m, 1 ft = 0.3048 m, 1 kgf = 9.80665 N.
FORCE_N = {1: 4.4482216152605, 2: 1.0, 3: 4448.2216152605, 4: 1000.0, 5: 9.80665, 6: 0.00980665}
TORQUE_NM = {1: 0.1129848290276167, 2: 1.3558179483314004, 3: 1.0, 4: 0.001, 5: 0.0980665, 6: 1000.0}


@pytest.mark.parametrize("code", sorted(FORCE_N))
def test_every_unit_converts_to_si(code: int) -> None:
    n, nm = ft.unit_scales(code, code)
    assert n == pytest.approx(FORCE_N[code], rel=1e-13)
    assert nm == pytest.approx(TORQUE_NM[code], rel=1e-13)


def test_unknown_unit_code_is_named() -> None:
    with pytest.raises(ValueError, match="force unit code 7"):
        ft.unit_scales(7, 3)
    with pytest.raises(ValueError, match="torque unit code 0"):
        ft.unit_scales(2, 0)


def test_status_bits_named_as_in_the_manual_and_critical_marked() -> None:
    assert ft.status_conditions(0x8002) == ("dac_adc_check_too_high", "any_error")
    assert ft.status_conditions(1 << 9) == ("bit9",)  # reserved
    critical = {b for b in range(16) if ft.CRITICAL_MASK >> b & 1}
    assert critical == {1, 2, 3, 4, 5, 6, 7, 11, 12}
    assert ft.critical_conditions(0x0001 | 0x0100 | 0x4000 | 0x8000) == ()  # watchdog, config, CAN, any
    assert ft.critical_conditions(1 << 12) == ("sensor_temperature_too_low",)


def test_calibration_divides_by_counts_and_converts_units() -> None:
    m = np.zeros((6, 6))
    m[0, 0] = 2_000_000.0  # Fx: 2 lbf per sg0 count at 1e6 counts per lbf
    m[0, 1] = -1_000_000.0  # cross-coupling from sg1
    m[5, 5] = 3_000.0  # Tz: 3 lbf·in per sg5 count at 1000 counts per lbf·in
    cal = ft.Calibration(m, 1_000_000, 1_000, force_unit=1, torque_unit=1)
    w = cal.wrench((11, 4, 0, 0, 0, 5), np.array([1.0, 2.0, 0, 0, 0, 1.0]), status=0, sample=7)
    assert w.fx == pytest.approx((2 * 10 - 1 * 2) * 4.4482216152605, rel=1e-12)
    assert w.tz == pytest.approx(3 * 4 * 0.1129848290276167, rel=1e-12)
    assert (w.fy, w.fz, w.tx, w.ty) == (0.0, 0.0, 0.0, 0.0) and w.sample == 7
    assert cal.units == ("lbf", "lbf·in")
    with pytest.raises(ValueError, match="6 × 6"):
        ft.Calibration(np.zeros((5, 6)), 1, 1)
    with pytest.raises(ValueError, match="counts per unit"):
        ft.Calibration(m, 0, 1)
