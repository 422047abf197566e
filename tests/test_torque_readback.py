"""A drive that does not take its torque RPDOs is found by reading its target torque 0x6071 back
by SDO (``hman_driver/readback.py``, ``Supervisor``'s read-back, condition ``torque_ignored``).

The SDO frames are written by hand from CiA 301 (initiate SDO upload, expedited): the request
byte 0 is ccs = 2 → 0x40, then index 0x6071 little-endian (71 60) and sub-index 00, 4 reserved
bytes; the answer byte 0 is scs = 2, n = 2 unused bytes, e = 1, s = 1 → 0b010_0_10_1_1 = 0x4B,
then the same index and sub-index and the INTEGER16 little-endian; an abort is 0x80 with the
abort code (UNSIGNED32 little-endian) in bytes 4-7.

The trials are the fault matrix's (``hman run``'s path: built-in emulator, sponge 8 mm from home,
surface search + 2 s indentation, recorded, flat out) with ``ignore-torque`` injected at several
times: on the code before the read-back (792cef9), injected at 3.0 or 3.5 s it was never detected
and the trial completed (the commands stayed within ``safety.max_torque_error_nm`` of the torque
the drive kept), at 2.5 s 921 cycles later, by the torque-following check.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from hman_driver.cia402 import DriveState, statusword_for
from hman_driver.config import load_config
from hman_driver.readback import ReadbackError, upload_request, upload_value
from hman_driver.robot import RobotState
from realtime import fault_matrix
from realtime.supervisor import MAX_UNANSWERED_READBACKS, SafetyStop, Supervisor

CFG = load_config()
REQUEST = bytes.fromhex("40 71 60 00 00 00 00 00")


def answer(value: int) -> bytes:
    """The drive's expedited upload answer for 0x6071:00 holding ``value`` (‰, INTEGER16)."""
    return bytes([0x4B, 0x71, 0x60, 0x00]) + value.to_bytes(2, "little", signed=True) + bytes(2)


def test_the_request_is_an_initiate_upload_of_0x6071() -> None:
    assert upload_request(0x6071, 0) == REQUEST


@pytest.mark.parametrize(
    ("frame", "value"),
    [
        ("4B 71 60 00 25 00 00 00", 37),  # 37 ‰
        ("4B 71 60 00 F7 FF 00 00", -9),  # INTEGER16: two's complement
    ],
)
def test_an_expedited_answer_gives_the_integer16(frame: str, value: int) -> None:
    assert upload_value(bytes.fromhex(frame), 0x6071, 0) == value


def test_an_answer_without_size_takes_the_objects_two_bytes() -> None:
    # e = 1, s = 0 (0x42): "size not indicated", the data is the object's own (INTEGER16: 2 bytes)
    assert upload_value(bytes.fromhex("42 71 60 00 E8 03 00 00"), 0x6071, 0) == 1000


@pytest.mark.parametrize(
    ("frame", "says"),
    [
        ("80 71 60 00 00 00 02 06", r"SDO abort 0x06020000"),  # object does not exist
        ("43 71 60 00 E8 03 00 00", "4 data bytes for INTEGER16 0x6071:00"),  # n = 0: 4 bytes
        ("41 71 60 00 02 00 00 00", "a segmented upload"),  # e = 0: segmented, size 2 indicated
    ],
)
def test_a_refusal_or_a_wrong_transfer_is_an_error_naming_it(frame: str, says: str) -> None:
    with pytest.raises(ReadbackError, match=says):
        upload_value(bytes.fromhex(frame), 0x6071, 0)


@pytest.mark.parametrize(
    "frame",
    [
        "4B 77 60 00 25 00 00 00",  # another object (0x6077)
        "4B 71 60 01 25 00 00 00",  # another sub-index
        "60 71 60 00 00 00 00 00",  # a download response (scs = 3)
        "4B 71 60 00 25 00",  # short
        "",
    ],
)
def test_what_is_no_answer_to_the_request_is_none(frame: str) -> None:
    assert upload_value(bytes.fromhex(frame), 0x6071, 0) is None


class Robot:
    """What the supervisor's read-back uses of HMan: the counts sent, SDO out and answers in."""

    def __init__(self) -> None:
        self.emcy_log: list = []
        self.can_errors: list[str] = []
        self.stats = type("Stats", (), {"bad_length": {}})()
        self.torque_sent = (0.0, 0.0)
        self.permille_sent = (0, 0)
        self.sdo_answers: list[bytes | None] = [None, None]
        self.requests: list[tuple[int, bytes]] = []

    def send_sdo(self, d: int, data: bytes) -> None:
        self.requests.append((d, data))


def supervisor(every: int = 2) -> tuple[Supervisor, Robot]:
    robot = Robot()
    return Supervisor(replace(CFG.safety, torque_readback_cycles=every), [1, 2], robot), robot


