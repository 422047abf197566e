"""Safety supervisor: checks every cycle's state and says when the trial must stop.

A stop is never silent: :class:`SafetyStop` names the condition and says what was exceeded or
lost. Each condition has a reaction (the table :data:`CONDITIONS`, in
``hman_driver/config/reactions.py``: its default and the reactions it may be given; configured
in ``safety.reactions`` and ``safety.estimator_reaction``):

* ``quick_stop`` — raise :class:`SafetyStop`; the loop zeroes the torque and the caller's
  :meth:`hman_driver.robot.HMan.shutdown` sends CiA 402 quick stop, then disable voltage.
* ``retract`` — raise :class:`SafetyStop` with ``reaction`` "retract": the trial stops acting and
  runs :class:`realtime.actions.retract.Retract` (back along −⊥ by the clearance, speed- and
  force-limited, bounded in time), then ends as a quick stop does. Only for conditions where the
  drives and the sensor still work (force, workspace, speed, estimator, action). While it runs
  (:attr:`Supervisor.retracting`) the supervisor still watches the drives, the sensor, the bus and
  the timing — any stop then is a quick stop — and leaves force, workspace, speed and estimator to
  the retract's own limits (it starts outside them).
* ``hold`` — (estimator only) keep going on the measured state, the estimate frozen.
* ``warn`` — an event in the trial's record (once per condition, with the count at the end).
"""

from __future__ import annotations

import collections
from collections.abc import Callable
from typing import Any

from hman_driver.cia402 import DriveState, decode_state
from hman_driver.config.reactions import CONDITIONS, HOLD, QUICK_STOP, RETRACT, STOPPING, WARN
from hman_driver.config.schema import SafetyConfig
from hman_driver.heartbeat import NMT_OPERATIONAL, nmt_state_name
from hman_driver.readback import TARGET_TORQUE, ReadbackError, upload_request, upload_value
from hman_driver.robot import RobotState

__all__ = [
    "CONDITIONS", "HOLD", "QUICK_STOP", "REACTIONS", "RETRACT", "WARN", "SafetyStop", "Supervisor", "bus_failed"
]

#: each condition's default reaction
REACTIONS = {k: c.default for k, c in CONDITIONS.items()}
#: what a retract watches itself (it starts beyond these limits); the supervisor skips them meanwhile
RETRACT_WATCHES = frozenset({"force_normal", "force_tangential", "workspace", "speed", "estimator"})

#: read-backs of 0x6071 in a row a drive leaves unanswered (or refuses) before it is a stop: its
#: commands can no longer be checked
MAX_UNANSWERED_READBACKS = 3
_READBACK_REQUEST = upload_request(*TARGET_TORQUE)

#: drive states that stop a dry run (its drives are never enabled)
_NOT_IN_DRY_RUN = (DriveState.OPERATION_ENABLED, DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE)


class SafetyStop(RuntimeError):
    """The supervisor stopped the trial; ``str()`` says why, ``condition`` names the check."""

    def __init__(self, condition: str, message: str, reaction: str = QUICK_STOP) -> None:
        super().__init__(message)
        self.condition = condition
        self.reaction = reaction  # quick_stop or retract


