"""Bus load of one cycle on classic CAN: frames, bits (with worst-case stuffing) and the share of
the bus at the configured rate. The stack refuses a configuration whose worst case exceeds
``loop.max_bus_load``; ``hman bench bus`` prints the table."""

from __future__ import annotations

from dataclasses import dataclass

from .codecs.netft import OP_GAUGES_B, OP_READ_GAUGES, REPLY_LENGTH, encode_request
from .codecs.pdo import PdoCodec
from .config.schema import HManConfig


def frame_bits(dlc: int, stuffing: bool = True) -> int:
    """Bits on the wire for a standard (11-bit id) data frame with ``dlc`` bytes, incl. the
    3-bit interframe space. Worst-case stuffing: one bit per 4 after the first of the 34 + 8·dlc
    stuffable bits (SOF … CRC)."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"dlc {dlc}: classic CAN carries 0..8 bytes")
    nominal = 47 + 8 * dlc
    if not stuffing:
        return nominal
    return nominal + (34 + 8 * dlc - 1) // 4


@dataclass(frozen=True)
class BudgetLine:
    what: str
    frames_per_cycle: float  # fractional for event-driven frames: worst case per cycle
    dlc: int

    @property
    def bits(self) -> float:
        return self.frames_per_cycle * frame_bits(self.dlc)

    @property
    def bits_nominal(self) -> float:
        return self.frames_per_cycle * frame_bits(self.dlc, stuffing=False)


@dataclass(frozen=True)
class BusBudget:
    rate_hz: float
    bitrate: int
    lines: tuple[BudgetLine, ...]

    @property
    def bits_per_cycle(self) -> float:
        return sum(line.bits for line in self.lines)

    @property
    def frames_per_cycle(self) -> float:
        return sum(line.frames_per_cycle for line in self.lines)

    @property
    def load(self) -> float:
        """Worst-case share of the bus (stuffed bits × rate / bitrate)."""
        return self.bits_per_cycle * self.rate_hz / self.bitrate

    @property
    def load_nominal(self) -> float:
        return sum(line.bits_nominal for line in self.lines) * self.rate_hz / self.bitrate

    def table(self) -> str:
        rows = [f"{'frame':58s} {'per cycle':>9s} {'dlc':>3s} {'bits':>7s}"]
        for line in self.lines:
            rows.append(f"{line.what:58s} {line.frames_per_cycle:9.2f} {line.dlc:3d} {line.bits:7.1f}")
        rows.append(
            f"{'total (worst-case stuffing)':58s} {self.frames_per_cycle:9.2f} {'':3s} {self.bits_per_cycle:7.1f}"
        )
        rows.append(
            f"at {self.rate_hz:g} Hz on {self.bitrate / 1e6:g} Mbit/s: load {100 * self.load:.1f} % worst case, "
            f"{100 * self.load_nominal:.1f} % without stuffing; cycle {1e6 / self.rate_hz:.0f} µs, "
            f"bus busy {1e6 * self.bits_per_cycle / self.bitrate:.0f} µs"
        )
        return "\n".join(rows)


class BusOverloadError(ValueError):
    pass


def cycle_budget(cfg: HManConfig) -> BusBudget:
    """The frames one cycle puts on the bus for ``cfg``."""
    period_ms = 1000.0 / cfg.loop.rate_hz
    n = len(cfg.drives.nodes)
    lines = [BudgetLine("SYNC", 1, 0)]
    for pdo in cfg.drives.pdos:
        codec = PdoCodec(pdo.objects)
        kind = "RPDO" if pdo.direction == "rx" else "TPDO"
        names = "+".join(codec.names)
        if pdo.transmission == "sync":
            per = 1.0
            label = f"{kind}{pdo.number} ({names}) every SYNC"
        else:
            # On change: at most once per inhibit time (TPDO) or, for RPDOs the master sends on
            # change, once per cycle while commanding; the event timer sends at least this often.
            gaps = [g for g in (pdo.inhibit_time_ms, float(pdo.event_timer_ms or 0)) if g > 0]
            per = min(1.0, period_ms / min(gaps)) if pdo.direction == "tx" and gaps else 0.0
            label = f"{kind}{pdo.number} ({names}) on change"
            if per == 0.0:
                label += " (state changes only)"
        lines.append(BudgetLine(f"{label} × {n}", per * n, codec.size))
    # ATI NETCANOEM read-gauges: the request carries no data; the replies are status + sg0, sg2,
    # sg4 (opcode 0) and sg1, sg3, sg5 (opcode 1). Lengths from the codec's table.
    lines.append(BudgetLine("force sensor read-gauges request (opcode 0)", 1, len(encode_request(OP_READ_GAUGES))))
    lines.append(BudgetLine("force sensor gauges reply 1/2 (opcode 0)", 1, REPLY_LENGTH[OP_READ_GAUGES]))
    lines.append(BudgetLine("force sensor gauges reply 2/2 (opcode 1)", 1, REPLY_LENGTH[OP_GAUGES_B]))
    d = cfg.drives
    every = cfg.safety.torque_readback_cycles
    if every > 0:  # the supervisor's SDO read-back of 0x6071 (hman_driver.readback): request + answer
        lines.append(BudgetLine(f"SDO read-back of 0x6071, one drive every {every} cycles", 2.0 / every, 8))
    lines.append(BudgetLine("drive heartbeats", n * period_ms / max(d.heartbeat_producer_ms, 1), 1))
    if d.master_heartbeat_ms > 0:
        lines.append(BudgetLine("master heartbeat", period_ms / d.master_heartbeat_ms, 1))
    return BusBudget(cfg.loop.rate_hz, cfg.can.bitrate_bit_per_s, tuple(lines))


def check_budget(cfg: HManConfig) -> BusBudget:
    """The budget, or :class:`BusOverloadError` if it exceeds ``loop.max_bus_load``."""
    budget = cycle_budget(cfg)
    if budget.load > cfg.loop.max_bus_load:
        raise BusOverloadError(
            f"{budget.bits_per_cycle:.0f} bits per cycle at {cfg.loop.rate_hz:g} Hz is "
            f"{100 * budget.load:.0f} % of {cfg.can.bitrate_bit_per_s / 1e6:g} Mbit/s, above "
            f"loop.max_bus_load = {100 * cfg.loop.max_bus_load:.0f} %: lower loop.rate_hz or map fewer "
            "objects into the cyclic PDOs\n" + budget.table()
        )
    return budget
