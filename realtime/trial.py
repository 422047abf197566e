"""A trial: a sequence of exploration actions on one object, run by the fixed-rate loop.

One cycle (:meth:`Trial.run`): wait for the deadline → SYNC + force request → collect TPDOs and
force frames (with a per-cycle timeout) → :meth:`Trial._supervise` → the estimator feed
(:class:`realtime.feed.EstimatorFeed`, shared with ``hman replay``) → the action sequencer's
setpoint (+ restitution during a tap) → the controller's law for that setpoint → RPDOs → the
record row (:data:`realtime.record.RECORD`) → between actions the re-base / re-open. Every
cycle's lateness and compute time are measured; the run ends with a timing summary.

A stop whose reaction is ``retract`` (``safety.reactions``) does not end the loop: the running
action is cut short and :class:`realtime.actions.retract.Retract` runs in the same cycle instead
(:meth:`Trial._retract_or_raise`); the trial then ends aborted with the stop's reason, or, if the
retract fails or another stop comes, as a quick stop (``Trial.reaction`` says which).
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import can

from estimation import DekfParams, DualEKF, RestitutionEstimator, RestitutionResult
from estimation.summary import INDENTATION_LAST_S, SLIDING_LAST_S, window_mean
from hman_driver.config.schema import HManConfig
from hman_driver.robot import Command, HMan, RobotState

from . import rtsetup
from .actions import Action, ActionError, Context, SurfaceSearch, build
from .actions.retract import Retract, RetractFailed
from .actions.sequencer import Sequencer
from .clock import Pace, Pacer
from .controller import InteractionController
from .feed import EstimatorFeed, dekf_params, rebase, reopens_friction
from .record import INDEX, Rows, Series, make_row
from .stats import CycleTimer, TimingSummary
from .supervisor import QUICK_STOP, RETRACT, SafetyStop, Supervisor, bus_failed

__all__ = ["Trial", "TrialResult", "dekf_params", "rebase", "reopens_friction", "summarize"]

FLAT_OUT_TIMEOUT_S = 0.5  # lockstep: a cycle's frames always come, however slow the emulator


@dataclass
class TrialResult:
    status: str  # "completed" | "aborted"
    reason: str
    actions: tuple[str, ...]
    timing: TimingSummary
    series: Series
    restitution: RestitutionResult | None
    estimates: dict[str, float]
    events: list[tuple[float, str, str]]
    rt: list[str] = field(default_factory=list)
    action_windows: dict[str, tuple[float, float]] = field(default_factory=dict)  # name → (t start, t end)

    @property
    def completed(self) -> bool:
        return self.status == "completed"


class Trial:
    """Runs ``actions`` on ``robot`` (already set up: drives enabled, sensor biased, encoders zeroed).

    ``on_cycle(row)`` is called with each cycle's record (the recorder hand-off); it must not block.
    ``status`` (a text stream) gets a live status line every 0.1 s when it is a terminal.
    ``stop_requested()`` True ends the trial as Ctrl-C does, at the end of the cycle: the
    signal handler's KeyboardInterrupt can be swallowed when it lands in a finalizer
    (``Exception ignored in … __del__``), and the request must still stop the robot.
    """

    def __init__(
        self,
        robot: HMan,
        cfg: HManConfig,
        actions: Sequence[str | Action],
        *,
        pace: Pace = "realtime",
        search_surface: bool = True,
        on_cycle: Callable[[tuple[float, ...]], None] | None = None,
        status=None,  # type: ignore[no-untyped-def]
        realtime_measures: bool = True,
        stop_requested: Callable[[], bool] | None = None,
    ) -> None:
        self.robot = robot
        self.stop_requested = stop_requested
        self.cfg = cfg
        self.actions: list[Action] = [build(a, cfg) if isinstance(a, str) else a for a in actions]
        if search_surface:
            self.actions.insert(
                0, SurfaceSearch(cfg.actions.surface_search, cfg.controller.force_mode_damping_ns_per_m)
            )
        self.names = tuple(a.name for a in self.actions)
        self.pace = pace
        self._period = cfg.period_s  # a property of the config: read once, used every cycle
        self.on_cycle = on_cycle
        self.status = status if status is not None and getattr(status, "isatty", lambda: False)() else None
        self.realtime_measures = realtime_measures and pace == "realtime"
        self.feed = EstimatorFeed(cfg)
        self.controller = InteractionController(cfg.controller)
        self.ctx = Context(contact_force_n=cfg.actions.surface_search.force_threshold_n)
        lag = cfg.loop.actuation_delay_cycles + 1  # the RPDO a TPDO's torque actual answers
        self.supervisor = Supervisor(
            cfg.safety, robot.node_ids, robot, self.ctx.event, lag, drives_enabled=robot.torque_enabled
        )
        self.fault = ""  # the supervisor condition that stopped the trial ("" if none did)
        self.reaction = ""  # the reaction actually used: quick_stop, retract, retract→quick_stop
        self.retract: Retract | None = None  # the retract, once a stop diverted the trial to one
        self._seq: Sequencer | None = None
        self.restitution = RestitutionEstimator(
            cfg.plant.mass_normal_kg, cfg.period_s, cfg.actions.surface_search.force_threshold_n
        )

    @property
    def dekf(self) -> DualEKF:
        """The current DEKF (the re-base replaces it: read it here, do not keep it)."""
        return self.feed.dekf

    @property
    def params(self) -> DekfParams:
        """The DEKF's parameters from the config (before any re-base)."""
        return self.feed.params

    def run(self, max_cycles: int | None = None) -> TrialResult:
        """Run the actions to their end, a safety stop, Ctrl-C or ``max_cycles``; the robot is
        left with zero torque applied (the caller shuts the drives down)."""
        cfg, robot, feed, ctx = self.cfg, self.robot, self.feed, self.ctx
        timeout = cfg.loop.cycle_timeout_s if self.pace == "realtime" else FLAT_OUT_TIMEOUT_S
        pacer = Pacer(cfg.period_s, self.pace, cfg.loop.spin_s)
        timer = CycleTimer(cfg.period_s, 1 << 16)
        seq = self._seq = Sequencer(self.actions)
        rows = Rows()
        # The cycle's calls, bound once: an attribute look-up each per cycle adds up at 1 kHz.
        wait, sync, read, write = pacer.wait, robot.sync, robot.read, robot.write
        supervise, check_estimator, estimates = self._supervise, self._check_estimator, self._estimates
        measure, sent, setpoint, law = feed.measure, feed.sent, seq.setpoint, self.controller.for_setpoint
        record, append, on_cycle = timer.record, rows.append, self.on_cycle
        stop_requested, status_stream = self.stop_requested, self.status
        rt = self._realtime_on()
        status, reason = "completed", ""
        perf = time.perf_counter
        wall0 = time.time() - perf()
        next_status = 0.0
        n = 0
        try:
            robot.resume_supervision()  # nobody read the bus while the trial was set up
            pacer.start()
            while True:
                lateness = wait()
                t_wake = perf()
                sync()
                st = read(t_wake + timeout)
                t = st.t
                supervise(st, lateness)
                in_contact = measure(st.x_normal, st.x_tangential, st.force_normal, st.drives_fresh, st.force_fresh)
                dekf = feed.dekf
                check_estimator(dekf, t, st)
                healthy, x, xd, fh, theta = estimates(dekf, st)
                try:
                    sp = setpoint(t, st, ctx)
                except ActionError as exc:
                    self._retract_or_raise(exc, t, st)
                    sp = setpoint(t, st, ctx)  # the retract's first
                action = seq.current
                if action.measuring:  # a tap's approach, impact and retract
                    self._measure_tap(action, t, st)
                out, un = law(x, xd, sp, fh, healthy)
                u_sent = write(Command(un, out.u_tangential))
                sent(u_sent.u_normal, u_sent.u_tangential)
                pxi, pth, xi = dekf.p_xi_diag, dekf.p_theta_diag, dekf.xi
                # The cycle's work ends here; what follows is the record's bookkeeping.
                compute = perf() - t_wake
                record(lateness, compute)
                row = make_row(
                    t, wall0 + t_wake, lateness, compute, st, st.wrench, xi, feed.origin, theta, pxi, pth,
                    fh, sp, u_sent, out, seq.index, in_contact, healthy,
                )  # fmt: skip
                append(row)
                if on_cycle is not None:
                    on_cycle(row)
                n += 1
                if stop_requested is not None and stop_requested():
                    raise KeyboardInterrupt  # a Ctrl-C/SIGTERM whose own exception was swallowed
                if status_stream is not None and t_wake >= next_status:
                    next_status = t_wake + 0.1
                    self._status_line(action, t, theta, dekf.mu, lateness)
                if sp.done and not self._next_action(seq, t):
                    break
                if max_cycles is not None and n >= max_cycles:
                    status, reason = "aborted", f"stopped after max_cycles = {max_cycles}"
                    break
        except (SafetyStop, ActionError, RetractFailed, can.CanError) as exc:
            if isinstance(exc, can.CanError):  # bus-off, ENOBUFS on send: a stop, never a traceback
                exc = bus_failed(exc)
            status, reason = "aborted", self._stopped(exc)
            ctx.event(_t_last(rows, 0.0), "supervisor", reason)
        except KeyboardInterrupt:
            status, reason = "aborted", self._stopped(None)
            ctx.event(_t_last(rows, 0.0), "supervisor", reason)
        finally:
            self._release(rt)
        if self.retract is not None and status == "completed":  # the retract came through
            status, reason = "aborted", self.retract.why
            ctx.event(_t_last(rows, 0.0), "supervisor", f"retract done: {self._retract_outcome(rows)}")
        windows = seq.close(_t_last(rows, None))
        return self._result(status, reason, rows, timer.summary(pacer.skipped), windows, rt)

    # ------------------------------------------------------------------ the cycle's steps
    def _supervise(self, st: RobotState, lateness: float) -> None:
        """The supervisor's look at this cycle's state and timing (raises SafetyStop to end the
        trial, or diverts the trial to a retract); the estimator is checked once this cycle's
        measurements are in (:meth:`_check_estimator`)."""
        try:
            self.supervisor.check(st, self.robot.lost_drives())  # on the robot's clock (HMan.clock)
            self.supervisor.check_timing(lateness, self._period, st.t)
        except SafetyStop as exc:
            self._retract_or_raise(exc, st.t, st)

    def _check_estimator(self, dekf: DualEKF, t: float, st: RobotState) -> None:
        try:
            self.supervisor.check_estimator(dekf, t)
        except SafetyStop as exc:
            self._retract_or_raise(exc, t, st)

    # ------------------------------------------------------------------ the retract reaction
    def _retract_or_raise(self, exc: SafetyStop | ActionError, t: float, st: RobotState) -> None:
        """A stop whose reaction is ``retract`` (an ActionError: the ``action`` condition's): the
        running action is cut short and the retract runs instead, from this cycle on. Any other
        stop, or a stop during the retract, is raised on (a quick stop)."""
        if isinstance(exc, ActionError):
            if self.supervisor.reactions["action"] != RETRACT or self.retract is not None:
                raise exc
            why = f"ActionError: {exc}"
            condition = "action"
        else:
            if exc.reaction != RETRACT or self.retract is not None:
                raise exc
            why, condition = f"SafetyStop: {exc}", exc.condition
        self.fault, self.reaction = condition, RETRACT
        self.ctx.event(t, "supervisor", why)  # the stop, as for a quick stop; then the retract's own events
        self.retract = Retract(self.cfg.safety, why)
        self.supervisor.retracting = True
        self._seq.divert(self.retract, t)

    def _stopped(self, exc: BaseException | None) -> str:
        """The reason of a trial that stopped on ``exc`` (None: Ctrl-C); the condition and the
        reaction used are set. A stop during a retract ends it: the trial quick-stops, and the
        reason names the fault that started the retract first."""
        what = "interrupted (Ctrl-C)" if exc is None else f"{type(exc).__name__}: {exc}"
        if self.retract is None:
            if exc is not None:
                self.fault = getattr(exc, "condition", "action")
                self.reaction = QUICK_STOP
            return what
        self.reaction = f"{RETRACT}→{QUICK_STOP}"
        return f"{self.retract.why}; the retract failed: {what}"

    def _retract_outcome(self, rows: Rows) -> str:
        """How far the retract went and with what force, from the record of its last cycle."""
        r = self.retract
        assert r is not None
        i_x, i_f = INDEX["x_n"], INDEX["f_n"]
        last = rows.last
        assert last is not None
        return (
            f"x⊥ {r.x_start:.4f} → {last[i_x]:.4f} m (moved {r.x_start - last[i_x]:.4f} m), "
            f"f⊥ = {last[i_f]:.3f} N, {last[0] - r.t0:.3f} s"
        )

    def _estimates(
        self, dekf: DualEKF, st: RobotState
    ) -> tuple[
        bool, tuple[float, float], tuple[float, float], tuple[float, float], tuple[float, float, float]
    ]:
        """(healthy, x, ẋ, f̂, θ̂) for the controller and the record; the actions' view of θ̂ in
        ``ctx``. A diverged estimate is never fed to the controller: measured x, ẋ, no f̂."""
        healthy = dekf.healthy
        theta = dekf.theta
        ctx = self.ctx
        ctx.estimator_ok = healthy
        if healthy:
            ctx.f0_hat, ctx.kappa_hat = theta[0], theta[1]
            x_n, v_n, x_t, v_t, f_n, f_t = dekf.outputs()
            return True, (x_n + self.feed.origin, x_t), (v_n, v_t), (f_n, f_t), theta
        return False, (st.x_normal, st.x_tangential), (st.v_normal, st.v_tangential), (0.0, 0.0), theta

    def _measure_tap(self, action: Action, t: float, st: RobotState) -> None:
        """The restitution side channel while a tap measures."""
        if action.measured is None:  # type: ignore[attr-defined]  # a new tap: a new estimate
            self.restitution.reset()
        res = self.restitution.update(t, st.x_normal, st.v_normal, st.force_normal)
        action.measured = res is not None  # type: ignore[attr-defined]  # free until the estimate is in

    def _next_action(self, seq: Sequencer, t: float) -> bool:
        """The running action is done: re-base after the surface search, start the next action
        (re-opening μ̂ for a sliding). False when the sequence is through."""
        self.feed.finished(seq.current.name, self.ctx, t)
        nxt = seq.advance(t)
        if nxt is None:
            return False
        self.feed.starting(nxt.name, self.ctx, t)
        return True

    def _realtime_on(self) -> rtsetup.RtReport | None:
        if self.realtime_measures:
            return rtsetup.apply(
                self.cfg.loop.realtime_priority, self.cfg.loop.cpu, self.cfg.loop.lock_memory
            )
        rtsetup.pause_gc()  # flat out too: a gen-2 pass over the records stalls the loop
        return None

    def _release(self, rt: rtsetup.RtReport | None) -> None:
        """Zero torque applied until the caller shuts down (the zero RPDO and the SYNC that
        applies it; if even that fails, its shutdown still runs); the real-time measures undone;
        the status line ended."""
        with contextlib.suppress(Exception):
            self.robot.zero_torque()
        if rt is not None:
            rtsetup.release(rt)  # affinity, policy, memory lock as they were
        else:
            rtsetup.resume_gc()
        if self.status is not None:
            self.status.write("\n")

    def _result(
        self,
        status: str,
        reason: str,
        rows: Rows,
        timing: TimingSummary,
        windows: dict[str, tuple[float, float]],
        rt: rtsetup.RtReport | None,
    ) -> TrialResult:
        result = TrialResult(
            status=status,
            reason=reason,
            actions=self.names,
            timing=timing,
            series=Series(rows),
            restitution=self.restitution.result,
            estimates={},
            events=self.ctx.events,
            rt=rt.lines() if rt else [],
            action_windows=windows,
        )
        result.estimates = summarize(result)
        return result

    def _status_line(
        self, action: Action, t: float, theta: tuple[float, float, float], mu: float, lateness: float
    ) -> None:
        line = (
            f"\r{action.name:>14s}/{getattr(action, 'phase', ''):<9s} t={t:7.3f} s  κ̂={theta[1]:8.1f} N/m  "
            f"d̂={theta[2]:6.2f} N·s/m  μ̂={mu:5.3f}  late={lateness * 1e6:6.0f} µs"
        )
        self.status.write(line)
        self.status.flush()


