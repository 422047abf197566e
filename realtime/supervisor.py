"""Safety supervisor: checks every cycle's state and says when the trial must stop.

A stop is never silent: the reason names what was exceeded or lost. The loop then zeroes the
torque and disables the drives (:meth:`hman_driver.robot.HMan.shutdown`)."""

from __future__ import annotations

from hman_driver.cia402 import DriveState, decode_state
from hman_driver.config.schema import SafetyConfig
from hman_driver.heartbeat import NMT_OPERATIONAL, nmt_state_name
from hman_driver.robot import RobotState

#: drive states that stop a dry run (its drives are never enabled)
_NOT_IN_DRY_RUN = (DriveState.OPERATION_ENABLED, DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE)


class SafetyStop(RuntimeError):
    """The supervisor stopped the trial; ``str()`` says why."""


class Supervisor:
    __slots__ = ("cfg", "drives_enabled", "missed", "node_ids")

    def __init__(self, cfg: SafetyConfig, node_ids: list[int], drives_enabled: bool = True) -> None:
        """``drives_enabled`` False (a dry run): a drive found OPERATION ENABLED or in FAULT stops
        the trial instead of one that left OPERATION ENABLED."""
        self.cfg = cfg
        self.node_ids = node_ids
        self.drives_enabled = drives_enabled
        self.missed = 0

    def check(self, st: RobotState, lost: list[int]) -> None:
        """Raise :class:`SafetyStop` if the state is unsafe."""
        cfg = self.cfg
        if lost:
            raise SafetyStop(f"heartbeat lost from node(s) {', '.join(map(str, lost))}")
        for n, nmt in zip(self.node_ids, st.nmt_state, strict=True):
            if nmt is not None and nmt != NMT_OPERATIONAL:
                raise SafetyStop(
                    f"node {n} left NMT OPERATIONAL: its heartbeat reports {nmt_state_name(nmt)} (0x{nmt:02X})"
                )
        if st.sensor_fault:  # a critical status bit or a saturated gauge: the wrench is not valid
            raise SafetyStop(f"force sensor fault: {st.sensor_fault}")
        if st.drives_fresh and st.force_fresh:
            self.missed = 0
        else:
            self.missed += 1
            if self.missed > cfg.max_missed_cycles:
                what = "drive TPDOs" if not st.drives_fresh else "force sensor data"
                raise SafetyStop(f"{self.missed} consecutive cycles without {what}")
        if st.drives_fresh:
            for n, sw in zip(self.node_ids, st.statusword, strict=True):
                # statusword travels on change: 0 means "not heard yet", not a state
                if not sw:
                    continue
                state = decode_state(sw)
                if self.drives_enabled and state is not DriveState.OPERATION_ENABLED:
                    raise SafetyStop(
                        f"node {n} left OPERATION ENABLED: {state.value} (statusword 0x{sw:04X})"
                    )
                if not self.drives_enabled and state in _NOT_IN_DRY_RUN:
                    raise SafetyStop(
                        f"node {n} is {state.value} during a dry run (statusword 0x{sw:04X}); "
                        "a dry run never enables the drives"
                    )
        if st.force_normal > cfg.max_normal_force_n:
            raise SafetyStop(
                f"normal force {st.force_normal:.1f} N above safety.max_normal_force_n = {cfg.max_normal_force_n} N"
            )
        lo, hi = cfg.workspace_normal_m
        if not lo <= st.x_normal <= hi:
            raise SafetyStop(f"x⊥ = {st.x_normal:.4f} m outside safety.workspace_normal_m [{lo}, {hi}]")
        lo, hi = cfg.workspace_tangential_m
        if not lo <= st.x_tangential <= hi:
            raise SafetyStop(
                f"x∥ = {st.x_tangential:.4f} m outside safety.workspace_tangential_m [{lo}, {hi}]"
            )
        vmax = cfg.max_speed_m_per_s
        if abs(st.v_normal) > vmax or abs(st.v_tangential) > vmax:
            raise SafetyStop(
                f"speed ({st.v_normal:.3f}, {st.v_tangential:.3f}) m/s above safety.max_speed_m_per_s = {vmax}"
            )
