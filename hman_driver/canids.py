"""Every CAN identifier the stack uses, declared once.

* :func:`master_receive_table`: what the master receives, by id, and what each id is. The robot's
  cyclic dispatch table (:class:`hman_driver.robot.HMan`) and the kernel filters
  (:func:`hman_driver.transport.master_receive_ids`) are both built from it.
* :func:`cob_ids_in_use`: every CANopen COB-ID sent or received, so that the force sensor's 16
  identifiers can be checked against them (:func:`sensor_collision`, run by the config loader).
"""

from __future__ import annotations

from typing import NamedTuple

from .codecs.netft import REPLY_LENGTH, can_id, sensor_ids
from .config.schema import HManConfig

# Receive roles
TPDO, HEARTBEAT, EMCY, SDO_RESPONSE, NETFT = "tpdo", "heartbeat", "emcy", "sdo_response", "netft"


class Role(NamedTuple):
    """What a received id is: ``kind``, the drive index (or the sensor reply's opcode), the PDO
    index in ``cfg.drives.pdos`` for a TPDO (else -1), and a description for messages."""

    kind: str
    index: int
    pdo: int
    what: str


def master_receive_table(cfg: HManConfig) -> dict[int, Role]:
    """Every id the master listens to: TPDOs, SDO responses, EMCY and heartbeats of the drives,
    and each reply opcode of the force sensor."""
    table: dict[int, Role] = {}
    for d, node in enumerate(cfg.drives.nodes):
        n = node.node_id
        for k, pdo in enumerate(cfg.drives.pdos):
            if pdo.direction == "tx":
                table[pdo.cob_id_for(n)] = Role(TPDO, d, k, f"TPDO{pdo.number} of node {n}")
        table[0x080 + n] = Role(EMCY, d, -1, f"EMCY of node {n}")
        table[0x580 + n] = Role(SDO_RESPONSE, d, -1, f"SDO response of node {n}")
        table[0x700 + n] = Role(HEARTBEAT, d, -1, f"heartbeat of node {n}")
    base = cfg.force_sensor.base_id
    for op in REPLY_LENGTH:
        table[can_id(base, op)] = Role(NETFT, op, -1, f"force sensor reply opcode 0x{op:X}")
    return table


def cob_ids_in_use(cfg: HManConfig) -> dict[int, str]:
    """Every CANopen COB-ID the stack sends or receives → what it is."""
    ids: dict[int, str] = {0x000: "NMT", cfg.can.sync_cob_id: "SYNC"}
    for node in cfg.drives.nodes:
        n = node.node_id
        ids[0x080 + n] = f"EMCY of node {n}"
        for pdo in cfg.drives.pdos:
            kind = "TPDO" if pdo.direction == "tx" else "RPDO"
            ids[pdo.cob_id_for(n)] = f"{kind}{pdo.number} of node {n}"
        ids[0x580 + n] = f"SDO response of node {n}"
        ids[0x600 + n] = f"SDO request to node {n}"
        ids[0x700 + n] = f"heartbeat of node {n}"
    m = cfg.drives.master_node_id
    ids[0x700 + m] = f"heartbeat of the master (node {m})"
    return ids


def sensor_collision(cfg: HManConfig) -> str:
    """A message naming the first force-sensor id that is also a COB-ID in use, or ``""``."""
    used = cob_ids_in_use(cfg)
    base = cfg.force_sensor.base_id
    ids = sensor_ids(base)
    for i in ids:
        if i in used:
            free = suggest_base(cfg)
            hint = (
                f"; e.g. 0x{free:02X} (0x{free << 4:03X}-0x{(free << 4) + 15:03X}) is free"
                if free is not None
                else ""
            )
            return (
                f"a 7-bit base whose 16 ids are none of the stack's COB-IDs: base 0x{base:02X} uses ids "
                f"0x{ids[0]:03X}-0x{ids[-1]:03X} and 0x{i:03X} (opcode 0x{i & 0xF:X}) is also the {used[i]}{hint}"
            )
    return ""


def suggest_base(cfg: HManConfig) -> int | None:
    """A base whose 16 ids are all free: the first from 0x68 (the default, 0x680-0x68F: not among
    CiA 301's restricted COB-IDs either) upwards, then downwards."""
    used = cob_ids_in_use(cfg)
    for base in (*range(0x68, 0x80), *range(0x67, -1, -1)):
        if not any(i in used for i in sensor_ids(base)):
            return base
    return None
