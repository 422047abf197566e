"""A dry run: the robot set up and read, its drives never enabled, zero torque on every RPDO.

For checking a set-up before the first contact (``hman run --dry-run``): the drives are
configured and started (NMT OPERATIONAL, their PDOs flow) but their CiA 402 state machines stay
where they are (SWITCH ON DISABLED after boot): no shutdown/switch-on/enable-operation
controlword is sent, and each cycle's RPDO carries 0 ‰ whatever the loop commands.
"""

from __future__ import annotations

from .robot import Command, HMan

_ZERO = Command()


class DryRunHMan(HMan):
    """:class:`HMan` that never enables its drives and sends zero torque."""

    torque_enabled = False
    #: node ids found not answering (the preflight): the shutdown's SDO check skips them, each
    #: request would only wait out the SDO timeout
    unreachable: frozenset[int] = frozenset()

    def setup(self, enable: bool = False, bias: bool = True, zero: bool = True) -> None:
        """As :meth:`HMan.setup`, without the enable walk (``enable=True`` is refused)."""
        if enable:
            raise ValueError("a dry run never enables the drives")
        super().setup(enable=False, bias=bias, zero=zero)

    def write(self, cmd: Command) -> Command:
        """Send zero torque; the applied command (what the estimator is fed) is zero."""
        return super().write(_ZERO)

    def _alive_drives(self) -> list[int]:
        return [d for d in super()._alive_drives() if self.node_ids[d] not in self.unreachable]