def _t_last(rows: Rows, default: float | None) -> float | None:
    """The robot time of the last recorded cycle (``default`` if none was)."""
    return rows.last[0] if rows.last is not None else default


def summarize(result: TrialResult) -> dict[str, float]:
    """The trial's mechanical features: ψ from the tap, κ̂ and d̂ from the last 2 s of the
    indentation, μ̂ from the last part of the sliding (the paper's 'last 2 s of interaction')."""
    s, w = result.series, result.action_windows
    out: dict[str, float] = {}
    if result.restitution is not None and result.restitution.psi is not None:
        out["restitution"] = float(result.restitution.psi)
    if len(s) == 0:
        return out
    if "indentation" in w:
        out["stiffness"] = window_mean(s["t"], s["kappa"], *w["indentation"], INDENTATION_LAST_S)
        out["viscosity"] = window_mean(s["t"], s["d"], *w["indentation"], INDENTATION_LAST_S)
        out["rest_force"] = window_mean(s["t"], s["f0"], *w["indentation"], INDENTATION_LAST_S)
    if "sliding" in w:
        out["friction"] = window_mean(s["t"], s["mu"], *w["sliding"], SLIDING_LAST_S)
    return out


def print_estimates(result: TrialResult, file=sys.stdout) -> None:  # type: ignore[no-untyped-def]
    for k, v in result.estimates.items():
        print(f"  {k:12s} {v:12.4f}", file=file)
