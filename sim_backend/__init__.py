"""The software HMan: plant physics and emulated CAN nodes answering on any python-can bus."""

from .emulator import Emulator, EmulatorStats
from .inline import InlineBus

__all__ = ["Emulator", "EmulatorStats", "InlineBus", "inline_emulator"]


def inline_emulator(config=None, object=None, **kwargs):  # type: ignore[no-untyped-def]
    """An emulator answering in the caller's thread: returns ``(bus, emulator)``; give ``bus`` to
    :class:`hman_driver.robot.HMan`. See :mod:`sim_backend.inline`."""
    bus = InlineBus()
    try:
        emu = Emulator(bus.emulator_end, config, object, **kwargs)
        bus.attach(emu)
        emu.boot()
    except BaseException:  # a bad object or EDS, Ctrl-C: the caller never gets the bus to shut
        bus.shutdown()
        raise
    return bus, emu
