"""The CiA 402 power state machine in plain code: statusword masks, controlword commands and the
transition table. The master (:mod:`hman_driver.drive`) and the emulated drive
(:mod:`sim_backend.nodes.drive`) both use this module, so the two cannot disagree.

Modelled on canopen's ``BaseNode402`` tables (CiA 402-2, section 6.2), kept independent of any bus.
"""

from __future__ import annotations

import enum
import functools
import operator


class DriveState(enum.Enum):
    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"


# (mask, value) on the statusword, bits 0-3, 5 and 6 (CiA 402 table 30).
STATUSWORD_MASKS: dict[DriveState, tuple[int, int]] = {
    DriveState.NOT_READY_TO_SWITCH_ON: (0x4F, 0x00),
    DriveState.SWITCH_ON_DISABLED: (0x4F, 0x40),
    DriveState.READY_TO_SWITCH_ON: (0x6F, 0x21),
    DriveState.SWITCHED_ON: (0x6F, 0x23),
    DriveState.OPERATION_ENABLED: (0x6F, 0x27),
    DriveState.QUICK_STOP_ACTIVE: (0x6F, 0x07),
    DriveState.FAULT_REACTION_ACTIVE: (0x4F, 0x0F),
    DriveState.FAULT: (0x4F, 0x08),
}

# Statusword bits beyond the state.
SW_VOLTAGE_ENABLED = 1 << 4
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11


class Command(enum.IntEnum):
    """Controlword values (bits 0-3 and 7) for the device-control commands."""

    SHUTDOWN = 0x06
    SWITCH_ON = 0x07
    DISABLE_VOLTAGE = 0x00
    QUICK_STOP = 0x02
    DISABLE_OPERATION = 0x07
    ENABLE_OPERATION = 0x0F
    FAULT_RESET = 0x80


def _decode_state_bits(statusword: int) -> DriveState:
    for state, (mask, value) in STATUSWORD_MASKS.items():
        if statusword & mask == value:
            return state
    # Reached only by words no conforming drive emits (e.g. 0x0001: ready to switch on without
    # the quick-stop bit); the masks are disjoint, so at most one state matches any word.
    return DriveState.NOT_READY_TO_SWITCH_ON


_STATE_BITS = functools.reduce(operator.or_, (mask for mask, _ in STATUSWORD_MASKS.values()))  # 0x6F
#: The state of every combination of those bits, from the masks (one look-up per statusword:
#: the supervisor decodes both drives' statuswords every cycle).
_STATE_BY_BITS: tuple[DriveState, ...] = tuple(_decode_state_bits(w) for w in range(_STATE_BITS + 1))


def decode_state(statusword: int) -> DriveState:
    """The 402 state a statusword reports."""
    return _STATE_BY_BITS[statusword & _STATE_BITS]


def statusword_for(state: DriveState, voltage: bool = True, remote: bool = True) -> int:
    """The statusword a conforming drive reports in ``state`` (used by the emulator).

    The state bits are the mask values above (bit 5 "quick stop" is already 1 where the state
    requires it); bit 4 reports the power stage voltage, bit 9 remote control via the bus.
    """
    word = STATUSWORD_MASKS[state][1]
    if voltage and state in _POWERED:
        word |= SW_VOLTAGE_ENABLED
    if remote:
        word |= SW_REMOTE
    return word


_POWERED = {
    DriveState.READY_TO_SWITCH_ON,
    DriveState.SWITCHED_ON,
    DriveState.OPERATION_ENABLED,
    DriveState.QUICK_STOP_ACTIVE,
    DriveState.FAULT_REACTION_ACTIVE,
}


def _cw_matches(controlword: int, mask: int, value: int) -> bool:
    return controlword & mask == value


