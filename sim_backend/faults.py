"""Fault injection into the emulated HMan: a declarative registry of fault kinds, parsed from
``--fault KIND[:ARGS][@T]`` (``ARGS`` = ``key=value,...``; ``@T`` = seconds after the trial starts).

The emulator runs in lockstep with the master's SYNC, so faults are timed in sim time: the
injector counts SYNCs from :meth:`FaultInjector.arm` (the CLI arms it just before ``Trial.run``;
``hman sim``, which cannot see the trial, arms itself at the first SYNC with both drives
OPERATION ENABLED). A fault acts from its SYNC on, until the end of the run or its ``cycles``.

It sits on the emulator's side of the bus: frames the emulator sends pass :meth:`outgoing`
(drop, delay, freeze), frames it receives pass :meth:`incoming` (ignored torque, the master's
heartbeat stopping); the rest call the emulated nodes' own fault hooks
(:meth:`EmulatedDrive.inject_fault`, ``leave_operational``, ``reset``, :meth:`EmulatedNetFt.raise_status`).
"""

from __future__ import annotations

import collections
import dataclasses
import errno
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import can

from hman_driver.cia402 import DriveState
from hman_driver.codecs.can_error import CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_CRTL_RX_PASSIVE, error_frame
from hman_driver.codecs.netft import GAUGE_LIMIT, OP_GAUGES_B, OP_READ_GAUGES, can_id

from .nodes.pdo import value_key


class FaultSpecError(ValueError):
    """A ``--fault`` that cannot be parsed; ``str()`` is one line naming the kind or argument."""


@dataclass(frozen=True)
class Arg:
    name: str
    kind: Callable[[str], Any]
    default: Any
    help: str


@dataclass(frozen=True)
class FaultKind:
    name: str
    help: str
    args: tuple[Arg, ...] = ()
    #: what the supervisor is expected to say (the condition name), for the fault matrix
    condition: str = ""
    #: a fault found before any trial (``hman check`` plays it from its first frame); not in the
    #: fault matrix, refused by ``hman run`` and ``hman sim``
    preflight_only: bool = False
    #: further conditions that may catch it first, whichever the timing gives
    also: tuple[str, ...] = ()

    def caught_by(self, condition: str) -> bool:
        """Whether ``condition`` is one the supervisor may rightly name for this fault."""
        return condition == self.condition or condition in self.also


def _prob(text: str) -> float:
    p = float(text)
    if not 0.0 <= p <= 1.0:
        raise ValueError("a probability in [0, 1]")
    return p


def _count(text: str) -> int:
    n = int(text, 0)
    if n < 1:
        raise ValueError("a whole number >= 1")
    return n


def _factor(text: str) -> float:
    f = float(text)
    if not 0.0 <= f < 1.0:
        raise ValueError("a factor in [0, 1)")
    return f


def _code(text: str) -> int:
    c = int(text, 0)
    if not 0x1000 <= c <= 0xFFFF:
        raise ValueError("an EMCY error code 0x1000..0xFFFF")
    return c


def _u32(text: str) -> int:
    v = int(text, 0)
    if not 0 <= v <= 0xFFFFFFFF:
        raise ValueError("an UNSIGNED32 0..0xFFFFFFFF")
    return v


#: CiA 301 mapping entry (index << 16 | sub << 8 | bit length) of 0x6041:00 statusword, UNSIGNED16
STATUSWORD_ENTRY = 0x60410010


def keep_other_mapping(node: Any, where: tuple[int, int], entry: int) -> None:
    """The emulated ``node`` stores ``entry`` at mapping object ``where`` whatever is written there
    (a drive whose firmware does not take the mapping)."""
    original = node.set_data

    def set_data(index, subindex, data, check_writable=False):  # type: ignore[no-untyped-def]
        if (index, subindex) == where:
            data = entry.to_bytes(4, "little")
        return original(index, subindex, data, check_writable)

    node.set_data = set_data


