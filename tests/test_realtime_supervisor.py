"""The safety supervisor: every stop reason, from hand-made robot states."""

from __future__ import annotations

import pytest

from estimation.dekf import Divergence
from hman_driver.cia402 import DriveState, statusword_for
from hman_driver.config.schema import SafetyConfig
from hman_driver.robot import RobotState
from realtime.supervisor import SafetyStop, Supervisor

CFG = SafetyConfig(
    max_normal_force_n=30.0,
    max_speed_m_per_s=0.5,
    workspace_normal_m=(-0.01, 0.12),
    workspace_tangential_m=(-0.15, 0.15),
    max_missed_cycles=5,
)
NODES = [1, 2]
ENABLED = statusword_for(DriveState.OPERATION_ENABLED)


def state(**kw: object) -> RobotState:
    base = dict(
        cycle=0,
        t=0.0,
        x_normal=0.03,
        x_tangential=0.0,
        v_normal=0.0,
        v_tangential=0.0,
        force_normal=1.0,
        force_tangential=0.2,
        wrench=None,
        q=(0.0, 0.0),
        torque=(0.0, 0.0),
        statusword=(ENABLED, ENABLED),
        drives_fresh=True,
        force_fresh=True,
        receive_time=0.0,
    )
    base.update(kw)
    return RobotState(**base)  # type: ignore[arg-type]


def stop_reason(st: RobotState, lost: list[int] | None = None, sup: Supervisor | None = None) -> str:
    sup = sup or Supervisor(CFG, NODES)
    with pytest.raises(SafetyStop) as exc:
        sup.check(st, lost or [])
    return str(exc.value)


def test_a_healthy_state_passes() -> None:
    sup = Supervisor(CFG, NODES)
    for _ in range(100):
        sup.check(state(), [])
    # at the edges of every limit, still fine
    sup.check(
        state(force_normal=30.0, x_normal=0.12, x_tangential=-0.15, v_normal=-0.5, v_tangential=0.5), []
    )
    sup.check(state(x_normal=-0.01, x_tangential=0.15), [])
    # a statusword not heard yet (0) is not a state
    sup.check(state(statusword=(0, ENABLED)), [])


def test_force_limit() -> None:
    msg = stop_reason(state(force_normal=30.5))
    assert "normal force 30.5 N" in msg and "max_normal_force_n = 30.0" in msg


@pytest.mark.parametrize(
    ("kw", "what"),
    [
        ({"x_normal": 0.1201}, "x⊥ = 0.1201 m outside safety.workspace_normal_m"),
        ({"x_normal": -0.0101}, "x⊥ = -0.0101 m outside"),
        ({"x_tangential": 0.151}, "x∥ = 0.1510 m outside safety.workspace_tangential_m"),
        ({"x_tangential": -0.2}, "x∥ = -0.2000 m outside"),
    ],
)
def test_workspace(kw: dict, what: str) -> None:
    assert what in stop_reason(state(**kw))


@pytest.mark.parametrize("kw", [{"v_normal": 0.51}, {"v_normal": -0.6}, {"v_tangential": -0.51}])
def test_speed_limit(kw: dict) -> None:
    assert "max_speed_m_per_s = 0.5" in stop_reason(state(**kw))


def test_lost_heartbeat_names_the_nodes() -> None:
    assert stop_reason(state(), lost=[2]) == "heartbeat lost from node(s) 2"
    assert stop_reason(state(), lost=[1, 2]) == "heartbeat lost from node(s) 1, 2"


@pytest.mark.parametrize(
    "drive_state",
    [DriveState.FAULT, DriveState.QUICK_STOP_ACTIVE, DriveState.SWITCHED_ON, DriveState.SWITCH_ON_DISABLED],
)
def test_drive_leaving_operation_enabled(drive_state: DriveState) -> None:
    sw = statusword_for(drive_state)
    msg = stop_reason(state(statusword=(ENABLED, sw)))
    assert msg.startswith("node 2 left OPERATION ENABLED")
    assert drive_state.value in msg and f"0x{sw:04X}" in msg
    # A stale statusword (the drive's TPDOs missed this cycle) is not judged.
    Supervisor(CFG, NODES).check(state(statusword=(ENABLED, sw), drives_fresh=False), [])


