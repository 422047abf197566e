"""Bus budget: bit counts of classic CAN frames, and refusing a rate the bus cannot carry."""

from __future__ import annotations

import pytest

from hman_driver.busload import BusOverloadError, check_budget, cycle_budget, frame_bits
from hman_driver.config import load_config
from hman_driver.robot import HMan

GENEROUS = {
    "drives": {
        "pdos": [
            {"direction": "rx", "number": 1, "objects": [0x6040, 0x6071]},
            # the stop's controlword must also have an event RPDO (config.bounds)
            {"direction": "rx", "number": 2, "transmission": "event", "objects": [0x6040]},
            {"direction": "tx", "number": 1, "objects": [0x6041, 0x6064, 0x6077]},
            {"direction": "tx", "number": 2, "objects": [0x606C]},
        ]
    }
}


def test_frame_bits_match_the_can_spec() -> None:
    # 0-byte frame: 44 bits + 3 IFS = 47, worst-case stuffing adds (34-1)//4 = 8
    assert frame_bits(0, stuffing=False) == 47
    assert frame_bits(0) == 55
    assert frame_bits(8, stuffing=False) == 111
    assert frame_bits(8) == 135
    with pytest.raises(ValueError):
        frame_bits(9)


def test_default_mapping_leaves_headroom_at_1khz() -> None:
    budget = check_budget(load_config())
    assert budget.load <= 0.8
    assert budget.frames_per_cycle >= 7  # SYNC + 2 RPDO + 2 TPDO + request + 2 force frames
    assert "load" in budget.table()


def test_generous_mapping_is_refused_at_1khz_but_fits_at_500hz() -> None:
    cfg = load_config(overrides=GENEROUS)
    assert cycle_budget(cfg).bits_per_cycle > 1000
    with pytest.raises(BusOverloadError, match="max_bus_load"):
        check_budget(cfg)
    with pytest.raises(BusOverloadError):
        HMan(cfg, bus=object())  # type: ignore[arg-type]  # refused before touching the bus
    half = load_config(overrides={**GENEROUS, "loop": {"rate_hz": 500}})
    assert check_budget(half).load < 0.6