def _bit(text: str) -> int:
    b = int(text, 0)
    if not 0 <= b <= 15:
        raise ValueError("a status bit 0..15")
    return b


NODE = Arg("node", _count, None, "drive node id (default: the first drive)")
P = Arg("p", _prob, 1.0, "probability per frame")
BURST = Arg("burst", _count, 10, "frames per burst once one is dropped")

#: every fault kind, by name: the one declaration the parser, the help text and the matrix use
KINDS: dict[str, FaultKind] = {
    k.name: k
    for k in (
        FaultKind("drop-tpdo", "drop the drives' TPDOs", (P, BURST), "missed_cycles"),
        FaultKind("drop-force", "drop the force sensor's replies", (P, BURST), "missed_cycles"),
        FaultKind(
            "delay-tpdo",
            "hold the drives' TPDOs back by CYCLES SYNCs",
            (Arg("cycles", _count, 10, "SYNCs of delay"),),
            "missed_cycles",
        ),
        FaultKind("freeze-sensor", "the sensor repeats its last sample", (), "sensor_frozen"),
        FaultKind("saturate-sensor", "every gauge at its limit", (), "sensor_fault"),
        FaultKind(
            "sensor-status",
            "raise a sensor status bit",
            (Arg("bit", _bit, 1, "status bit (1: DAC/ADC check too high, critical)"),),
            "sensor_fault",
        ),
        FaultKind("drive-heartbeat", "a drive stops its heartbeat", (NODE,), "heartbeat_lost"),
        # A node that is not there: the emulated drive neither answers nor hears anything. Preflight
        # only: a drive cut off mid-trial keeps its last torque in the emulator (its own heartbeat
        # watch is silenced too), where a real one would quick-stop (drive-heartbeat, master-hang).
        FaultKind(
            "node-missing", "a drive that is not there: no SDO reply, heartbeat or PDO", (NODE,),
            preflight_only=True,
        ),
        # Another device than the EDS describes; the defaults are the maxon EPOS4 Module 50/5's
        # [DeviceInfo] (tests/fixtures/eds/maxon_epos4_50-5.eds).
        FaultKind(
            "wrong-identity",
            "the drive reports another vendor/product in 0x1018 than its EDS",
            (NODE, Arg("vendor", _u32, 0x000000FB, "0x1018:01"), Arg("product", _u32, 0x61500000, "0x1018:02")),
            preflight_only=True,
        ),
        FaultKind(
            "wrong-mapping",
            "the drive keeps 0x6041:00/16 (statusword) as TPDO 1's second entry whatever is written",
            (NODE,),
            preflight_only=True,
        ),
        # its TPDOs stop at once (PRE-OPERATIONAL: no PDOs), max_missed_cycles later the loop stops;
        # the heartbeat saying PRE-OPERATIONAL comes at the drive's next period (up to 20 ms later)
        # and its heartbeat says PRE-OPERATIONAL (nmt_state), first when it is due within those cycles
        FaultKind(
            "leave-operational",
            "a drive leaves NMT OPERATIONAL",
            (NODE,),
            "missed_cycles",
            # out of OPERATIONAL it takes no RPDO: the 0x6071 read-back may see that first
            also=("nmt_state", "torque_ignored"),
        ),
        FaultKind(
            "drive-fault",
            "a drive faults with an EMCY",
            (NODE, Arg("code", _code, 0x2310, "error code")),
            "emcy",
        ),
        FaultKind("drive-reboot", "a drive reboots (boot-up, PRE-OPERATIONAL)", (NODE,), "reboot"),
        FaultKind(
            "garbage",
            "frames on the drives' TPDO ids with wrong lengths",
            (Arg("p", _prob, 1.0, "probability per SYNC"),),
            "bad_frames",
        ),
        FaultKind("error-frame", "CAN error frames (controller error-passive)", (P,), "can_error"),
        FaultKind("bus-off", "bus-off: an error frame and a send that fails with ENOBUFS", (), "bus_off"),
        FaultKind("ignore-torque", "a drive ignores its torque commands (RPDOs)", (NODE,), "torque_ignored"),
        FaultKind(
            "surface-gives-way",
            "the object's stiffness collapses",
            (Arg("factor", _factor, 0.01, "stiffness kept"),),
            "action",  # the surface search's probe-depth limit (it was probing when it gave way)
        ),
        # the drives' heartbeat consumer quick-stops them; their EMCY 0x8130 is what the master hears first
        FaultKind("master-hang", "the master's own heartbeat stops (process hang)", (), "emcy"),
    )
}
#: the kinds a trial can play (the fault matrix, the soak): all but the preflight's
TRIAL_KINDS: dict[str, FaultKind] = {k: v for k, v in KINDS.items() if not v.preflight_only}


