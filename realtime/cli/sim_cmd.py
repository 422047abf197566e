"""``hman sim``: run the emulator as its own process on a real bus until stopped."""

from __future__ import annotations

import argparse
import signal
import socket
import struct
import threading
from typing import Any

from .common import add_config_args, check_object, load, non_negative_int

# struct can_frame of <linux/can.h>, as python-can's socketcan backend packs it.
_CAN_FRAME_HEADER = struct.Struct("=IBB1xB")
_CAN_EFF_FLAG = 0x80000000


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sim",
        help="run the emulated HMan (drives + force sensor) on a CAN bus until stopped",
        description="Answer on the bus exactly as the HMan's drives and force sensor would, e.g. "
        "`hman sim --interface socketcan --channel vcan0 --object sponge`. Stops on Ctrl-C or SIGTERM.",
    )
    add_config_args(p)
    p.add_argument("--interface", default="socketcan", help="python-can interface (default socketcan)")
    p.add_argument("--channel", default="vcan0", help="CAN channel (default vcan0)")
    p.add_argument("--object", metavar="NAME", help="object of config/objects.yaml (default: free space)")
    p.add_argument("--seed", type=non_negative_int)
    p.add_argument("--trial", type=non_negative_int, default=0)
    p.add_argument("--bilateral", action="store_true", help="force law also pulls (the paper's simulation)")
    from .run_cmd import add_fault_args

    add_fault_args(p)  # here @T counts from the first SYNC with both drives OPERATION ENABLED
    p.set_defaults(func=run)


def direct_send(bus: Any) -> None:
    """On a socketcan bus, write classic data frames straight to its socket.

    The emulator sends ~6 frames a lockstep cycle, and python-can's ``SocketcanBus.send``
    spends most of its time in Python around the one ``send`` system call (two log calls and
    a logger lookup, a ``select`` for writability, a frame builder generic over CAN FD): a
    third of the emulator's work under the vcan tests' TCG VM. This writes the same bytes
    (python-can's ``build_can_frame`` for a classic frame) with the same errors; CAN FD,
    remote and error frames still go through python-can. Other interfaces are left alone.
    """
    import can
    from can.interfaces.socketcan import SocketcanBus

    if not isinstance(bus, SocketcanBus) or bus.channel == "":
        return  # (channel "": bound to every interface; python-can addresses each frame)
    sock = bus.socket
    generic = bus.send
    pack = _CAN_FRAME_HEADER.pack

    def send(msg: can.Message, timeout: float | None = None) -> None:
        data = msg.data
        if msg.is_fd or msg.is_remote_frame or msg.is_error_frame or len(data) > 8:
            generic(msg, timeout)
            return
        can_id = msg.arbitration_id | _CAN_EFF_FLAG if msg.is_extended_id else msg.arbitration_id
        frame = pack(can_id, len(data), 0, msg.dlc) + bytes(data).ljust(8, b"\0")
        try:
            # Non-blocking, as python-can's (a select, then send): a full queue is an error.
            sock.send(frame, socket.MSG_DONTWAIT)
        except BlockingIOError:
            if not timeout:
                raise can.CanOperationError("Transmit buffer full") from None
            generic(msg, timeout)  # python-can waits up to `timeout` for room
        except OSError as error:
            raise can.CanOperationError(f"Failed to transmit: {error.strerror}", error.errno) from error

    bus.send = send


def run(args: argparse.Namespace) -> int:
    from .run_cmd import refuse_preflight_faults

    refuse_preflight_faults(args)  # before the bus is opened
    from hman_driver.transport import open_bus
    from sim_backend import Emulator

    cfg = load(args)
    check_object(args.object)
    bus = open_bus(cfg.can, None, interface=args.interface, channel=args.channel)
    direct_send(bus)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    emu = Emulator(
        bus,
        cfg,
        args.object,
        seed=args.seed,
        trial=args.trial,
        config_path=args.config,
        bilateral=args.bilateral,
    )
    if args.fault:
        from sim_backend.faults import install

        install(emu, args.fault, seed=args.seed or 0, auto_arm=True)
    try:
        emu.start()
        print(
            f"hman sim: emulating drives {[n.node_id for n in cfg.drives.nodes]} and the force sensor at "
            f"base 0x{cfg.force_sensor.base_id:02X} (ids 0x{cfg.force_sensor.base_id << 4:03X}-0x{(cfg.force_sensor.base_id << 4) + 15:03X}) on {args.interface} {args.channel}, object {args.object or 'none'}",
            flush=True,
        )
        reported = 0
        while not stop.wait(0.1):  # a drive that lost the master's heartbeat says so at once
            lost = sum(d.consumer_timeouts for d in emu.drives)
            if lost > reported:
                reported = lost
                states = ", ".join(f"node {d.node_id} {d.state.value}" for d in emu.drives)
                print(f"hman sim: master heartbeat lost; drives now {states}", flush=True)
    finally:
        emu.stop()
        bus.shutdown()
        s = emu.stats
        print(
            f"hman sim: stopped after {s.syncs} SYNCs ({emu.sim_time:.3f} s simulated); frames rx {s.frames_rx} "
            f"tx {s.frames_tx}, unknown ids {s.unknown_id}, bad lengths {s.bad_length}, handler errors {s.errors}",
            flush=True,
        )
        lost = {d.node_id: d.consumer_timeouts for d in emu.drives if d.consumer_timeouts}
        if lost:  # the master's heartbeat stopped: each drive performed its 0x6007 option
            states = ", ".join(f"node {d.node_id} {d.state.value}" for d in emu.drives)
            print(
                f"hman sim: master heartbeat lost, timeouts per node {lost}; drives now {states}", flush=True
            )
    return 0
