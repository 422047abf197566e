"""A test double of a vendor drive built from that vendor's EDS, for the master's tests.

canopen's ``LocalNode`` (a foreign SDO server) built from the EDS answers every object the EDS
declares and aborts with 0x06020000 / 0x06090011 what it lacks, as the real drive does. On top, a
minimal CiA 402 device control written here by hand from CiA 402-2 (statusword values of the states
the master walks through, table "state coding"), 0x6060 → 0x6061, and a boot-up on NMT reset node.
It is not the emulator: no PDOs, no motor. Values the EDS gives no default for (device type,
identity, statusword …) are preset from ``values``.

Once the emulated drive builds its dictionary from any EDS (the drives-emu branch), the tests using
this double should switch to it.
"""

from __future__ import annotations

import can
import canopen
from canopen.objectdictionary import ODVariable

# Statusword (0x6041) per controlword (0x6040) for a drive that obeys at once, bits 0-6 from
# CiA 402-2 (x = bit 4 voltage enabled, bit 9 remote set): shutdown → READY TO SWITCH ON 0x0221,
# switch on → SWITCHED ON 0x0233, enable operation → OPERATION ENABLED 0x0237, disable voltage
# or quick stop → SWITCH ON DISABLED 0x0240, fault reset (bit 7) → SWITCH ON DISABLED 0x0240.
STATUSWORD_AFTER = {0x06: 0x0221, 0x07: 0x0233, 0x0F: 0x0237, 0x00: 0x0240, 0x02: 0x0240, 0x80: 0x0240}
SWITCH_ON_DISABLED = 0x0240


class EdsDrive:
    """One drive played by ``canopen.LocalNode`` from ``eds`` on its own end of a virtual bus."""

    def __init__(self, channel: str, node_id: int, eds: str, values: dict[tuple[int, int], int | str]) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.network = canopen.Network(self.bus)
        self.node = canopen.LocalNode(node_id, eds)
        self.node_id = node_id
        self.network.add_node(self.node)
        self.writes: list[tuple[int, int, int | str]] = []  # every SDO write the master made
        self.ignore_controlword = False  # play an enable / STO input that is off
        for (index, sub), value in {(0x6041, 0): SWITCH_ON_DISABLED, **values}.items():
            self.set(index, sub, value)
        self.node.add_write_callback(self._on_write)
        self.network.subscribe(0x000, self._on_nmt)
        self.network.notifier = can.Notifier(self.bus, self.network.listeners, 0.02)

    def _var(self, index: int, sub: int) -> ODVariable:
        var = self.node.object_dictionary[index]
        return var if isinstance(var, ODVariable) else var[sub]

    def set(self, index: int, sub: int, value: int | str) -> None:
        """Set a value as the drive's firmware would (no SDO, no access check)."""
        self.node.data_store.setdefault(index, {})[sub] = self._var(index, sub).encode_raw(value)

    def get(self, index: int, sub: int = 0) -> int | str:
        return self._var(index, sub).decode_raw(self.node.get_data(index, sub))

    def _on_write(self, index: int, subindex: int, od: object, data: bytes) -> None:
        value = od.decode_raw(data)  # type: ignore[attr-defined]
        self.writes.append((index, subindex, value))
        if index == 0x6040 and not self.ignore_controlword:
            sw = STATUSWORD_AFTER.get(value & 0x8F)
            if sw is not None:
                self.set(0x6041, 0, sw)
        elif index == 0x6060:
            self.set(0x6061, 0, value)

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) == 2 and data[0] == 0x81 and data[1] in (0, self.node_id):  # reset node
            self.network.send_message(0x700 + self.node_id, b"\x00")

    def wrote(self, index: int, sub: int = 0) -> list[int | str]:
        return [v for i, s, v in self.writes if (i, s) == (index, sub)]

    def close(self) -> None:
        self.network.notifier.stop(1.0)
        self.node.nmt.stop_heartbeat()
        self.bus.shutdown()