def next_state(state: DriveState, controlword: int) -> DriveState:
    """The state after a drive in ``state`` receives ``controlword`` (device control, table 28).

    Only the transitions the controlword triggers; the drive's own transitions (0, 1: power-up,
    13, 14: fault reaction) are :func:`power_up` and :func:`fault_reaction_done`.
    """
    cw = controlword & 0x8F
    S = DriveState
    if state is S.FAULT:
        # Transition 15 happens on the rising edge of bit 7; the caller tracks the edge.
        return S.SWITCH_ON_DISABLED if cw & 0x80 else S.FAULT
    if state in (S.NOT_READY_TO_SWITCH_ON, S.FAULT_REACTION_ACTIVE):
        return state
    # Every command but fault reset has bit 7 = 0 (CiA 402 command coding): while the master holds
    # bit 7 high, e.g. 0x80 just after a fault reset, a healthy drive must not read it as
    # "disable voltage" and drop the power stage.
    disable_voltage = _cw_matches(cw, 0x82, 0x00)  # 0xxx xx0x
    quick_stop = _cw_matches(cw, 0x86, 0x02)  # 0xxx x01x
    shutdown = _cw_matches(cw, 0x87, 0x06)  # 0xxx x110
    switch_on = _cw_matches(cw, 0x8F, 0x07)  # 0xxx 0111
    enable = _cw_matches(cw, 0x8F, 0x0F)  # 0xxx 1111
    if state is S.SWITCH_ON_DISABLED:
        return S.READY_TO_SWITCH_ON if shutdown else state  # 2
    if state is S.READY_TO_SWITCH_ON:
        if disable_voltage or quick_stop:
            return S.SWITCH_ON_DISABLED  # 7
        if enable:
            return S.OPERATION_ENABLED  # 3 + 4 (drives may take both at once)
        if switch_on:
            return S.SWITCHED_ON  # 3
        return state
    if state is S.SWITCHED_ON:
        if disable_voltage or quick_stop:
            return S.SWITCH_ON_DISABLED  # 10
        if shutdown:
            return S.READY_TO_SWITCH_ON  # 6
        if enable:
            return S.OPERATION_ENABLED  # 4
        return state
    if state is S.OPERATION_ENABLED:
        if disable_voltage:
            return S.SWITCH_ON_DISABLED  # 9
        if quick_stop:
            return S.QUICK_STOP_ACTIVE  # 11
        if shutdown:
            return S.READY_TO_SWITCH_ON  # 8
        if switch_on:
            return S.SWITCHED_ON  # 5
        return state
    if state is S.QUICK_STOP_ACTIVE:
        if disable_voltage:
            return S.SWITCH_ON_DISABLED  # 12
        if enable:
            return S.OPERATION_ENABLED  # 16 (quick-stop option code 5..8)
        return state
    return state


def power_up() -> DriveState:
    """Transitions 0 + 1: after its self-test a drive waits in SWITCH ON DISABLED."""
    return DriveState.SWITCH_ON_DISABLED


def fault_reaction_done() -> DriveState:
    """Transition 14."""
    return DriveState.FAULT


# The controlword sequence that walks a drive from each state to OPERATION ENABLED.
PATH_TO_ENABLED: dict[DriveState, int] = {
    DriveState.FAULT: Command.FAULT_RESET,
    DriveState.SWITCH_ON_DISABLED: Command.SHUTDOWN,
    DriveState.READY_TO_SWITCH_ON: Command.SWITCH_ON,
    DriveState.SWITCHED_ON: Command.ENABLE_OPERATION,
    DriveState.QUICK_STOP_ACTIVE: Command.DISABLE_VOLTAGE,
}

# Abort connection option code (0x6007): what the drive does on a communication error such as
# the master's heartbeat timing out (0 none, 1 fault signal, 2 disable voltage, 3 quick stop).
ABORT_CONNECTION_CODES = {"fault": 1, "disable_voltage": 2, "quick_stop": 3}

# Modes of operation (0x6060).
MODE_CYCLIC_SYNC_POSITION = 8
MODE_CYCLIC_SYNC_VELOCITY = 9
MODE_CYCLIC_SYNC_TORQUE = 10
