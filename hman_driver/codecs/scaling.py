"""SI ↔ drive units. Torques travel in per-mille of a reference torque (the rated torque 0x6076,
or rated current × torque constant: ``TorqueScaling`` in the config), positions in encoder
increments (0x608F); nothing outside the codecs sees either."""

from __future__ import annotations

import math

INT16_MIN, INT16_MAX = -32768, 32767
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
TWO_PI = 2.0 * math.pi


def torque_to_permille(torque_nm: float, rated_nm: float) -> int:
    """N·m → ‰ of ``rated_nm`` (the drive's torque at 1000 ‰), rounded and clipped to int16
    (the drive clips further at 0x6072, the master at drives.max_torque_permille)."""
    value = round(torque_nm * 1000.0 / rated_nm)
    return INT16_MAX if value > INT16_MAX else INT16_MIN if value < INT16_MIN else value


def permille_to_torque(permille: int, rated_nm: float) -> float:
    return permille * rated_nm / 1000.0


def rad_to_increments(angle_rad: float, increments_per_rev: int) -> int:
    """rad → encoder increments, rounded (the quantisation a real encoder applies) and wrapped to
    int32 as a drive's position counter does."""
    value = round(angle_rad * increments_per_rev / TWO_PI)
    return (value - INT32_MIN) % 2**32 + INT32_MIN


def increments_to_rad(increments: int, increments_per_rev: int) -> float:
    return increments * TWO_PI / increments_per_rev


def rated_torque_to_wire(rated_nm: float) -> int:
    """0x6076 is in mN·m."""
    return round(rated_nm * 1000.0)


def rated_torque_from_wire(millinewton_metres: int) -> float:
    """0x6076 (mN·m, CiA 402-2) → N·m."""
    return millinewton_metres / 1000.0


def milliamps_to_amps(milliamps: int) -> float:
    """A rated current read from a drive in mA (0x6075 per CiA 402-2; 0x203B:01 on a Nanotec) → A."""
    return milliamps / 1000.0


def torque_per_thousand_from_current(rated_current_a: float, torque_constant_nm_per_a: float) -> float:
    """The torque at 1000 ‰ of a drive whose per-mille torques refer to the rated current:
    rated current × torque constant (N·m)."""
    return rated_current_a * torque_constant_nm_per_a
