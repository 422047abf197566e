"""A trial: a sequence of exploration actions on one object, run by the fixed-rate loop.

One cycle: wait for the deadline → SYNC + force request → collect TPDOs and force frames (with a
per-cycle timeout) → supervisor → DEKF (+ restitution during a tap) → controller → RPDOs.
Every cycle's lateness and compute time are measured; the run ends with a timing summary.
"""

from __future__ import annotations

import collections
import contextlib
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import can

from estimation import DekfParams, DualEKF, RestitutionEstimator, RestitutionResult
from hman_driver.config.schema import HManConfig
from hman_driver.robot import Command, HMan

from . import rtsetup
from .actions import Action, ActionError, Context, Sliding, SurfaceSearch, build
from .clock import Pace, Pacer
from .controller import InteractionController, saturate
from .record import Series, make_row
from .stats import CycleTimer, TimingSummary
from .supervisor import SafetyStop, Supervisor, bus_failed

FLAT_OUT_TIMEOUT_S = 0.5  # lockstep: a cycle's frames always come, however slow the emulator


def dekf_params(cfg: HManConfig) -> DekfParams:
    """The estimator's parameters from the stack config."""
    e, p = cfg.estimator, cfg.plant
    return DekfParams(
        mass_normal=p.mass_normal_kg,
        mass_tangential=p.mass_tangential_kg,
        dt=cfg.period_s,
        xi0=(0.0, 0.0, 0.0, 0.0, e.mu0),
        theta0=e.theta0,
        p_xi0=e.p_xi0,
        p_theta0=e.p_theta0,
        q_xi=e.q_xi,
        r_xi=e.r_xi,
        q_theta=e.q_theta,
        r_theta=e.r_theta,
        friction_velocity_eps=e.friction_velocity_eps_m_per_s,
        bilateral=e.bilateral,
    )


def reopens_friction(action_name: str, cfg: HManConfig) -> bool:
    """Whether starting this action re-opens μ̂'s covariance (:meth:`DualEKF.reopen_friction`,
    before the next step): the loop and ``hman replay`` both ask here, so they cannot differ."""
    return action_name == Sliding.name and cfg.estimator.reopen_friction_on_sliding