def healthy_state() -> RobotState:
    """A state every other check passes (torque actual = torque sent = 0: the torque following)."""
    enabled = statusword_for(DriveState.OPERATION_ENABLED)
    return RobotState(
        0, 0.0, 0.03, 0.0, 0.0, 0.0, 1.0, 0.2, None, (0.0, 0.0), (0.0, 0.0), (enabled, enabled), True, True, 0.0
    )


def test_the_drives_are_read_in_turn_every_torque_readback_cycles() -> None:
    sup, robot = supervisor(every=3)
    for _ in range(13):  # requests in cycles 3, 6, 9, 12; each answer judged a cycle later
        n = len(robot.requests)
        sup.check(healthy_state(), [])
        for d, _data in robot.requests[n:]:
            robot.sdo_answers[d] = answer(robot.permille_sent[d])  # a drive that took it
    assert [d for d, _ in robot.requests] == [0, 1, 0, 1]
    assert all(data == REQUEST for _, data in robot.requests)
    assert sup.readbacks == 4


def test_an_answer_equal_to_the_count_before_or_after_the_request_passes() -> None:
    """The drive may answer before the next RPDO arrives or after (and take a sync RPDO into
    0x6071 on receipt or at the SYNC): either command is one it took."""
    for answered in (5, 6):
        sup, robot = supervisor(every=1)
        robot.permille_sent = (5, 0)
        sup.check(healthy_state(), [])  # request to drive 0; the last command sent was 5
        robot.permille_sent = (6, 0)  # this cycle's command, sent after the request
        robot.sdo_answers[0] = answer(answered)
        sup.check(healthy_state(), [])
        assert sup.readbacks == 1


def test_an_answer_that_is_no_count_sent_stops_naming_the_node_and_the_counts() -> None:
    sup, robot = supervisor(every=1)
    robot.permille_sent = (120, 0)
    sup.check(healthy_state(), [])
    robot.permille_sent = (121, 0)
    robot.sdo_answers[0] = answer(119)  # one count off: the value of an RPDO it no longer takes
    with pytest.raises(SafetyStop) as exc:
        sup.check(healthy_state(), [])
    assert exc.value.condition == "torque_ignored"
    assert str(exc.value) == (
        "node 1 does not take its torque commands: its target torque 0x6071 reads 119 ‰ (SDO "
        "read-back), the commands sent meanwhile were 120, 121 ‰"
    )


def test_a_frame_that_is_no_answer_is_not_judged() -> None:
    sup, robot = supervisor(every=1)
    robot.permille_sent = (7, 0)
    sup.check(healthy_state(), [])
    robot.sdo_answers[0] = bytes.fromhex("4B 77 60 00 00 01 00 00")  # 0x6077, not what was asked
    sup.check(healthy_state(), [])  # request to drive 1 now
    assert sup.readbacks == 0
    robot.sdo_answers[0] = answer(7)  # the real answer, late: still judged on every count since
    sup.check(healthy_state(), [])
    assert sup.readbacks == 1


def test_read_backs_left_unanswered_stop() -> None:
    sup, robot = supervisor(every=1)
    with pytest.raises(SafetyStop) as exc:
        for _ in range(100):
            sup.check(healthy_state(), [])
            robot.sdo_answers[0] = bytes.fromhex("80 71 60 00 00 00 02 06")  # drive 0 refuses each
            robot.sdo_answers[1] = answer(0)
    assert exc.value.condition == "torque_ignored"
    assert f"node 1 left {MAX_UNANSWERED_READBACKS} read-backs" in str(exc.value)
    assert "last refusal: SDO abort 0x06020000" in str(exc.value)
    assert len([d for d, _ in robot.requests if d == 0]) == MAX_UNANSWERED_READBACKS  # each one unanswered


def test_off_sends_nothing() -> None:
    sup, robot = supervisor(every=0)
    for _ in range(50):
        sup.check(healthy_state(), [])
    assert robot.requests == []


@pytest.mark.parametrize("at_s", [0.5, 3.5])  # in the surface search; late in the indentation (never found before)
def test_a_drive_ignoring_its_torque_is_found_whenever_it_starts(at_s: float, tmp_path: Path) -> None:
    row, _, rec = fault_matrix.run_fault("ignore-torque", workdir=tmp_path, at_s=at_s)
    assert row.condition == "torque_ignored" and row.exit_code == 1, row
    assert rec is not None and "(SDO read-back)" in rec.status["reason"]
    # each drive is read every 2 × torque_readback_cycles; judged when its answer is in, a cycle on
    every = CFG.safety.torque_readback_cycles
    assert row.detected and row.detect_cycles is not None and row.detect_cycles <= 2 * every + 2, row
    assert row.safe_cycles is not None and row.safe_cycles <= fault_matrix.SAFE_WITHIN_CYCLES, row
    assert row.samples_lost == 0