@pytest.mark.parametrize(
    ("fresh", "what"),
    [({"drives_fresh": False}, "drive TPDOs"), ({"force_fresh": False}, "force sensor data")],
)
def test_missed_cycles(fresh: dict, what: str) -> None:
    sup = Supervisor(CFG, NODES)
    stale = state(**fresh)
    for _ in range(CFG.max_missed_cycles):  # up to max_missed_cycles in a row are tolerated
        sup.check(stale, [])
    msg = stop_reason(stale, sup=sup)
    assert msg == f"{CFG.max_missed_cycles + 1} consecutive cycles without {what}"


def test_missed_cycles_counter_resets_on_a_fresh_cycle() -> None:
    sup = Supervisor(CFG, NODES)
    stale = state(force_fresh=False)
    for _ in range(10):
        for _ in range(CFG.max_missed_cycles):
            sup.check(stale, [])
        sup.check(state(), [])
        assert sup.missed == 0


def test_heartbeat_is_checked_first() -> None:
    # Several things wrong at once: the reason names the most fundamental one.
    bad = state(force_normal=100.0, x_normal=1.0, drives_fresh=False)
    assert stop_reason(bad, lost=[1]).startswith("heartbeat lost")


@pytest.mark.parametrize(("code", "name"), [(0x7F, "PRE-OPERATIONAL"), (0x04, "STOPPED")])
def test_a_drive_leaving_nmt_operational_stops(code: int, name: str) -> None:
    # heartbeat state bytes from CiA 301: 0x05 operational, 0x7F pre-operational, 0x04 stopped, 0x00 boot-up
    Supervisor(CFG, NODES).check(state(nmt_state=(0x05, 0x05)), [])
    Supervisor(CFG, NODES).check(state(nmt_state=(None, None)), [])  # no heartbeat yet: the timeout's job
    reason = stop_reason(state(nmt_state=(0x05, code)))
    assert reason.startswith(f"node 2 left NMT OPERATIONAL: its heartbeat reports {name}")
    assert f"(0x{code:02X})" in reason


def test_sensor_fault_stops_naming_it() -> None:
    reason = stop_reason(state(sensor_fault="critical status eeprom_failure (status word 0x8080)"))
    assert reason == "force sensor fault: critical status eeprom_failure (status word 0x8080)"


def stop_of(st: RobotState, sup: Supervisor) -> SafetyStop:
    with pytest.raises(SafetyStop) as exc:
        sup.check(st, [])
    return exc.value


def test_a_boot_up_during_the_trial_is_a_reboot() -> None:
    # CiA 301: the boot-up message is the heartbeat id with the state byte 0x00
    exc = stop_of(state(nmt_state=(0x05, 0x00)), Supervisor(CFG, NODES))
    assert exc.condition == "reboot"
    assert str(exc).startswith("node 2 rebooted")


class FakeStats:
    def __init__(self) -> None:
        self.bad_length: dict[int, int] = {}


class FakeRobot:
    """What the supervisor reads from HMan: decoded EMCYs, error-frame classes, length errors."""

    def __init__(self) -> None:
        self.emcy_log: list = []
        self.can_errors: list[str] = []
        self.stats = FakeStats()
        self.torque_sent = (0.0, 0.0)
        self.permille_sent = (0, 0)
        self.sdo_answers: list[bytes | None] = [None, None]
        self.sdo_sent: list[tuple[int, bytes]] = []  # (drive index, data) of each SDO request

    def send_sdo(self, d: int, data: bytes) -> None:
        self.sdo_sent.append((d, data))


