"""Codec round trips (hypothesis) and bad input handling."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hman_driver.codecs.netft import Wrench
from hman_driver.codecs.objects import OBJECTS
from hman_driver.codecs.pdo import PdoCodec, decode_mapping_entry
from hman_driver.codecs.scaling import (
    increments_to_rad,
    permille_to_torque,
    rad_to_increments,
    torque_to_permille,
)

RANGES = {"b": (-128, 127), "B": (0, 255), "h": (-32768, 32767), "H": (0, 65535), "i": (-(2**31), 2**31 - 1), "I": (0, 2**32 - 1)}


@st.composite
def mapping_and_values(draw):  # type: ignore[no-untyped-def]
    objs = draw(st.lists(st.sampled_from(sorted(OBJECTS)), min_size=1, max_size=4))
    if sum(OBJECTS[o].size for o in objs) > 8:
        objs = objs[:1]
    vals = [draw(st.integers(*RANGES[OBJECTS[o].fmt])) for o in objs]
    return objs, vals


@given(mapping_and_values())
def test_pdo_round_trip(mv) -> None:  # type: ignore[no-untyped-def]
    objs, vals = mv
    codec = PdoCodec(objs)
    data = codec.pack(*vals)
    assert len(data) == codec.size == sum(OBJECTS[o].size for o in objs)
    assert list(codec.unpack(data)) == vals


def test_pdo_mapping_entries_encode_index_and_bits() -> None:
    codec = PdoCodec([0x6064, 0x6077])
    assert codec.mapping_entries() == [0x60640020, 0x60770010]
    assert decode_mapping_entry(0x60640020) == (0x6064, 0, 32)


def test_pdo_rejects_oversize_and_unknown_objects() -> None:
    with pytest.raises(ValueError, match="8"):
        PdoCodec([0x6064, 0x606C, 0x6077])
    with pytest.raises(KeyError, match="0x1234"):
        PdoCodec([0x1234])
    with pytest.raises(struct.error):
        PdoCodec([0x6064]).unpack(b"\x00\x01")


@given(st.floats(-5.0, 5.0), st.floats(0.01, 10.0))
def test_torque_scaling_round_trip_within_half_a_permille(t: float, rated: float) -> None:
    pm = torque_to_permille(t, rated)
    back = permille_to_torque(pm, rated)
    if abs(t * 1000 / rated) < 32767:
        assert abs(back - t) <= 0.5e-3 * rated + 1e-12


def test_torque_scaling_clips_to_int16() -> None:
    assert torque_to_permille(1e6, 0.1) == 32767
    assert torque_to_permille(-1e6, 0.1) == -32768


@given(st.floats(-1000.0, 1000.0), st.sampled_from([2048, 4096, 40000, 2**20]))
def test_encoder_round_trip_within_one_increment(angle: float, per_rev: int) -> None:
    inc = rad_to_increments(angle, per_rev)
    assert abs(increments_to_rad(inc, per_rev) - angle) <= math.pi / per_rev + 1e-9


def test_encoder_wraps_like_an_int32_counter() -> None:
    per_rev = 2**20
    turns = 2**31 / per_rev + 0.5
    inc = rad_to_increments(turns * 2 * math.pi, per_rev)
    assert -(2**31) <= inc < 0


def test_wrench_signed_axis() -> None:
    w = Wrench(1.0, 2.0, 3.0, 0, 0, 0)
    assert (w.axis("+z"), w.axis("-x"), w.axis("+y")) == (3.0, -1.0, 2.0)
