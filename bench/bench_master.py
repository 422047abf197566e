"""The master's own CPU per cycle: ``HMan.sync`` / ``read`` / ``write`` and nothing else.

Run ``python bench/bench_master.py [cycles] [--hook]``. A set-up robot on the in-process emulator
runs ``cycles`` cycles under a varying command while the frames it receives are captured; a second
``HMan`` with the same set-up (rated torques, zero, sensor calibration and bias) then replays them
from a bus that does nothing on send. So only the façade, its codecs and the sensor decoding run
(``hman bench campaign``'s "bus/codecs (master)" row also holds the in-process bus and the
timers around the emulator calls it makes). ``--hook`` adds an empty ``frame_hook``. Prints the best
CPU µs per cycle over five replays and a hash of every ``RobotState`` (``receive_time`` and
``nmt_state`` left out) and applied command: the same hash before and after a change means the
same numbers.
"""

from __future__ import annotations

import collections
import hashlib
import math
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    # Allow `python bench/bench_master.py` from the repository root without installing.
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import can

from hman_driver.config import load_config
from hman_driver.heartbeat import HeartbeatMonitor
from hman_driver.robot import Command, HMan
from sim_backend import inline_emulator

#: RobotState fields left out of the hash: the wall-clock receive time, and the NMT states,
#: whose first heartbeat lands on a cycle that depends on when the set-up ended
_UNHASHED = ("receive_time", "nmt_state")


def _command(i: int) -> Command:
    return Command(3.0 * math.sin(i * 0.01) + 1.0, 0.5 * math.cos(i * 0.013))


class _Replay(can.BusABC):
    """Each SYNC queues the next captured cycle's frames; sends go nowhere."""

    def __init__(self, cycles: list[list[can.Message]], sync_id: int) -> None:
        self.cycles, self.sync_id, self.k = cycles, sync_id, 0
        self.q: collections.deque[can.Message] = collections.deque()
        super().__init__(channel="replay")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == self.sync_id:
            self.q.extend(self.cycles[self.k % len(self.cycles)])
            self.k += 1

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.q.popleft() if self.q else None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


def _capture(cfg, n: int) -> tuple[HMan, list[list[can.Message]]]:  # type: ignore[no-untyped-def]
    bus, emu = inline_emulator(cfg, "sponge", seed=0)
    robot = HMan(cfg, bus)
    robot.setup()
    robot.clock = emu.lockstep()  # as a flat-out hman run: heartbeats on the emulator's time
    cycles: list[list[can.Message]] = []
    inner = bus.recv

    def recv(timeout: float | None = None) -> can.Message | None:
        msg = inner(timeout)
        if msg is not None:
            cycles[-1].append(msg)
        return msg

    bus.recv = recv  # type: ignore[method-assign]
    for i in range(n):
        cycles.append([])
        robot.sync()
        robot.read(time.perf_counter() + 0.1)
        robot.write(_command(i))
    bus.recv = inner  # type: ignore[method-assign]
    return robot, cycles


def run(n: int = 3000, hook: bool = False, repeats: int = 5) -> tuple[float, str]:
    """(best CPU µs per cycle, state hash) of ``repeats`` replays of ``n`` captured cycles."""
    cfg = load_config()
    live, cycles = _capture(cfg, n)
    replay = _Replay(cycles, cfg.can.sync_cob_id)
    robot = HMan(cfg, replay)
    try:
        robot._rated = list(live._rated)
        robot._q_offset = list(live._q_offset)
        robot._controlword = list(live._controlword)
        robot._prev_x = live._prev_x
        robot.netft.calibration = live.netft.calibration
        robot.netft.set_bias(live.netft.bias)
        robot.heartbeat = HeartbeatMonitor(robot.node_ids, cfg.drives.heartbeat_timeout_s)
        robot._cyclic = True
        if hook:
            robot.frame_hook = lambda t, cid, data, rx: None
        digest = hashlib.sha256()
        best = math.inf
        for rep in range(repeats):
            replay.k = 0
            out = []
            c0 = time.process_time()
            for i in range(n):
                robot.sync()
                st = robot.read(0.0)
                out.append((st, robot.write(_command(i))))
            best = min(best, time.process_time() - c0)
            if rep == 0:
                for st, applied in out:
                    fields = [getattr(st, k) for k in st.__slots__ if k not in _UNHASHED]
                    digest.update(repr((fields, applied)).encode())
        return best / n * 1e6, digest.hexdigest()[:16]
    finally:
        live.shutdown()
        live.bus.shutdown()
        replay.shutdown()


def main(argv: list[str]) -> None:
    n = int(next((a for a in argv if not a.startswith("-")), "3000"))
    hook = "--hook" in argv
    us, digest = run(n, hook)
    print(f"master CPU per cycle: {us:.2f} µs (best of 5 replays of {n} cycles, frame_hook {'on' if hook else 'off'})")
    print(f"state hash {digest}")


if __name__ == "__main__":
    main(sys.argv[1:])
