"""The one place the emulated drive touches canopen's slave side: a :class:`~canopen.LocalNode` made
to behave like a drive's firmware, plus strict object-dictionary look-ups.

canopen's ``LocalNode`` gives the SDO server, the NMT slave and the EMCY producer on an object
dictionary imported from the EDS. Three things a real drive does differently, and how they are
reached here (only public names: ``LocalNode``, ``SdoServer.on_request``, ``NmtSlave``,
``add_read_callback`` / ``add_write_callback``, ``Network.subscribe``):

* **Sub-indices the EDS lacks.** canopen ignores the sub-index of a plain variable and invents
  array members on access (``ODArray.__getitem__``); a drive aborts with 0x06090011. A read and a
  write callback registered first refuse them (callbacks run before any value is returned/stored).
* **No SDO while STOPPED or before boot.** The node's ``sdo`` is replaced, before the node joins a
  network, by an ``SdoServer`` whose ``on_request`` asks the drive first.
* **The NMT slave and its heartbeat belong to the drive.** ``LocalNode.__init__`` assigns
  ``self.nmt = NmtSlave(...)`` and then registers ``self.nmt.on_write`` for 0x1017 (its heartbeat
  is a wall-clock python-can periodic task). :class:`SlaveNode` turns ``nmt`` into a property whose
  setter puts the drive's own ``NmtSlave`` in its place, so the registered hook is the drive's.

``tests/test_emulated_drive_slave.py`` pins this construction order and the callback contract, so
a canopen release that changes them fails there, not in a trial.
"""

from __future__ import annotations

from collections.abc import Callable

from canopen import LocalNode
from canopen.nmt import NmtSlave
from canopen.objectdictionary import ObjectDictionary, ODArray, ODRecord, ODVariable
from canopen.sdo import SdoAbortedError, SdoServer

from hman_driver.drive_eds import find, shared_od

# SDO abort codes (CiA 301 table 22), chosen as CANopenNode does for the same conditions.
ABORT_READ_ONLY = 0x06010002
ABORT_NO_OBJECT = 0x06020000
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_LENGTH = 0x06040042
ABORT_PARAM_INCOMPATIBLE = 0x06040043
ABORT_NO_SUBINDEX = 0x06090011
ABORT_INVALID_VALUE = 0x06090030
ABORT_VALUE_TOO_LOW = 0x06090032


def od_variable(od: ObjectDictionary, index: int, subindex: int = 0) -> ODVariable:
    """The variable at ``index:subindex`` exactly as the EDS declares it (the master's look-up,
    :func:`hman_driver.drive_eds.find`); SdoAbortedError 0x06020000 / 0x06090011 (CiA 301) if
    it does not."""
    var = find(od, index, subindex)
    if var is None:
        raise SdoAbortedError(ABORT_NO_OBJECT if od.get(index) is None else ABORT_NO_SUBINDEX)
    return var


def od_value(od: ObjectDictionary, index: int, subindex: int = 0, fallback: int = 0) -> int:
    """The EDS's power-on value of ``index:subindex`` (ParameterValue, else DefaultValue);
    ``fallback`` if the object is absent or declares no value."""
    try:
        var = od_variable(od, index, subindex)
    except SdoAbortedError:
        return fallback
    value = var.value if var.value is not None else var.default
    return fallback if value is None else int(value)


def _declared(index: int, subindex: int, od: ODVariable) -> bool:
    """True if canopen resolved ``index:subindex`` to a variable the EDS really declares."""
    if od.subindex != subindex:
        return False  # a plain variable asked for a sub-index
    parent = od.parent
    return not isinstance(parent, (ODArray, ODRecord)) or parent.subindices.get(subindex) is od


def _strict_read(index: int, subindex: int, od: ODVariable) -> None:
    if not _declared(index, subindex, od):
        raise SdoAbortedError(ABORT_NO_SUBINDEX)


def _strict_write(index: int, subindex: int, od: ODVariable, data: bytes) -> None:
    if not _declared(index, subindex, od):
        raise SdoAbortedError(ABORT_NO_SUBINDEX)


class _GatedSdoServer(SdoServer):
    """An SDO server that stays mute while ``allowed()`` is false (NMT STOPPED, not booted)."""

    def __init__(self, node: LocalNode, allowed: Callable[[], bool]) -> None:
        super().__init__(0x600 + node.id, 0x580 + node.id, node)
        self._allowed = allowed

    def on_request(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self._allowed():
            super().on_request(can_id, data, timestamp)


class SlaveNode(LocalNode):
    """``LocalNode`` with strict sub-indices, a gated SDO server and the drive's NMT slave.

    ``make_nmt(node_id, node)`` builds the NMT slave (an ``NmtSlave`` subclass); ``sdo_allowed()``
    says whether SDO requests are answered right now.
    """

    def __init__(
        self,
        node_id: int,
        eds: str,
        make_nmt: Callable[[int, LocalNode], NmtSlave],
        sdo_allowed: Callable[[], bool],
    ) -> None:
        self._make_nmt = make_nmt
        super().__init__(node_id, shared_od(eds, node_id))
        self.sdo = _GatedSdoServer(self, sdo_allowed)
        # Registered before the drive's callbacks: a sub-index the EDS lacks never reaches them.
        # (LocalNode's own 0x1017 hook, registered earlier, is the drive's NMT slave's no-op.)
        self.add_read_callback(_strict_read)
        self.add_write_callback(_strict_write)

    @property
    def nmt(self) -> NmtSlave:
        return self._nmt

    @nmt.setter
    def nmt(self, value: NmtSlave) -> None:
        # LocalNode.__init__ assigns a plain NmtSlave; the drive's takes its place before
        # LocalNode registers ``self.nmt.on_write``.
        self._nmt = value if type(value) is not NmtSlave else self._make_nmt(value.id, self)