def rebase(dekf: DualEKF, params: DekfParams, ctx: Context, cfg: HManConfig) -> DualEKF:
    """A DEKF for the rest of the trial, in the surface frame and scaled to the probed object.

    θ = [F0, κ, d] is observed through f⊥ = F0 + κ x⊥ + d ẋ⊥. Far from the origin F0 ≈ −κ x0 is
    huge and tied to κ, and the paper's prior P_θ0 = 5·I (for κ ≈ 1000 N/m) cannot reach the
    10²…10⁵ N/m of real objects in a trial. So once the surface is found: x⊥ is measured from it
    (F0 becomes the small force at the surface point), θ restarts from the probe's κ with a prior
    and a random walk scaled to it, and ξ carries over, shifted. The state block is unchanged.
    """
    origin = ctx.surface()
    kp = ctx.kappa_probe if ctx.kappa_probe and ctx.kappa_probe > 0 else max(dekf.kappa, 100.0)
    d_scale = 2.0 * math.sqrt(kp * params.mass_normal)  # critical damping of the contact
    e = cfg.estimator
    f0 = ctx.contact_force_n  # the surface point was taken where f⊥ crossed the threshold
    theta0 = (f0, kp, 0.1 * d_scale)
    p_theta0 = ((1.0, 0.0, 0.0), (0.0, (e.rebase_kappa_std * kp) ** 2, 0.0), (0.0, 0.0, d_scale**2))
    q = e.q_theta
    # the random walk keeps its relative size: the paper's values are for κ = 1000, d ≈ 63
    q_theta = (q[0], q[1] * (kp / 1000.0) ** 2, q[2] * (d_scale / 63.0) ** 2)
    # the divergence bound on the covariances scales with the prior too
    limits = replace(params.limits, max_variance=max(params.limits.max_variance, 100.0 * p_theta0[1][1]))
    new = DualEKF(replace(params, theta0=theta0, p_theta0=p_theta0, q_theta=q_theta, limits=limits))
    xi = list(dekf.xi)
    xi[0] -= origin
    new.load_state(xi, dekf.p_xi(), theta0, p_theta0)
    return new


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
    ) -> None:
        self.robot = robot
        self.cfg = cfg
        self.actions: list[Action] = [build(a, cfg) if isinstance(a, str) else a for a in actions]
        if search_surface:
            self.actions.insert(
                0, SurfaceSearch(cfg.actions.surface_search, cfg.controller.force_mode_damping_ns_per_m)
            )
        self.names = tuple(a.name for a in self.actions)
        self.pace = pace
        self.on_cycle = on_cycle
        self.status = status if status is not None and getattr(status, "isatty", lambda: False)() else None
        self.realtime_measures = realtime_measures and pace == "realtime"
        self.params = dekf_params(cfg)
        self.dekf = DualEKF(self.params)
        self.controller = InteractionController(cfg.controller)
        self.ctx = Context(contact_force_n=cfg.actions.surface_search.force_threshold_n)
        lag = cfg.loop.actuation_delay_cycles + 1  # the RPDO a TPDO's torque actual answers
        self.supervisor = Supervisor(cfg.safety, robot.node_ids, robot, self.ctx.event, lag)
        self.fault = ""  # the supervisor condition that stopped the trial ("" if none did)
        self.restitution = RestitutionEstimator(
            cfg.plant.mass_normal_kg, cfg.period_s, cfg.actions.surface_search.force_threshold_n
        )

    def run(self, max_cycles: int | None = None) -> TrialResult:
        cfg, robot, dekf, ctrl, ctx = self.cfg, self.robot, self.dekf, self.controller, self.ctx
        period = cfg.period_s
        timeout = cfg.loop.cycle_timeout_s if self.pace == "realtime" else FLAT_OUT_TIMEOUT_S
        contact_n = cfg.estimator.contact_force_n
        kd_n, m_n = cfg.controller.kd_ns_per_m[0], cfg.controller.saturation_n[0]
        pacer = Pacer(period, self.pace, cfg.loop.spin_s)
        timer = CycleTimer(period, 1 << 16)
        rows: list[tuple[float, ...]] = []
        append = rows.append
        on_cycle = self.on_cycle
        if self.realtime_measures:
            rt = rtsetup.apply(cfg.loop.realtime_priority, cfg.loop.cpu, cfg.loop.lock_memory)
        else:
            rt = None
            rtsetup.pause_gc()  # flat out too: a gen-2 pass over the records stalls the loop
        status, reason = "completed", ""
        # The DEKF predicts with the command that acted over the period just ended: with a
        # synchronous RPDO that is the one sent `actuation_delay_cycles` cycles before the last.
        origin = 0.0  # the DEKF's x⊥ origin: the home pose, then the surface once found
        u_acting = collections.deque([Command()] * (cfg.loop.actuation_delay_cycles + 1))
        ai = 0
        action = self.actions[0]
        started = False
        windows: dict[str, list[float]] = {}
        perf = time.perf_counter
        wall0 = time.time() - perf()
        next_status = 0.0
        n = 0
        try:
            robot.resume_supervision()  # nobody read the bus while the trial was set up
            pacer.start()
            while True:
                lateness = pacer.wait()
                t_wake = perf()
                robot.sync()
                st = robot.read(t_wake + timeout)
                t = st.t
                self.supervisor.check(st, robot.lost_drives(t_wake))
                self.supervisor.check_timing(lateness, period, t)
                in_contact = st.force_normal > contact_n
                u_act = u_acting[0]
                if st.drives_fresh:
                    dekf.step(
                        u_act.u_normal,
                        u_act.u_tangential,
                        st.x_normal - origin,
                        st.x_tangential,
                        st.force_normal,
                        in_contact,
                    )
                self.supervisor.check_estimator(dekf, t)
                healthy = dekf.healthy
                if healthy:
                    x = (dekf.x_normal + origin, dekf.x_tangential)
                    xd = (dekf.v_normal, dekf.v_tangential)
                    fh = (dekf.force_normal, dekf.force_tangential)
                    theta = dekf.theta
                    ctx.f0_hat, ctx.kappa_hat = theta[0], theta[1]
                else:  # never feed a diverged estimate to the controller
                    x, xd, fh = (st.x_normal, st.x_tangential), (st.v_normal, st.v_tangential), (0.0, 0.0)
                    theta = dekf.theta
                ctx.estimator_ok = healthy
                if not started:
                    action.begin(t, st, ctx)
                    windows[action.name] = [t, t]
                    started = True
                sp = action.step(t, st, ctx)
                if getattr(action, "measuring", False):  # a tap's approach, impact and retract
                    if action.measured is None:  # a new tap (a trial may tap twice): a new estimate
                        self.restitution.reset()
                    res = self.restitution.update(t, st.x_normal, st.v_normal, st.force_normal)
                    action.measured = res is not None  # the tap stays free until the estimate is in
                out = ctrl(
                    x, xd, (sp.r_normal, sp.r_tangential), (sp.rd_normal, sp.rd_tangential), fh, healthy
                )
                if sp.free_normal:
                    un = 0.0
                elif sp.force_normal is not None:
                    c = kd_n if sp.force_damping is None else sp.force_damping
                    un = saturate(sp.force_normal - c * xd[0], m_n)
                else:
                    un = out.u_normal
                u_sent = robot.write(Command(un, out.u_tangential))
                u_acting.popleft()
                u_acting.append(u_sent)
                pxi, pth, xi = dekf.p_xi_diag, dekf.p_theta_diag, dekf.xi
                w = st.wrench
                # The cycle's work ends here; what follows is the record's bookkeeping.
                compute = perf() - t_wake
                timer.record(lateness, compute)
                row = make_row(
                    t, wall0 + t_wake, lateness, compute, st, w, xi, origin, theta, pxi, pth, fh, sp,
                    u_sent, out, ai, in_contact, healthy,
                )  # fmt: skip
                append(row)
                if on_cycle is not None:
                    on_cycle(row)
                n += 1
                if self.status is not None and t_wake >= next_status:
                    next_status = t_wake + 0.1
                    self._status_line(action, t, theta, dekf.mu, lateness)
                if sp.done:
                    windows[action.name][1] = t
                    if isinstance(action, SurfaceSearch) and cfg.estimator.rebase_on_surface:
                        dekf = self.dekf = rebase(dekf, self.params, ctx, cfg)
                        origin = ctx.surface()
                        ctx.event(
                            t,
                            "estimator",
                            f"θ re-based on the surface at x⊥ = {origin:.5f} m, "
                            f"κ0 = {dekf.theta[1]:.0f} N/m from the probe",
                        )
                    ai += 1
                    if ai >= len(self.actions):
                        break
                    action = self.actions[ai]
                    started = False
                    if reopens_friction(action.name, cfg):
                        dekf.reopen_friction()
                        ctx.event(t, "estimator", f"μ re-opened for the sliding (μ̂ = {dekf.mu:.3f})")
                if max_cycles is not None and n >= max_cycles:
                    status, reason = "aborted", f"stopped after max_cycles = {max_cycles}"
                    break
        except (SafetyStop, ActionError, can.CanError) as exc:
            if isinstance(exc, can.CanError):  # bus-off, ENOBUFS on send: a stop, never a traceback
                exc = bus_failed(exc)
            self.fault = getattr(exc, "condition", "action")
            status, reason = "aborted", f"{type(exc).__name__}: {exc}"
            ctx.event(rows[-1][0] if rows else 0.0, "supervisor", reason)
        except KeyboardInterrupt:
            status, reason = "aborted", "interrupted (Ctrl-C)"
            ctx.event(rows[-1][0] if rows else 0.0, "supervisor", reason)
        finally:
            # zero torque until the caller shuts down; if even that fails, its shutdown still runs
            with contextlib.suppress(Exception):
                robot.write(Command())
            if rt is not None:
                rtsetup.release(rt)  # affinity, policy, memory lock as they were
            else:
                rtsetup.resume_gc()
            if self.status is not None:
                self.status.write("\n")
        if windows and action.name in windows and windows[action.name][1] == windows[action.name][0] and rows:
            windows[action.name][1] = rows[-1][0]
        series = Series(rows)
        result = TrialResult(
            status=status,
            reason=reason,
            actions=self.names,
            timing=timer.summary(pacer.skipped),
            series=series,
            restitution=self.restitution.result,
            estimates={},
            events=ctx.events,
            rt=rt.lines() if rt else [],
            action_windows={k: (v[0], v[1]) for k, v in windows.items()},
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


def window_mean(series: Series, name: str, t0: float, t1: float, last_s: float = 2.0) -> float:
    """Mean of ``name`` over the last ``last_s`` seconds (at most half) of [t0, t1]."""
    t = series["t"]
    span = min(last_s, 0.5 * (t1 - t0))
    sel = (t >= t1 - span) & (t <= t1)
    vals = series[name][sel]
    return float(vals.mean()) if vals.size else math.nan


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
        out["stiffness"] = window_mean(s, "kappa", *w["indentation"])
        out["viscosity"] = window_mean(s, "d", *w["indentation"])
        out["rest_force"] = window_mean(s, "f0", *w["indentation"])
    if "sliding" in w:
        out["friction"] = window_mean(s, "mu", *w["sliding"], last_s=1.0)
    return out


def print_estimates(result: TrialResult, file=sys.stdout) -> None:  # type: ignore[no-untyped-def]
    for k, v in result.estimates.items():
        print(f"  {k:12s} {v:12.4f}", file=file)