class Supervisor:
    """``check(st, lost)`` every cycle; ``robot`` (an :class:`~hman_driver.robot.HMan`) adds its
    EMCYs, error frames and length errors; ``on_event(t, source, text)`` records warnings;
    ``drives_enabled`` False (a dry run): a drive found OPERATION ENABLED or in FAULT stops the
    trial instead of one that left OPERATION ENABLED."""

    def __init__(
        self,
        cfg: SafetyConfig,
        node_ids: list[int],
        robot: Any = None,
        on_event: Callable[[float, str, str], None] | None = None,
        torque_lag_cycles: int = 2,
        drives_enabled: bool = True,
    ) -> None:
        self.cfg = cfg
        self.node_ids = node_ids
        self.robot = robot
        self.on_event = on_event
        self.drives_enabled = drives_enabled
        self.missed = 0
        self.frozen = 0
        self.overruns = 0
        self.error_frames = 0
        self.warned: dict[str, int] = {}
        # the torque a TPDO reports acted over the period before its SYNC: the RPDO sent
        # torque_lag_cycles cycles earlier (actuation_delay_cycles + 1)
        self._sent: collections.deque[tuple[float, float]] = collections.deque(maxlen=torque_lag_cycles)
        self.torque_off = 0
        # The read-back of 0x6071 (hman_driver.readback): every torque_readback_cycles one
        # request, the drives in turn. While a drive's request is out, _window[d] holds every
        # count sent to it since the last one before the request: a drive may answer before or
        # after the next RPDO arrives (and take a sync RPDO into 0x6071 on receipt or at SYNC).
        n = len(node_ids)
        self._rb_every = cfg.torque_readback_cycles if robot is not None else 0
        self._rb_countdown = self._rb_every
        self._rb_turn = 0
        self._rb_window: list[list[int] | None] = [None] * n
        self._rb_out = 0  # drives with a request out
        self._rb_unanswered = [0] * n
        self._rb_why = [""] * n  # the last refusal (an SDO abort) of each drive's read-back
        self.readbacks = 0  # answers checked (for tests and the report)
        self._nmt_passed: object = None  # the last NMT states / statuswords that passed their check
        self._sw_passed: object = None
        self._lag = torque_lag_cycles
        self._last_wrench: object = None
        self._emcy_seen = len(robot.emcy_log) if robot is not None else 0
        self._err_seen = len(robot.can_errors) if robot is not None else 0
        self._bad_seen = sum(robot.stats.bad_length.values()) if robot is not None else 0
        self.reactions = {c: cfg.reaction(c) for c in CONDITIONS}
        self.retracting = False  # a retract runs: every stop is a quick stop, RETRACT_WATCHES skipped

    def stop(self, condition: str, message: str, t: float = 0.0) -> None:
        """React to ``condition``: raise :class:`SafetyStop` or record a warning."""
        reaction = self.reactions[condition]
        if self.retracting:
            if condition in RETRACT_WATCHES:
                return
            if reaction in STOPPING:
                raise SafetyStop(condition, message, QUICK_STOP)
        elif reaction in STOPPING:
            raise SafetyStop(condition, message, reaction)
        n = self.warned.get(condition, 0)
        self.warned[condition] = n + 1
        if n == 0 and self.on_event is not None:
            self.on_event(t, "supervisor", f"warning ({condition}): {message}")

    def check(self, st: RobotState, lost: list[int]) -> None:
        """Raise :class:`SafetyStop` if the state is unsafe."""
        if self.robot is not None:
            self._check_bus(st.t)
        self._check_drives(st, lost)
        if self.robot is not None:
            self._check_torque(st)
            if self._rb_out:
                self._check_readback(st.t)
            if self._rb_every:
                self._rb_countdown -= 1
                if self._rb_countdown <= 0:
                    self._request_readback(st.t)
        self._check_sensor(st)
        self._check_motion(st)

    def _check_bus(self, t: float) -> None:
        robot = self.robot
        emcys, errors = robot.emcy_log, robot.can_errors
        while self._emcy_seen < len(emcys):
            e = emcys[self._emcy_seen]
            self._emcy_seen += 1
            if not e.is_reset:
                self.stop("emcy", str(e), t)
        while self._err_seen < len(errors):
            kind = errors[self._err_seen]
            self._err_seen += 1
            self.error_frames += 1
            if kind == "bus-off":
                self.stop("bus_off", "CAN controller bus-off (error frame)", t)
            elif kind == "error-passive":
                self.stop("can_error", "CAN controller error-passive (error frame)", t)
            elif self.error_frames > self.cfg.max_error_frames:
                self.stop(
                    "can_error",
                    f"{self.error_frames} CAN error frames, above safety.max_error_frames = {self.cfg.max_error_frames}",
                    t,
                )
        bad = sum(robot.stats.bad_length.values())
        if bad > self._bad_seen:
            self._bad_seen = bad
            ids = ", ".join(f"0x{i:03X}" for i in sorted(robot.stats.bad_length))
            self.stop("bad_frames", f"frames with a wrong length on CAN id(s) {ids}", t)

    def _check_drives(self, st: RobotState, lost: list[int]) -> None:
        if lost:
            self.stop("heartbeat_lost", f"heartbeat lost from node(s) {', '.join(map(str, lost))}", st.t)
        # The NMT states and statuswords change a few times per trial: each is checked when it
        # differs from the last that passed. Their conditions only stop (CONDITIONS: no warn),
        # so a value that passed once passes again.
        if st.nmt_state != self._nmt_passed:
            self._check_nmt(st)
            self._nmt_passed = st.nmt_state
        if st.drives_fresh and st.force_fresh:
            self.missed = 0
        else:
            self.missed += 1
            if self.missed > self.cfg.max_missed_cycles:
                what = "drive TPDOs" if not st.drives_fresh else "force sensor data"
                self.stop("missed_cycles", f"{self.missed} consecutive cycles without {what}", st.t)
        if st.drives_fresh and st.statusword != self._sw_passed:
            self._check_statusword(st)
            self._sw_passed = st.statusword

    def _check_nmt(self, st: RobotState) -> None:
        for n, nmt in zip(self.node_ids, st.nmt_state, strict=True):
            if nmt == 0:
                self.stop(
                    "reboot", f"node {n} rebooted: boot-up message (NMT state 0x00) during the trial", st.t
                )
            elif nmt is not None and nmt != NMT_OPERATIONAL:
                self.stop(
                    "nmt_state",
                    f"node {n} left NMT OPERATIONAL: its heartbeat reports {nmt_state_name(nmt)} (0x{nmt:02X})",
                    st.t,
                )

    def _check_statusword(self, st: RobotState) -> None:
        for n, sw in zip(self.node_ids, st.statusword, strict=True):
            # statusword travels on change: 0 means "not heard yet", not a state
            if not sw:
                continue
            state = decode_state(sw)
            if self.drives_enabled and state is not DriveState.OPERATION_ENABLED:
                self.stop(
                    "statusword",
                    f"node {n} left OPERATION ENABLED: {state.value} (statusword 0x{sw:04X})",
                    st.t,
                )
            if not self.drives_enabled and state in _NOT_IN_DRY_RUN:
                self.stop(
                    "statusword",
                    f"node {n} is {state.value} during a dry run (statusword 0x{sw:04X}); "
                    "a dry run never enables the drives",
                    st.t,
                )

    def _check_torque(self, st: RobotState) -> None:
        sent = self._sent
        sent.append(self.robot.torque_sent)  # what the last cycle's RPDOs asked for
        if not st.drives_fresh or len(sent) < self._lag:
            return
        tol = self.cfg.max_torque_error_nm
        (a1, a2), (s1, s2) = st.torque, sent[0]  # the two drives of RobotState
        if not (abs(a1 - s1) > tol or abs(a2 - s2) > tol):
            self.torque_off = 0
            return
        self.torque_off += 1
        if self.torque_off > self.cfg.max_torque_error_cycles:
            i = 0 if abs(a1 - s1) > tol else 1
            self.stop(
                "torque_ignored",
                f"node {self.node_ids[i]} does not follow its torque command: actual {st.torque[i]:.4f} N·m, sent "
                f"{sent[0][i]:.4f} N·m, for {self.torque_off} cycles (safety.max_torque_error_nm = {tol})",
                st.t,
            )

    def _request_readback(self, t: float) -> None:
        """This turn's drive: a read-back request, or (one still out) one more unanswered."""
        self._rb_countdown = self._rb_every
        d = self._rb_turn
        self._rb_turn = (d + 1) % len(self.node_ids)
        robot = self.robot
        window = self._rb_window[d]
        if window is None:
            self._rb_window[d] = [robot.permille_sent[d]]
            self._rb_out += 1
        else:  # unanswered since its last turn: ask again, the window kept (a late answer is judged on it)
            self._rb_unanswered[d] += 1
            if self._rb_unanswered[d] >= MAX_UNANSWERED_READBACKS:
                self._readback_lost(d, t)
        robot.sdo_answers[d] = None  # an answer heard before this request is not its answer
        robot.send_sdo(d, _READBACK_REQUEST)

    def _check_readback(self, t: float) -> None:
        """Each drive with a read-back out: the count sent since joins its window; an answer
        is judged on it (a value in it: the drive took its RPDOs)."""
        robot = self.robot
        answers, sent = robot.sdo_answers, robot.permille_sent
        for d, window in enumerate(self._rb_window):
            if window is None:
                continue
            window.append(sent[d])
            data = answers[d]
            if data is None:
                continue
            answers[d] = None
            try:
                value = upload_value(data, *TARGET_TORQUE)
            except ReadbackError as exc:  # refused: counts as unanswered at the drive's next turn
                self._rb_why[d] = str(exc)
                continue
            if value is None:  # not the answer to this request (another object or service)
                continue
            self._rb_window[d] = None
            self._rb_out -= 1
            self._rb_unanswered[d] = 0
            self.readbacks += 1
            if value not in window:
                self._readback_differs(d, value, window, t)

    def _readback_differs(self, d: int, value: int, window: list[int], t: float) -> None:
        sent = ", ".join(str(v) for v in dict.fromkeys(window))
        self.stop(
            "torque_ignored",
            f"node {self.node_ids[d]} does not take its torque commands: its target torque 0x6071 reads "
            f"{value} ‰ (SDO read-back), the commands sent meanwhile were {sent} ‰",
            t,
        )

    def _readback_lost(self, d: int, t: float) -> None:
        why = f" (last refusal: {self._rb_why[d]})" if self._rb_why[d] else ""
        self.stop(
            "torque_ignored",
            f"node {self.node_ids[d]} left {self._rb_unanswered[d]} read-backs of its target torque 0x6071 "
            f"(SDO, safety.torque_readback_cycles) in a row unanswered{why}: its commands cannot be checked",
            t,
        )

    def _check_sensor(self, st: RobotState) -> None:
        if st.sensor_fault:  # a critical status bit or a saturated gauge: the wrench is not valid
            self.stop("sensor_fault", f"force sensor fault: {st.sensor_fault}", st.t)
        w = st.wrench
        if w is None:
            return
        # Sensor noise makes two real samples differ in some gauge: the same one over and over
        # is a board (or a bus) replaying a stale frame.
        sample = (w.fx, w.fy, w.fz, w.tx, w.ty, w.tz, w.status)  # not w.sample: the host's counter
        if sample == self._last_wrench:
            self.frozen += 1
            limit = self.cfg.max_frozen_samples
            if limit and self.frozen >= limit:
                self.stop(
                    "sensor_frozen", f"the force sensor sent the same sample {self.frozen + 1} times", st.t
                )
        else:
            self.frozen = 0
        self._last_wrench = sample

    def _check_motion(self, st: RobotState) -> None:
        cfg = self.cfg
        if st.force_normal > cfg.max_normal_force_n:
            self.stop(
                "force_normal",
                f"normal force {st.force_normal:.1f} N above safety.max_normal_force_n = {cfg.max_normal_force_n} N",
                st.t,
            )
        if abs(st.force_tangential) > cfg.max_tangential_force_n:
            self.stop(
                "force_tangential",
                f"tangential force {st.force_tangential:.1f} N beyond safety.max_tangential_force_n = "
                f"{cfg.max_tangential_force_n} N",
                st.t,
            )
        lo, hi = cfg.workspace_normal_m
        if not lo <= st.x_normal <= hi:
            self.stop(
                "workspace", f"x⊥ = {st.x_normal:.4f} m outside safety.workspace_normal_m [{lo}, {hi}]", st.t
            )
        lo, hi = cfg.workspace_tangential_m
        if not lo <= st.x_tangential <= hi:
            self.stop(
                "workspace",
                f"x∥ = {st.x_tangential:.4f} m outside safety.workspace_tangential_m [{lo}, {hi}]",
                st.t,
            )
        vmax = cfg.max_speed_m_per_s
        if abs(st.v_normal) > vmax or abs(st.v_tangential) > vmax:
            self.stop(
                "speed",
                f"speed ({st.v_normal:.3f}, {st.v_tangential:.3f}) m/s above safety.max_speed_m_per_s = {vmax}",
                st.t,
            )

    def check_estimator(self, dekf: Any, t: float) -> None:
        """The DEKF's own divergence test (:attr:`DualEKF.healthy`: NaN, covariance blow-up,
        state or parameters beyond its ``DivergenceLimits``, lost positive definiteness:
        ``estimator``), then θ̂ against its physical range (:meth:`DualEKF.divergence`:
        ``estimator_range``, a warning by default)."""
        if not dekf.healthy:
            self.stop("estimator", f"estimator diverged: {dekf.fault_reason}", t)
            return
        d = dekf.divergence()  # the filter runs, but is θ̂ an object's? (estimator_range)
        if d is not None and d.kind == "physical":
            self.stop("estimator_range", f"estimate outside its physical range: {d.reason}", t)

    def check_timing(self, lateness: float, period: float, t: float) -> None:
        """A cycle that woke more than a period late is an overrun; a run of them (the loop
        stalled, the commands stale) stops the trial. Single late cycles on a busy machine do not."""
        if lateness <= period:
            self.overruns = 0
            return
        self.overruns += 1
        if self.overruns > self.cfg.max_overrun_cycles:
            self.stop(
                "overrun",
                f"{self.overruns} consecutive cycles woke more than a period late, above "
                f"safety.max_overrun_cycles = {self.cfg.max_overrun_cycles}",
                t,
            )


def bus_failed(exc: Exception) -> SafetyStop:
    """A send or receive that raised (bus-off, ENOBUFS): always a stop, never a traceback."""
    return SafetyStop("bus_off", f"CAN bus failed: {type(exc).__name__}: {exc}")