def test_an_emcy_stops_naming_node_code_and_register() -> None:
    from hman_driver.emcy import decode_emcy

    robot = FakeRobot()
    robot.emcy_log.append(decode_emcy(1, bytes.fromhex("1023 00 0000000000")))  # earlier, before the trial
    sup = Supervisor(CFG, NODES, robot)
    sup.check(state(), [])
    # CiA 301 EMCY payload: error code 0x2310 little-endian, error register 0x03, 5 vendor bytes
    robot.emcy_log.append(decode_emcy(2, bytes.fromhex("1023 03 0000000000")))
    exc = stop_of(state(), sup)
    assert exc.condition == "emcy"
    assert "node 2" in str(exc) and "0x2310" in str(exc) and "0x03" in str(exc)


def test_an_emcy_error_reset_does_not_stop() -> None:
    from hman_driver.emcy import decode_emcy

    robot = FakeRobot()
    sup = Supervisor(CFG, NODES, robot)
    robot.emcy_log.append(decode_emcy(1, bytes(8)))  # 0x0000: error reset / no error
    sup.check(state(), [])


@pytest.mark.parametrize(("kind", "condition"), [("bus-off", "bus_off"), ("error-passive", "can_error")])
def test_bus_off_and_error_passive_stop_at_once(kind: str, condition: str) -> None:
    robot = FakeRobot()
    sup = Supervisor(CFG, NODES, robot)
    robot.can_errors.append(kind)
    assert stop_of(state(), sup).condition == condition


def test_other_error_frames_stop_beyond_their_budget() -> None:
    from dataclasses import replace

    robot = FakeRobot()
    sup = Supervisor(replace(CFG, max_error_frames=3), NODES, robot)
    for _ in range(3):
        robot.can_errors.append("error")
        sup.check(state(), [])
    robot.can_errors.append("error-warning")
    exc = stop_of(state(), sup)
    assert exc.condition == "can_error" and "4 CAN error frames" in str(exc)


def test_frames_with_a_wrong_length_are_a_warning_once() -> None:
    robot = FakeRobot()
    events: list[tuple[float, str, str]] = []
    sup = Supervisor(CFG, NODES, robot, lambda t, src, what: events.append((t, src, what)))
    robot.stats.bad_length[0x181] = 1
    sup.check(state(t=0.5), [])
    robot.stats.bad_length[0x181] = 2
    sup.check(state(t=0.6), [])
    assert sup.warned == {"bad_frames": 2}
    assert events == [
        (0.5, "supervisor", "warning (bad_frames): frames with a wrong length on CAN id(s) 0x181")
    ]


@pytest.mark.parametrize("ft", [30.5, -30.5])
def test_tangential_force_limit(ft: float) -> None:
    exc = stop_of(state(force_tangential=ft), Supervisor(CFG, NODES))
    assert exc.condition == "force_tangential" and "safety.max_tangential_force_n = 30.0" in str(exc)
    Supervisor(CFG, NODES).check(state(force_tangential=-30.0), [])


def test_a_frozen_sensor_stops_after_its_budget() -> None:
    from hman_driver.codecs.netft import Wrench

    sup = Supervisor(CFG, NODES)
    # the host's sample counter differs every time; the values do not: a replayed frame
    for i in range(CFG.max_frozen_samples):
        sup.check(state(wrench=Wrench(0.1, 0.2, 1.0, 0.0, 0.0, 0.0, 0, i)), [])
    exc = stop_of(state(wrench=Wrench(0.1, 0.2, 1.0, 0.0, 0.0, 0.0, 0, 99)), sup)
    assert exc.condition == "sensor_frozen"
    sup = Supervisor(CFG, NODES)
    for i in range(3 * CFG.max_frozen_samples):  # noise: a new value every sample
        sup.check(state(wrench=Wrench(0.1 + 1e-3 * (i % 2), 0.2, 1.0, 0.0, 0.0, 0.0, 0, i)), [])


