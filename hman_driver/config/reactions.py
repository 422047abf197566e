"""The supervisor's conditions and the reactions each may be given: the one table the config
check (``safety.reactions``), the supervisor (``realtime/supervisor.py``), the fault matrix and
docs/faults.md use. It lives with the config because the loader must refuse a reaction a
condition cannot have before anything runs, and the driver package may not import the loop.

Reactions:

* ``quick_stop`` — the trial stops at once: zero torque, then CiA 402 quick stop and disable
  voltage (``HMan.shutdown``).
* ``retract`` — the trial stops acting and the finger moves back along −⊥ by
  ``safety.retract_clearance_m`` (speed- and force-limited, within ``safety.retract_timeout_s``),
  then the same as a quick stop. Only where the drives and the sensor still work: force and
  workspace limits, speed, the estimator, an action that cannot go on. Never for a lost heartbeat,
  missing frames, a drive fault, a sensor fault or a bus in trouble: a retract needs the drives
  to move and the sensor to limit the force.
* ``hold`` — (estimator only) go on with the measured state, the estimate frozen.
* ``warn`` — one event per condition in the record; the trial goes on.
"""

from __future__ import annotations

from dataclasses import dataclass

QUICK_STOP, RETRACT, HOLD, WARN = "quick_stop", "retract", "hold", "warn"
STOPPING = (QUICK_STOP, RETRACT)  # the reactions that end the trial


@dataclass(frozen=True)
class Condition:
    default: str
    allowed: tuple[str, ...]
    watches: str


_STOP_ONLY = (QUICK_STOP,)
_MAY_RETRACT = (QUICK_STOP, RETRACT)

#: condition → its default reaction, the reactions it may be given, what it watches
CONDITIONS: dict[str, Condition] = {
    "heartbeat_lost": Condition(QUICK_STOP, _STOP_ONLY, "a drive's heartbeat overdue (drives.heartbeat_timeout_s)"),
    "nmt_state": Condition(QUICK_STOP, _STOP_ONLY, "a drive's heartbeat reports a state other than OPERATIONAL"),
    "reboot": Condition(QUICK_STOP, _STOP_ONLY, "a drive sent a boot-up (it rebooted)"),
    "missed_cycles": Condition(QUICK_STOP, _STOP_ONLY, "cycles without drive TPDOs or a force sample"),
    "statusword": Condition(QUICK_STOP, _STOP_ONLY, "a drive left OPERATION ENABLED"),
    "emcy": Condition(QUICK_STOP, _STOP_ONLY, "an EMCY frame (error code, register, node)"),
    "sensor_fault": Condition(QUICK_STOP, _STOP_ONLY, "a critical force-sensor status bit or a saturated gauge"),
    "sensor_frozen": Condition(QUICK_STOP, _STOP_ONLY, "the force sensor repeats the very same sample"),
    "force_normal": Condition(QUICK_STOP, _MAY_RETRACT, "f⊥ above safety.max_normal_force_n"),
    "force_tangential": Condition(QUICK_STOP, _MAY_RETRACT, "|f∥| above safety.max_tangential_force_n"),
    "workspace": Condition(QUICK_STOP, _MAY_RETRACT, "position outside safety.workspace_*"),
    "speed": Condition(QUICK_STOP, _MAY_RETRACT, "velocity above safety.max_speed_m_per_s"),
    "estimator": Condition(
        QUICK_STOP, (QUICK_STOP, RETRACT, HOLD, WARN), "the DEKF diverged (safety.estimator_reaction)"
    ),
    # A warning by default: a sweep of normal trials (20 objects × 3 seeds) still left the range
    # on 6 of 60 (μ̂ 5.06 at soft silicone's break-away, κ̂ < 0 right after the θ re-open), so a
    # stop would end good trials; the recording says when it happened
    "estimator_range": Condition(
        WARN, (WARN, QUICK_STOP, RETRACT), "θ̂ outside its physical range (κ̂ < min_kappa, μ̂ outside mu_range)"
    ),
    "overrun": Condition(QUICK_STOP, _STOP_ONLY, "more consecutive late cycles than safety.max_overrun_cycles"),
    "torque_ignored": Condition(
        QUICK_STOP,
        _STOP_ONLY,
        "a drive does not take its torque commands: its target torque 0x6071 read back by SDO is none "
        "of the counts sent (safety.torque_readback_cycles), or its torque actual 0x6077 stays away "
        "from the torque sent (safety.max_torque_error_*)",
    ),
    "bad_frames": Condition(WARN, (WARN, QUICK_STOP), "frames on our ids with a wrong length"),
    "can_error": Condition(
        QUICK_STOP, _STOP_ONLY, "CAN error frames beyond safety.max_error_frames, or error-passive"
    ),
    "bus_off": Condition(QUICK_STOP, _STOP_ONLY, "the controller went bus-off or a send failed"),
    "action": Condition(
        QUICK_STOP, _MAY_RETRACT, "an action could not go on (ActionError, e.g. no surface where it was)"
    ),
}


def reaction_problem(condition: str, reaction: str) -> str:
    """What is wrong with giving ``condition`` the reaction ``reaction`` ("" if nothing)."""
    c = CONDITIONS.get(condition)
    if c is None:
        return f"a supervisor condition ({', '.join(CONDITIONS)})"
    if reaction in c.allowed:
        return ""
    why = ""
    if reaction == RETRACT:
        why = " (a retract needs working drives and force sensor: it is not possible after this condition)"
    return f"one of {', '.join(c.allowed)}{why}"
