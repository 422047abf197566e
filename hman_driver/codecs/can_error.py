"""SocketCAN error frames (Linux ``include/uapi/linux/can/error.h``): what python-can delivers as
``Message(is_error_frame=True)``, the error class in the id's low bits, the controller's state in
``data[1]``. Only the bits the supervisor acts on are named here."""

from __future__ import annotations

import can

# error class (the error frame's can_id & CAN_ERR_MASK)
CAN_ERR_CRTL = 0x004  # controller problems, details in data[1]
CAN_ERR_BUSOFF = 0x040  # bus off
CAN_ERR_RESTARTED = 0x100  # the controller restarted
# data[1], with CAN_ERR_CRTL
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_DLC = 8  # every error frame carries 8 data bytes


def error_frame(cls: int, ctrl: int = 0) -> can.Message:
    """An error frame of class ``cls`` with controller status ``ctrl`` (for the emulator)."""
    data = bytearray(CAN_ERR_DLC)
    data[1] = ctrl
    return can.Message(arbitration_id=cls, data=data, is_error_frame=True, is_extended_id=False)


def classify(can_id: int, data: bytes) -> str:
    """'bus-off', 'error-passive', 'error-warning' or 'error' for one error frame."""
    if can_id & CAN_ERR_BUSOFF:
        return "bus-off"
    ctrl = data[1] if can_id & CAN_ERR_CRTL and len(data) > 1 else 0
    if ctrl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
        return "error-passive"
    if ctrl & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING):
        return "error-warning"
    return "error"