def test_consecutive_overruns_stop_single_ones_do_not() -> None:
    from dataclasses import replace

    sup = Supervisor(replace(CFG, max_overrun_cycles=3), NODES)
    for _ in range(10):  # late now and then, on time between
        sup.check_timing(0.0015, 0.001, 0.0)
        sup.check_timing(0.0002, 0.001, 0.0)
    for _ in range(3):
        sup.check_timing(0.002, 0.001, 0.0)
    with pytest.raises(SafetyStop) as exc:
        sup.check_timing(0.002, 0.001, 0.0)
    assert exc.value.condition == "overrun"


class FakeDekf:
    healthy = False
    fault_reason = "covariance blow-up at step 12"


class OutOfRangeDekf:
    """A filter that runs (healthy) with μ̂ outside [0, 3]."""

    healthy = True
    fault_reason = ""

    def divergence(self) -> Divergence:
        return Divergence("physical", "μ̂ = 5.06 outside [0, 3] at step 4100")


@pytest.mark.parametrize("reaction", [None, "quick_stop"])
def test_an_estimate_outside_its_physical_range_warns_once_or_takes_its_reaction(reaction: str | None) -> None:
    from dataclasses import replace

    events: list = []
    cfg = CFG if reaction is None else replace(CFG, reactions={"estimator_range": reaction})
    sup = Supervisor(cfg, NODES, None, lambda *e: events.append(e))
    if reaction is None:  # the default: a warning, once, and the trial goes on
        sup.check_estimator(OutOfRangeDekf(), 1.0)
        sup.check_estimator(OutOfRangeDekf(), 1.001)
        assert len(events) == 1 and "warning (estimator_range)" in events[0][2] and "μ̂ = 5.06" in events[0][2]
        assert sup.warned == {"estimator_range": 2}
    else:
        with pytest.raises(SafetyStop) as exc:
            sup.check_estimator(OutOfRangeDekf(), 1.0)
        assert exc.value.condition == "estimator_range"


@pytest.mark.parametrize("reaction", ["quick_stop", "hold", "warn"])
def test_estimator_divergence_takes_its_configured_reaction(reaction: str) -> None:
    from dataclasses import replace

    events: list = []
    sup = Supervisor(replace(CFG, estimator_reaction=reaction), NODES, None, lambda *e: events.append(e))
    if reaction == "quick_stop":
        with pytest.raises(SafetyStop) as exc:
            sup.check_estimator(FakeDekf(), 1.0)
        assert exc.value.condition == "estimator" and "covariance blow-up at step 12" in str(exc.value)
    else:
        sup.check_estimator(FakeDekf(), 1.0)
        sup.check_estimator(FakeDekf(), 1.001)
        assert len(events) == 1 and "estimator diverged" in events[0][2]


def test_a_drive_that_does_not_follow_its_torque_stops() -> None:
    from dataclasses import replace

    robot = FakeRobot()
    robot.torque_sent = (0.0, 0.0)
    sup = Supervisor(replace(CFG, max_torque_error_nm=0.02, max_torque_error_cycles=3), NODES, robot)
    # the TPDO of cycle k reports the torque sent two cycles before (actuation delay 1 + 1)
    sent = [(0.05 * k, 0.0) for k in range(16)]
    for k in range(8):
        robot.torque_sent = sent[k - 1] if k else (0.0, 0.0)
        sup.check(state(torque=sent[k - 2] if k >= 2 else (0.0, 0.0)), [])  # follows: fine
    stuck = sent[5]
    with pytest.raises(SafetyStop) as exc:
        for k in range(8, 16):  # node 1 stays at the torque sent in cycle 5 (0.25 N·m)
            robot.torque_sent = sent[k - 1]
            sup.check(state(torque=(stuck[0], 0.0)), [])
    assert exc.value.condition == "torque_ignored"
    assert str(exc.value).startswith("node 1 does not follow its torque command: actual 0.2500 N·m, sent 0.4500")
    assert k == 11  # the 4th cycle off, one beyond max_torque_error_cycles