@dataclass
class Fault:
    kind: FaultKind
    args: dict[str, Any]
    at_s: float = 0.0
    spec: str = ""
    active: bool = False
    cycle: int | None = None  # the SYNC (counted from arm) it became active at

    @property
    def name(self) -> str:
        return self.kind.name


def parse_fault(spec: str) -> Fault:
    """``KIND[:key=value,...][@T]`` → :class:`Fault` (:class:`FaultSpecError` naming what is wrong)."""
    text, at = spec, 0.0
    if "@" in text:
        text, _, t = text.rpartition("@")
        try:
            at = float(t)
        except ValueError:
            raise FaultSpecError(f"--fault {spec!r}: @{t}: expected seconds after the trial starts") from None
        if not (at >= 0.0 and at < float("inf")):
            raise FaultSpecError(f"--fault {spec!r}: @{t}: expected finite seconds >= 0")
    name, _, rest = text.partition(":")
    kind = KINDS.get(name)
    if kind is None:
        raise FaultSpecError(f"--fault {spec!r}: unknown kind {name!r}; known: {', '.join(KINDS)}")
    byname = {a.name: a for a in kind.args}
    args = {a.name: a.default for a in kind.args}
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        if not eq and len(kind.args) == 1:  # one argument: its name may be left out
            key, value = kind.args[0].name, item
        arg = byname.get(key)
        if arg is None:
            known = ", ".join(byname) or "none"
            raise FaultSpecError(f"--fault {spec!r}: {name} has no argument {key!r} (arguments: {known})")
        try:
            args[key] = arg.kind(value)
        except ValueError as exc:
            detail = str(exc) if str(exc).startswith(("a ", "an ")) else "a number"
            raise FaultSpecError(f"--fault {spec!r}: {name} {key}={value!r}: expected {detail}") from None
    return Fault(kind, args, at, spec)


def fault_arg(spec: str) -> Fault:
    """argparse ``type`` of ``--fault``."""
    import argparse

    try:
        return parse_fault(spec)
    except FaultSpecError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix(f"--fault {spec!r}: ")) from None


def fault_help() -> str:
    """One line per kind, for ``--help``."""
    lines = []
    for k in KINDS.values():
        args = ",".join(f"{a.name}=" for a in k.args)
        lines.append(f"{k.name}{':' + args if args else ''} ({k.help})")
    return "; ".join(lines)


@dataclass
class _Drop:
    ids: frozenset[int]
    p: float
    burst: int
    left: int = 0


@dataclass(frozen=True)
class AtStop:
    """The emulated robot at the moment the trial stopped (:meth:`FaultInjector.note_stop`)."""

    cycle: int  # SYNCs since armed
    torque_nm: tuple[float, ...]  # what each drive applies (zero unless OPERATION ENABLED)
    states: tuple[DriveState, ...]
    x_normal: float  # the plant's finger position (m) and contact force (N)
    f_normal: float


