"""The emulated HMan: two CiA 402 drives and the ATI F/T sensor answering on any python-can bus, with
the plant physics advanced in lockstep with SYNC.

One thread receives every frame and handles it in arrival order, so a run is a pure function of
the frames the master sends: on each SYNC the physics advances by exactly one configured period
with the last torque command received, then the drives send their TPDOs; a force request is
answered with the state after that step. Same seed + same config → same frames.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can
import canopen
import numpy as np

from hman_driver.codecs.netft import sensor_ids
from hman_driver.config import HManConfig, ObjectConfig, load_config, resolve, shared_objects
from hman_driver.kinematics import HManKinematics

from .nodes.drive import EmulatedDrive
from .nodes.netft import EmulatedNetFt
from .objects import sample_surface
from .physics import Plant, SurfaceParams

log = logging.getLogger(__name__)


class DataFrame(can.Message):
    """A standard 11-bit data frame received by the master: a real ``can.Message`` (so it may
    go to a real bus, python-can's virtual bus or canopen's notifier), built with four stores
    instead of ``can.Message``'s keyword constructor (the force sensor's two replies every cycle).

    What is the same for every such frame (standard id, a data frame, classic CAN, received) is
    a class attribute shadowing ``can.Message``'s slot: read as usual, never written (nothing
    writes them on a frame it was given; python-can's buses copy before they set ``channel``).
    ``data`` is the ``bytes`` it was given (bytes-like, ``len()`` = DLC, as the master reads it).
    """

    __slots__ = ()
    is_extended_id = False
    is_remote_frame = False
    is_error_frame = False
    channel = None
    is_fd = False
    is_rx = True
    bitrate_switch = False
    error_state_indicator = False

    def __init__(self, can_id: int, data: bytes) -> None:  # without can.Message.__init__'s checks
        self.timestamp = 0.0
        self.arbitration_id = can_id
        self.data = data
        self.dlc = len(data)


class LockstepClock:
    """The emulator's time in seconds on the monotonic clock's scale: the monotonic time when it
    was made, plus one period for every SYNC since (``Emulator.sim_time``). Continuous with the
    wall clock at the switch, and it never runs backwards."""

    __slots__ = ("_emu", "_s0", "_t0")

    def __init__(self, emulator: Emulator) -> None:
        self._emu = emulator
        self._t0 = time.monotonic()
        self._s0 = emulator.sim_time

    def __call__(self) -> float:
        return self._t0 + (self._emu.sim_time - self._s0)



@dataclass
class EmulatorStats:
    frames_rx: int = 0
    frames_tx: int = 0
    syncs: int = 0
    unknown_id: int = 0  # ids no emulated node uses (ignored)
    bad_length: int = 0  # known ids with a wrong payload length (counted, reported)
    errors: int = 0  # exceptions raised by a node's handler (caught: the emulator keeps running)


class Emulator:
    """``Emulator(bus, config=None, object=None)``; ``start()``/``stop()`` or ``with Emulator(...)``.

    ``object``: a name from ``config/objects.yaml``, an :class:`ObjectConfig`, a ready
    :class:`SurfaceParams`, or None for free space. ``seed`` defaults to ``config.plant.seed``;
    ``trial`` picks the trial-to-trial variation of the object's properties.
    """

    #: Wall-clock seconds between the thread's checks for what is due by time (heartbeats);
    #: also its longest wait for a frame, so ``stop()`` is noticed within it.
    POLL_S = 0.005

    def __init__(
        self,
        bus: can.BusABC,
        config: HManConfig | None = None,
        object: str | ObjectConfig | SurfaceParams | None = None,  # the documented API name
        *,
        seed: int | None = None,
        trial: int = 0,
        config_path: str | Path | None = None,
        bilateral: bool = False,
    ) -> None:
        self.bus = bus
        self.cfg = cfg = config or load_config(config_path)
        self.period = cfg.period_s
        self.seed = cfg.plant.seed if seed is None else seed
        # Independent, reproducible streams: the object's trial sample, the plant noise, the
        # sensor noise. Adding draws to one never shifts the others.
        root = np.random.SeedSequence([self.seed, trial])
        obj_ss, plant_ss, sensor_ss = root.spawn(3)
        self.surface = self._surface(object, np.random.default_rng(obj_ss))
        self.plant = Plant(cfg.plant, self.surface, np.random.default_rng(plant_ss), bilateral=bilateral)
        self.kin = HManKinematics(cfg.kinematics, cfg.drives)
        self.network = canopen.Network(bus)  # no notifier: this class's thread dispatches
        self.drives = [
            EmulatedDrive(
                self.network, node, cfg.drives, resolve(config_path, cfg.drives.eds_file_for(node)), boot=False
            )
            for node in cfg.drives.nodes
        ]
        self._routes: dict[int, tuple[Callable[[bytes], bool], ...]] | None = None  # _build_routes
        for d in self.drives:
            d.on_rx_change = self._drop_routes
        self.netft = EmulatedNetFt(cfg.force_sensor, cfg.plant, np.random.default_rng(sensor_ss), self._send)
        self.stats = EmulatorStats()
        self.sim_time = 0.0
        self._sync_id = cfg.can.sync_cob_id
        self._ft_ids = sensor_ids(cfg.force_sensor.base_id)  # base << 4 | opcode, all 16
        # Everything the canopen LocalNodes answer (NMT, SDO requests); the rest is foreign.
        self._canopen_ids = {0x000} | {0x600 + n.node_id for n in cfg.drives.nodes}
        self._booted = False
        self._polled_at: float | None = None  # ``now`` of the last poll
        self.faults = None  # a sim_backend.faults.FaultInjector installs itself here
        #: the time heartbeats, consumer timeouts and boot delays run on (set it only with
        #: :meth:`lockstep` and :meth:`wall_clock`, which keep :attr:`lockstep_now` with it)
        self.clock: Callable[[], float] = time.monotonic
        #: on the lockstep clock, what :attr:`clock` reads now (it moves only at a SYNC), else
        #: None: the inline bus reads it ~6 times a cycle without calling the clock
        self.lockstep_now: float | None = None
        self._stop = threading.Event()
        self._started = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._encoder_offset = cfg.plant.encoder_offset_rad
        for d, f in zip(self.drives, self._feedback(), strict=True):
            d.set_feedback(*f)

    def _surface(self, obj: object, rng: np.random.Generator) -> SurfaceParams | None:
        distance = self.cfg.plant.surface_distance_m
        if obj is None or isinstance(obj, SurfaceParams):
            return obj
        if isinstance(obj, str):
            library = shared_objects()
            if obj not in library.objects:
                from hman_driver.config import default_objects_path  # the library in use, by name

                raise KeyError(
                    f"object {obj!r} is not in {default_objects_path()}; known: {', '.join(sorted(library.objects))}"
                )
            obj = library.objects[obj]
        if isinstance(obj, ObjectConfig):
            return sample_surface(obj, rng, distance)
        raise TypeError(f"object must be a name, ObjectConfig or SurfaceParams, not {type(obj).__name__}")

    # ------------------------------------------------------------------ bus side
    def _send(self, can_id: int, data: bytes) -> None:
        self.bus.send(DataFrame(can_id, data))
        self.stats.frames_tx += 1

    def handle(self, msg: can.Message) -> None:
        """Handle one received frame (the thread calls this; tests may call it directly)."""
        stats = self.stats
        stats.frames_rx += 1
        if msg.is_error_frame or msg.is_remote_frame:
            return
        if msg.is_extended_id:  # no emulated node uses 29-bit ids (0x080 extended is not SYNC)
            stats.unknown_id += 1
            return
        faults = self.faults
        if faults is not None and not faults.incoming(msg):
            return  # fault injection: this frame never reaches the nodes
        cid = msg.arbitration_id
        lock = self._lock
        lock.acquire()  # not ``with``: half its cost, and this is every frame
        try:
            if cid == self._sync_id:  # SYNC first: a third of the frames, and its data is unused
                self._on_sync()
                return
            data = bytes(msg.data)
            if cid in self._ft_ids:
                plant = self.plant
                if not self.netft.on_frame(cid & 0xF, data, plant.f_normal, plant.f_tangential):
                    stats.bad_length += 1
                return
            routes = self._routes
            if routes is None:
                routes = self._build_routes()
            handlers = routes.get(cid)
            if handlers is not None:
                handled = False
                for take in handlers:  # every drive taking it: a COB-ID may be shared (a broadcast RPDO)
                    handled |= take(data)
                if handled:
                    return
            if cid in self._canopen_ids:
                self.network.notify(cid, bytearray(data), msg.timestamp)
            else:
                stats.unknown_id += 1
        except Exception:  # a malformed frame must never stop the emulator
            stats.errors += 1
            log.exception("emulator: error handling CAN id 0x%03X data %s", cid, bytes(msg.data).hex())
        finally:
            lock.release()

    def _build_routes(self) -> dict[int, tuple[Callable[[bytes], bool], ...]]:
        """The dispatch table: each id the drives take (RPDOs, consumed heartbeats) → what each
        drive taking it runs (:meth:`EmulatedDrive.rx_handlers`, in drive order, as
        :meth:`EmulatedDrive.handle_frame` would)."""
        routes: dict[int, tuple[Callable[[bytes], bool], ...]] = {}
        for d in self.drives:
            for cob, take in d.rx_handlers().items():
                routes[cob] = (*routes.get(cob, ()), take)
        self._routes = routes
        return routes

    def _drop_routes(self) -> None:
        self._routes = None  # a drive's PDO or heartbeat-consumer configuration changed

    def _on_sync(self) -> None:
        """Lockstep: advance the plant one period, then publish.

        As a real drive with a synchronous RPDO, the torque acting over the period that ends at this
        SYNC is the one applied at the previous SYNC; the RPDO received since then is applied by
        ``on_sync`` now and acts over the next period (one period of actuation delay)."""
        faults = self.faults
        if faults is not None:
            faults.on_sync()
        drives = self.drives
        t1 = drives[0].torque_command_nm
        t2 = drives[1].torque_command_nm
        u_n, u_t = self.kin.torques_to_forces(t1, t2)
        period = self.period
        self.plant.step(u_n, u_t, period)
        t = self.sim_time = self.sim_time + period
        if self.lockstep_now is not None:
            self.lockstep_now = self.clock()
        self.stats.syncs += 1
        f1, f2 = self._feedback(t1, t2)
        drives[0].on_sync(t, f1)
        drives[1].on_sync(t, f2)

    def _feedback(self, t1: float = 0.0, t2: float = 0.0) -> tuple[tuple[float, float, float], ...]:
        """What each drive measures now: (position rad, velocity rad/s, torque N·m)."""
        p = self.plant
        q1, q2 = self.kin.inverse(p.x_normal, p.x_tangential)
        w1, w2 = self.kin.inverse(p.v_normal, p.v_tangential)
        off1, off2 = self._encoder_offset  # what the encoders read at home (plant.encoder_offset_rad)
        return (q1 + off1, w1, t1), (q2 + off2, w2, t2)

    def poll(self, now: float | None = None) -> None:
        """Send what is due by time rather than by frame (heartbeats); ``now`` on :attr:`clock`.

        A second poll at the instant of the last one runs only if a drive has something due
        (:meth:`EmulatedDrive.poll_due`): the inline bus polls twice a cycle, and on the lockstep
        clock both fall on the same instant."""
        now = self.clock() if now is None else now
        drives = self.drives
        if now == self._polled_at:  # looked at without the lock: at worst a poll runs for nothing
            for d in drives:
                if d.poll_due(now):
                    break
            else:
                return
        with self._lock:
            self._polled_at = now
            for d in drives:
                d.poll(now)

    # ------------------------------------------------------------------ thread
    def _run(self) -> None:
        """The thread: every frame in arrival order; between frames, what is due by time.

        Heartbeats (every 20 ms) are checked at most every ``POLL_S`` of wall time, not after
        every frame: at ~10 frames a lockstep cycle that check was a good part of the thread's
        work under the vcan tests' TCG VM. A drive-side transition (fault reaction, quick stop)
        that a frame started still completes before the next frame is handled, as before.
        """
        recv = self.bus.recv
        handle = self.handle
        drives = self.drives
        stop = self._stop
        clock = time.monotonic
        poll_s = self.POLL_S
        self._started.set()
        next_poll = 0.0
        while not stop.is_set():
            now = clock()
            if now >= next_poll or any(d._auto_pending for d in drives):
                self.poll(now)
                next_poll = now + poll_s
            msg = recv(next_poll - now)
            if msg is not None:
                handle(msg)

    def boot(self) -> None:
        """Power the nodes up (boot-up messages); ``start()`` does this before its thread runs."""
        if not self._booted:
            self._booted = True
            for d in self.drives:
                d.boot()

    def start(self) -> Emulator:
        if self._thread is not None:
            return self
        self.boot()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="hman-emulator", daemon=True)
        self._thread.start()
        self._started.wait(5.0)
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def lockstep(self) -> LockstepClock:
        """From now on the time-driven frames (heartbeats both ways, the drives' consumer
        timeouts) run on the emulator's time: one period per SYNC, as on the robot at its rate,
        instead of the wall clock, which a flat-out run outpaces. Give the master the same clock
        (``HMan.clock``) so that it judges the drives' heartbeats on it too. For the inline bus
        (a threaded emulator keeps its wall-clock thread)."""
        clock = LockstepClock(self)
        self.clock = clock
        self.lockstep_now = clock()
        for d in self.drives:
            d.clock = clock
        return clock

    def wall_clock(self) -> None:
        """Undo :meth:`lockstep` (an emulator that outlives the trial, e.g. ``hman bench soak``'s):
        the time-driven frames back on the wall clock for the next set-up, which sends no SYNCs.
        A flat-out run's time is ahead of the wall clock: the drives' schedules (next heartbeat,
        heartbeats heard, a boot delay) move back by that lead, or each would wait for the wall
        clock to catch up."""
        if not isinstance(self.clock, LockstepClock):
            return
        lead = self.clock() - time.monotonic()
        self.clock = time.monotonic
        self.lockstep_now = None
        for d in self.drives:
            d.clock = time.monotonic
            d.shift_time(lead)

    # ------------------------------------------------------------------ fault injection
    def inject_drive_fault(self, node_id: int, error_code: int = 0x2310) -> None:
        """Make drive ``node_id`` fault (EMCY + FAULT state), as an over-current would."""
        with self._lock:
            self._drive(node_id).inject_fault(error_code)

    def raise_sensor_status(self, bit: int) -> None:
        """Make the force sensor report status bit ``bit`` in every reply from now on."""
        with self._lock:
            self.netft.raise_status(bit)

    def silence_drive(self, node_id: int, silent: bool = True) -> None:
        """Stop (or resume) all frames from drive ``node_id``, as a cut cable would."""
        with self._lock:
            self._drive(node_id).silent = silent

    def _drive(self, node_id: int) -> EmulatedDrive:
        for d in self.drives:
            if d.node_id == node_id:
                return d
        raise KeyError(f"no emulated drive with node id {node_id}")
