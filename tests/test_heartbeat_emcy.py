"""Heartbeat supervision and EMCY decoding (no bus: both are pure functions of frames and time)."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hman_driver.emcy import Emcy, decode_emcy, emcy_text, error_register_names
from hman_driver.heartbeat import HeartbeatMonitor

# -- heartbeat -------------------------------------------------------------------------------


def test_nodes_heard_within_timeout_are_alive():
    mon = HeartbeatMonitor([1, 2], timeout_s=0.1)
    mon.start(0.0)
    assert mon.feed(0x701, b"\x7f", 0.02)
    assert mon.feed(0x702, b"\x05", 0.03)
    assert mon.check(0.1) == []
    assert mon.state(1) == "PRE-OPERATIONAL" and mon.state(2) == "OPERATIONAL"
    assert mon.state_code(2) == 5 and mon.last_seen(2) == 0.03


def test_node_never_heard_is_lost_after_timeout_from_start():
    mon = HeartbeatMonitor([1, 2], timeout_s=0.1)
    mon.start(10.0)
    mon.feed(0x701, b"\x05", 10.05)
    assert mon.check(10.1) == []  # node 2 still has until 10.1
    assert mon.check(10.1001) == [2]
    assert mon.state(2) is None and mon.last_seen(2) is None


def test_silent_node_is_lost_and_comes_back():
    mon = HeartbeatMonitor([1, 2], timeout_s=0.1)
    mon.start(0.0)
    for k in range(10):
        t = 0.02 * k
        mon.feed(0x701, b"\x05", t)
        if t < 0.05:
            mon.feed(0x702, b"\x05", t)
    assert mon.check(0.18) == [2]
    mon.feed(0x702, b"\x05", 0.19)
    assert mon.check(0.19) == []


def test_first_check_starts_supervision():
    mon = HeartbeatMonitor([3], timeout_s=0.5)
    assert mon.check(100.0) == []
    assert mon.check(100.6) == [3]


def test_feed_ignores_other_frames_and_records_bootups():
    mon = HeartbeatMonitor([1], timeout_s=0.1)
    assert not mon.feed(0x181, b"\x00\x00", 0.0)  # a TPDO
    assert not mon.feed(0x705, b"\x05", 0.0)  # a node not watched
    assert not mon.feed(0x701, b"", 0.0)  # no state byte
    assert mon.malformed == 1
    assert mon.feed(0x701, b"\x00", 0.0)  # boot-up
    assert mon.boot_count(1) == 1 and mon.state(1) == "INITIALISING"
    assert mon.feed(0x701, b"\x85", 0.01)  # node-guarding toggle bit is masked
    assert mon.state_code(1) == 5


def test_monitor_rejects_bad_arguments():
    with pytest.raises(ValueError):
        HeartbeatMonitor([], 0.1)
    with pytest.raises(ValueError):
        HeartbeatMonitor([128], 0.1)
    with pytest.raises(ValueError):
        HeartbeatMonitor([1], 0.0)


# -- EMCY ------------------------------------------------------------------------------------


def test_decode_fault_emcy():
    data = struct.pack("<HB5s", 0x2310, 0x03, b"\x01\x02\x03\x04\x05")
    e = decode_emcy(1, data)
    assert e == Emcy(1, 0x2310, 0x03, b"\x01\x02\x03\x04\x05", "continuous over-current")
    assert not e.is_reset and not e.malformed
    assert "0x2310" in str(e) and "node 1" in str(e)
    assert error_register_names(e.register) == ("generic", "current")


def test_decode_reset_emcy():
    e = decode_emcy(2, bytes(8))
    assert e.is_reset and e.code == 0 and e.text == "error reset or no error"


def test_pdo_length_codes_have_texts():
    assert emcy_text(0x8210) == "PDO not processed due to length error"
    assert emcy_text(0x8220) == "PDO length exceeded"
    assert emcy_text(0x8130) == "life guard error or heartbeat error"


def test_unknown_code_gets_its_class_text():
    assert emcy_text(0x4321) == "temperature"
    assert emcy_text(0xFF42) == "device specific"


def test_short_frame_is_flagged_not_raised():
    e = decode_emcy(1, b"\x10\x23\x03")
    assert e.malformed and e.code == 0x2310 and e.register == 3 and e.vendor == bytes(5)
    empty = decode_emcy(1, b"")
    assert empty.malformed and not empty.is_reset and "malformed" in empty.text


def test_long_frame_is_flagged():
    e = decode_emcy(1, bytes(8) + b"\xff")
    assert e.malformed and not e.is_reset


@given(st.binary(max_size=12), st.integers(1, 127))
def test_decode_never_raises(data, node):
    e = decode_emcy(node, data)
    assert e.malformed == (len(data) != 8)
    assert len(e.vendor) == 5
    if len(data) >= 2:
        assert e.code == int.from_bytes(data[:2], "little")


def test_resume_forgives_a_gap_in_listening_but_not_a_dead_node() -> None:
    mon = HeartbeatMonitor([1, 2], 0.1)
    mon.start(0.0)
    mon.feed(0x701, b"\x05", 0.01)
    mon.feed(0x702, b"\x05", 0.01)
    assert mon.check(0.5) == [1, 2]  # nobody read the bus for 0.5 s: both look silent
    mon.resume(0.5)
    assert mon.check(0.55) == []  # silence counts from the resume
    mon.feed(0x701, b"\x05", 0.56)
    assert mon.check(0.65) == [2]  # node 2 really is gone


def test_a_heartbeat_stamped_earlier_than_the_last_still_counts() -> None:
    # check() keeps the earliest reference time between calls: a frame stamped before it (a
    # second clock, a replayed backlog) must lower it, or a node would be found late.
    mon = HeartbeatMonitor([1, 2], 0.1)
    mon.start(1.0)
    mon.feed(0x701, b"\x05", 1.0)
    mon.feed(0x702, b"\x05", 1.0)
    assert mon.check(1.05) == []
    mon.feed(0x702, b"\x05", 0.5)  # node 2 last heard at 0.5 now
    assert mon.check(1.05) == [2]


def test_start_after_a_check_moves_a_silent_node_deadline_back() -> None:
    mon = HeartbeatMonitor([1], 0.1)
    mon.start(10.0)
    assert mon.check(10.05) == []
    mon.start(9.0)  # supervision declared to have begun earlier: node 1 is overdue already
    assert mon.check(10.05) == [1]


_EVENTS = st.lists(
    st.tuples(st.sampled_from(["feed1", "feed2", "check", "resume"]), st.floats(0.0, 0.3)), max_size=30
)


@given(_EVENTS)
def test_check_agrees_with_the_rule_written_out(events: list[tuple[str, float]]) -> None:
    # The rule from check()'s docstring, by hand: lost when silent (since the last heartbeat,
    # the start or the last resume, whichever is latest) for more than timeout_s.
    mon = HeartbeatMonitor([1, 2], 0.1)
    mon.start(0.0)
    last = {1: 0.0, 2: 0.0}
    listen = 0.0
    t = 0.0
    for kind, dt in events:
        t += dt
        if kind == "feed1" or kind == "feed2":
            node = int(kind[-1])
            mon.feed(0x700 + node, b"\x05", t)
            last[node] = t
        elif kind == "resume":
            mon.resume(t)
            listen = t
        else:
            assert mon.check(t) == [n for n in (1, 2) if t - max(last[n], listen) > 0.1]