@dataclass
class FaultInjector:
    """Applies ``faults`` to ``emulator`` (installs itself as ``emulator.faults`` and on its bus)."""

    emulator: Any
    faults: Sequence[Fault]
    seed: int = 0
    armed_auto: bool = False  # arm at the first SYNC with both drives enabled (``hman sim``)
    cycles: int = -1  # SYNCs since armed (-1: not armed)
    log: list[tuple[int, str]] = field(default_factory=list)  # (cycle, what was injected)
    _drops: list[_Drop] = field(default_factory=list)
    _delayed: collections.deque = field(default_factory=collections.deque)  # (release cycle, msg)
    _delay: tuple[frozenset[int], int] | None = None
    _frozen: dict[int, bytes] | None = None
    _freeze_ids: frozenset[int] = frozenset()
    _ignore_rx: set[int] = field(default_factory=set)
    _garbage: list[tuple[float, list[int]]] = field(default_factory=list)
    _error_p: float = 0.0
    _send_fail: int = 0  # the master's next sends that fail (bus-off)
    safe_cycle: int | None = None  # the SYNC by which, after a fault, no drive was OPERATION ENABLED
    #: master-hang: (s on the emulator's clock, SYNC) of the last master heartbeat the drives
    #: heard, and of the first drive's heartbeat-consumer timeout after it
    last_master_hb: tuple[float, int] | None = None
    consumer_trip: tuple[float, int] | None = None
    _trips0: int | None = None
    at_stop: AtStop | None = None  # the emulated robot when the trial returned, before the shutdown
    heartbeat_sent: dict[int, int] = field(default_factory=dict)  # node → SYNC of its last heartbeat
    #: what :meth:`clear` calls (in reverse) to put the nodes back as they were before a fault
    _undo: list[Callable[[], None]] = field(default_factory=list)

    def __post_init__(self) -> None:
        emu = self.emulator
        self.rng = random.Random(self.seed)
        emu.faults = self
        bus = emu.bus
        self._had_send = "send" in vars(bus)  # another wrapper installed before this one
        self._send = bus.send  # the end's own send (bound method)
        bus.send = self._send_out  # the drives' canopen network and the sensor both send here
        self._sensor_ids = frozenset(can_id(emu.netft.base, op) for op in (OP_READ_GAUGES, OP_GAUGES_B))
        self._tpdo_ids = frozenset(i for d in emu.drives for i in d.tx_cob_ids)
        self._master_hb_id = 0x700 + emu.cfg.drives.master_node_id

    # ------------------------------------------------------------------ timing
    def arm(self) -> None:
        """The trial starts now: ``@T`` counts from the next SYNC."""
        self.cycles = 0

    def start_now(self) -> None:
        """Arm, and act at once on every fault due at 0 s, before any SYNC: ``hman check``'s
        preflight sends SYNCs only for the sensor's sample, and a missing node or a status bit
        must be there from its first SDO on."""
        self.arm()
        for f in self.faults:
            if not f.active and f.at_s <= 0.0:
                f.active, f.cycle = True, 0
                self._activate(f)
                self.log.append((0, f.spec or f.name))

    def on_sync(self) -> None:
        """Called by the emulator at each SYNC, before the plant steps and the nodes publish."""
        if self.cycles < 0:
            drives = self.emulator.drives
            if not (self.armed_auto and all(d.state is DriveState.OPERATION_ENABLED for d in drives)):
                return
            self.cycles = 0
        self.cycles += 1
        t = (self.cycles - 1) * self.emulator.period
        for f in self.faults:
            if not f.active and t >= f.at_s - 1e-12:
                f.active, f.cycle = True, self.cycles
                self._activate(f)
                self.log.append((self.cycles, f.spec or f.name))
        self._per_sync()

    def _per_sync(self) -> None:
        while self._delayed and self._delayed[0][0] <= self.cycles:
            self._send(self._delayed.popleft()[1])
        for p, ids in self._garbage:
            if self.rng.random() < p:
                cid = self.rng.choice(ids)
                self._send(can.Message(arbitration_id=cid, data=b"\xff\xff\xff", is_extended_id=False))
        if self._error_p and self.rng.random() < self._error_p:
            self._deliver_error(CAN_ERR_CRTL, CAN_ERR_CRTL_RX_PASSIVE)

    # ------------------------------------------------------------------ the kinds
    def _node(self, f: Fault) -> Any:
        n = f.args.get("node")
        return self.emulator.drives[0] if n is None else self.emulator._drive(n)

    def _activate(self, f: Fault) -> None:
        emu, a, name = self.emulator, f.args, f.name
        if name in ("drop-tpdo", "drop-force"):
            ids = self._tpdo_ids if name == "drop-tpdo" else self._sensor_ids
            self._drops.append(_Drop(ids, a["p"], a["burst"]))
        elif name == "delay-tpdo":
            self._delay = (self._tpdo_ids, a["cycles"])
        elif name == "freeze-sensor":
            self._frozen, self._freeze_ids = {}, self._sensor_ids
        elif name == "saturate-sensor":
            self._undo.append(_restorer(emu.netft, "gauges"))
            emu.netft.gauges = lambda fn, ft: [GAUGE_LIMIT] * 6
        elif name == "sensor-status":
            self._undo.append(_restorer(emu.netft, "status"))
            emu.netft.raise_status(a["bit"])
        elif name == "drive-heartbeat":
            node = self._node(f)
            ms = round(node.heartbeat_period_s * 1e3)
            self._undo.append(lambda: node._set_heartbeat_ms(ms))
            node._set_heartbeat_ms(0)
        elif name == "node-missing":
            self._node(f).silent = True
        elif name == "wrong-identity":
            d = self._node(f)
            d._v[value_key(0x1018, 1)], d._v[value_key(0x1018, 2)] = a["vendor"], a["product"]
        elif name == "wrong-mapping":
            keep_other_mapping(self._node(f).node, (0x1A00, 2), STATUSWORD_ENTRY)
        elif name == "leave-operational":
            self._node(f).leave_operational()
        elif name == "drive-fault":
            self._node(f).inject_fault(a["code"])
        elif name == "drive-reboot":
            self._node(f).reset(application=True)
        elif name == "garbage":
            self._garbage.append((a["p"], sorted(self._tpdo_ids)))
        elif name == "error-frame":
            self._error_p = a["p"]
        elif name == "bus-off":
            self._deliver_error(CAN_ERR_BUSOFF, 0)
            self._send_fail = 1  # the master's next send fails; then the controller is back
        elif name == "ignore-torque":
            self._ignore_rx |= set(self._node(f).rx_cob_ids)
        elif name == "surface-gives-way":
            s = emu.plant.surface
            if s is not None:
                self._undo.append(lambda: emu.plant.set_surface(s))
                emu.plant.set_surface(
                    dataclasses.replace(s, stiffness_n_per_m=s.stiffness_n_per_m * a["factor"])
                )
        elif name == "master-hang":
            self._ignore_rx.add(self._master_hb_id)
            self._trips0 = sum(d.consumer_timeouts for d in emu.drives)

    def clear(self) -> None:
        """The faults are over: each kind's effect on the emulator undone (drops, delays, the frozen,
        saturated or flagged sensor, a stopped heartbeat, ignored frames, a failing send, the
        surface) and the injector taken off the emulator's bus, so a next run (``hman bench soak``)
        meets a healthy emulator. What a fault did to a drive's own state (FAULT, a quick stop,
        PRE-OPERATIONAL, a reboot) stays: the master's bring-up clears it (fault reset, NMT start,
        enable), as on the robot. TPDOs still held back by a delay are dropped, as stale."""
        while self._undo:
            self._undo.pop()()
        self._drops.clear()
        self._delayed.clear()
        self._delay, self._frozen, self._freeze_ids = None, None, frozenset()
        self._ignore_rx.clear()
        self._garbage.clear()
        self._error_p, self._send_fail = 0.0, 0
        emu = self.emulator
        if emu.faults is self:
            emu.faults = None
        if vars(emu.bus).get("send") == self._send_out:
            if self._had_send:
                emu.bus.send = self._send
            else:
                del emu.bus.send  # the class's own send again

    def _deliver_error(self, cls: int, ctrl: int) -> None:
        self._send(error_frame(cls, ctrl))

    # ------------------------------------------------------------------ the frames
    def _send_out(self, msg: can.Message, timeout: float | None = None) -> None:
        cid = msg.arbitration_id
        if 0x701 <= cid <= 0x77F:  # a drive's heartbeat (CiA 301: 0x700 + node)
            self.heartbeat_sent[cid - 0x700] = self.cycles
        for d in self._drops:
            if cid in d.ids:
                if d.left > 0:
                    d.left -= 1
                    return
                if self.rng.random() < d.p:
                    d.left = d.burst - 1
                    return
        if self._delay is not None and cid in self._delay[0]:
            self._delayed.append((self.cycles + self._delay[1], msg))
            return
        if self._frozen is not None and cid in self._freeze_ids:
            data = self._frozen.setdefault(cid, bytes(msg.data))
            msg = can.Message(arbitration_id=cid, data=data, is_extended_id=False)
        self._send(msg)

    def incoming(self, msg: can.Message) -> bool:
        """False: the emulator does not hear this frame (a drive ignoring its RPDOs, a master heartbeat
        that no longer comes)."""
        self.note_safe()
        cid = msg.arbitration_id
        if cid in self._ignore_rx:
            return False
        if cid == self._master_hb_id:
            self.last_master_hb = (self.emulator.clock(), self.cycles)
        return True

    def note_safe(self) -> None:
        """Once a fault acted: remember the SYNC by which no drive applies torque any more (and,
        after master-hang, when a drive's heartbeat consumer tripped)."""
        drives = self.emulator.drives
        if (
            self._trips0 is not None
            and self.consumer_trip is None
            and sum(d.consumer_timeouts for d in drives) > self._trips0
        ):
            self.consumer_trip = (self.emulator.clock(), self.cycles)
        if self.safe_cycle is None and self.log and safe_now(self.emulator.drives):
            self.safe_cycle = self.cycles

    def note_stop(self) -> None:
        """The trial returned (its zero torque and the SYNC that applies it sent), the shutdown
        not begun: what each drive applies and is, and where the finger is, now."""
        emu = self.emulator
        self.at_stop = AtStop(
            cycle=self.cycles,
            torque_nm=tuple(d.torque_command_nm for d in emu.drives),
            states=tuple(d.state for d in emu.drives),
            x_normal=emu.plant.x_normal,
            f_normal=emu.plant.f_normal,
        )

    def master_send(self) -> None:
        """Called for each frame the master sends on the inline bus: a bus-off fails it."""
        if self._send_fail > 0:
            self._send_fail -= 1
            raise can.CanOperationError("bus-off: no buffer space available", errno.ENOBUFS)


def _restorer(obj: Any, name: str) -> Callable[[], None]:
    """Puts ``obj.name`` back as it is now: the instance's own value, or the class's if it had none."""
    if name in vars(obj):
        value = vars(obj)[name]
        return lambda: setattr(obj, name, value)
    return lambda: vars(obj).pop(name, None)


def safe_now(drives: Sequence[Any]) -> bool:
    """No drive applies torque: none is OPERATION ENABLED (the emulated torque is zero then)."""
    return all(d.state is not DriveState.OPERATION_ENABLED for d in drives)


def install(
    emulator: Any, faults: Sequence[Fault], *, seed: int = 0, auto_arm: bool = False
) -> FaultInjector | None:
    """A :class:`FaultInjector` for ``faults`` on ``emulator`` (None without faults)."""
    if not faults:
        return None
    # fresh Fault objects: a parsed list may be used for more than one run
    fresh = [Fault(f.kind, dict(f.args), f.at_s, f.spec) for f in faults]
    return FaultInjector(emulator, fresh, seed=seed, armed_auto=auto_arm)
