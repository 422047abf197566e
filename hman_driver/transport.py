"""The transport: the only place in the stack that builds a ``can.Bus``.

Works with python-can's ``socketcan`` (``can0`` on the robot, ``vcan0`` in integration tests) and
``virtual`` (in-process tests) interfaces, and any other python-can backend by name. Kernel
filters (socketcan) or python-can's software filters (other backends) admit exactly the CAN ids
the stack uses, so foreign traffic never reaches Python on the robot.
"""

from __future__ import annotations

import errno
import shlex
from collections.abc import Iterable
from typing import Any

import can

from .canids import master_receive_table
from .config.schema import CanConfig, HManConfig

CAN_SFF_MASK = 0x7FF
# Linux <linux/can.h>: bit 30 of can_id marks a remote (RTR) frame. Putting it in the mask (with
# can_id's bit clear) makes the kernel drop RTR frames of our ids too: the stack never asks for
# or answers remote frames (CiA 301 discourages them), so one is foreign traffic.
CAN_RTR_FLAG = 0x40000000

# Interfaces where python-can accepts a bitrate argument at open. SocketCAN's bitrate is set
# with `ip link set can0 type can bitrate 1000000`, outside the process.
_BITRATE_INTERFACES = {
    "pcan",
    "kvaser",
    "ixxat",
    "vector",
    "nican",
    "slcan",
    "canalystii",
    "gs_usb",
}


def exact_filters(ids: Iterable[int]) -> list[dict[str, Any]]:
    """python-can filter list that passes exactly ``ids`` (11-bit, data frames).

    ``extended: False`` makes python-can add CAN_EFF_FLAG to the mask (29-bit frames with the
    same low bits are dropped); CAN_RTR_FLAG in the mask drops remote frames of those ids."""
    return [
        {"can_id": i, "can_mask": CAN_SFF_MASK | CAN_RTR_FLAG, "extended": False} for i in sorted(set(ids))
    ]


def open_bus(
    can_cfg: CanConfig,
    receive_ids: Iterable[int] | None = None,
    *,
    channel: str | None = None,
    interface: str | None = None,
) -> can.BusABC:
    """Open the bus described by ``can_cfg`` (``interface``/``channel`` override it).

    ``receive_ids``: the ids this process wants to receive; None receives everything (the
    emulator, which has to see the master's traffic and answer SDOs for any index).
    """
    interface = interface or can_cfg.interface
    kwargs: dict[str, Any] = {
        "interface": interface,
        "channel": channel or can_cfg.channel,
        "receive_own_messages": can_cfg.receive_own_messages,
    }
    if interface in _BITRATE_INTERFACES:
        kwargs["bitrate"] = can_cfg.bitrate_bit_per_s
    if receive_ids is not None:
        kwargs["can_filters"] = exact_filters(receive_ids)
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        hint = (
            socketcan_hint(kwargs["channel"], can_cfg.bitrate_bit_per_s, exc)
            if interface == "socketcan"
            else ""
        )
        raise ConnectionError(
            f"cannot open CAN interface {interface!r} channel {kwargs['channel']!r}: {exc}{hint}"
        ) from exc


def _errno(exc: BaseException) -> int | None:
    """The OS error number behind ``exc`` (python-can wraps some OSErrors in CanError)."""
    seen: BaseException | None = exc
    while seen is not None:
        code = getattr(seen, "errno", None) or getattr(seen, "error_code", None)
        if isinstance(code, int):
            return code
        seen = seen.__cause__ or seen.__context__
    return None


def socketcan_hint(channel: str, bitrate: int, exc: BaseException) -> str:
    """What to do about a SocketCAN channel that would not open: no CAN in the kernel at all
    (EAFNOSUPPORT), or the device missing or down; the ``ip link`` line for a vcan or a real CAN
    device, with the channel name quoted for the shell."""
    code = _errno(exc)
    if code == errno.EAFNOSUPPORT:
        return (
            "; this kernel has no SocketCAN (errno 97, EAFNOSUPPORT), so no CAN device can be opened: "
            "load it with `modprobe can_raw` (as root), or use the built-in emulator (hman run or check without --interface)"
        )
    q = shlex.quote(channel)
    if channel.startswith("vcan"):
        up = f"modprobe vcan && ip link add dev {q} type vcan && ip link set up {q}"
    else:
        up = f"ip link set {q} up type can bitrate {bitrate}"
    what = "does not exist" if code == errno.ENODEV else "may be missing or down"
    return f"; the device {q} {what}; bring it up with: {up}"


def master_receive_ids(cfg: HManConfig) -> list[int]:
    """Every id the master (driver side) listens to: the keys of
    :func:`hman_driver.canids.master_receive_table`, which the robot's dispatch table uses too."""
    return sorted(master_receive_table(cfg))
