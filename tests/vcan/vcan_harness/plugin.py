"""Host-side pytest plugin: run ``vcan`` tests natively, or all at once inside the VM.

When the test loop starts (before the first test of the session) it decides once:

* native -- vcan0 is (or could be made) usable here, or we *are* the run inside the VM: the
  items run normally;
* vm -- boot the VM in a background thread, run every selected vcan node id inside it with the
  same rootdir, ini file and venv while the host runs its other tests (the host's pytest uses one
  core, QEMU the other), and at the first vcan item wait for it and replay the reports it sent
  back through each host item (so the host run shows the same ids with the inner outcome,
  traceback and captured output);
* unavailable -- neither worked: each vcan item fails (CI, or inside the VM) or skips
  (developer machine) with the reason and the command that fixes it.
"""

from __future__ import annotations

import json
import os
import queue
import sys
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import pytest
from _pytest.reports import TestReport

from vcan_harness import (
    CHANNEL,
    ENV_MODE,
    FIX_NATIVE,
    FIX_VM,
    in_ci,
    in_vm,
    native,
    vm,
)

Strategy = Literal["native", "vm", "unavailable"]
PLUGIN_NAME = "hman-vcan-harness"


def install(config: pytest.Config) -> None:
    """Register the harness once per session (called from tests/vcan/conftest.py)."""
    if not config.pluginmanager.has_plugin(PLUGIN_NAME):
        config.pluginmanager.register(VcanHarness(config), PLUGIN_NAME)


def is_vcan(item: pytest.Item) -> bool:
    """Items the harness is responsible for."""
    return item.get_closest_marker("vcan") is not None


def _needs_hypothesis(config: pytest.Config, items: list[pytest.Item]) -> bool:
    """Whether the inner run must keep hypothesis's pytest plugin."""
    if any(getattr(getattr(i, "obj", None), "is_hypothesis_test", False) for i in items):
        return True
    args = [*config.invocation_params.args, *config.getini("addopts")]
    args += os.environ.get("PYTEST_ADDOPTS", "").split()
    return any("hypothesis" in str(a) for a in args)


@dataclass
class VmInBackground:
    """``vm.run`` in a daemon thread: its progress lines wait in ``lines`` until the main thread
    prints them (a thread writing to the terminal would land in some host test's captured output);
    ``stop`` makes it kill QEMU (the session ended first)."""

    job: str
    lines: queue.Queue[str | None] = field(default_factory=queue.Queue)  # None: the run ended
    stop: threading.Event = field(default_factory=threading.Event)
    result: vm.VmRun | None = None
    error: BaseException | None = None
    error_tb: str = ""
    started: float = field(default_factory=time.monotonic)
    waiting_since: float | None = None  # when the main thread began to wait: the timeout counts from then

    def __post_init__(self) -> None:
        self.thread = threading.Thread(target=self._main, name="vcan-vm", daemon=True)

    def start(self) -> VmInBackground:
        self.thread.start()
        return self

    def _main(self) -> None:
        try:
            self.result = vm.run(self.job, self.lines.put, stop=self.stop, counting_from=lambda: self.waiting_since)
        except BaseException as exc:  # handed to the main thread, which reports it
            self.error, self.error_tb = exc, traceback.format_exc()
        finally:
            self.lines.put(None)

    def wait(self, say: Callable[[str], None]) -> vm.VmRun:
        """Print the progress so far and from now on until the run ends; its result, or raise
        what it raised."""
        self.waiting_since = time.monotonic()
        while (line := self.lines.get()) is not None:
            say(line)
        self.thread.join()
        if self.error is not None:
            raise self.error
        assert self.result is not None
        return self.result

    def cancel(self, timeout: float = 40.0) -> None:
        """Stop QEMU (checked about once a second) and wait for the thread."""
        self.stop.set()
        self.thread.join(timeout)


class VcanHarness:
    """The plugin object; registered globally so vcan items anywhere in the session use it."""

    def __init__(self, config: pytest.Config) -> None:
        self.config = config
        self.strategy: Strategy | None = None
        self.reason = ""  # why this strategy (native detail, or why vcan is unavailable)
        self.details = ""  # long diagnostics for the summary (console tail etc.)
        self.vm_run: vm.VmRun | None = None
        self.background: VmInBackground | None = None  # the VM working while host tests run
        self.native_why = ""  # why not native, for the VM's error reports
        self.cancelled = False  # the session ended while the VM still ran
        self.results: dict[str, list[TestReport]] = {}
        self.collect_errors: list[str] = []
        self.problem_shown = False

    # ------------------------------------------------------------ output

    def _say(self, msg: str) -> None:
        """Print a progress line now, bypassing output capture (the wait can be minutes)."""
        capman = self.config.pluginmanager.getplugin("capturemanager")
        reporter = self.config.pluginmanager.getplugin("terminalreporter")
        line = f"[vcan-vm] {msg}"
        if capman is None:
            print(line, file=sys.stderr, flush=True)
            return
        with capman.global_and_fixture_disabled():
            if reporter is not None:
                # ensure_newline() misses a half-written line of dots in -q runs: check the width.
                if getattr(getattr(reporter, "_tw", None), "width_of_current_line", 0):
                    reporter.write("\n")
                reporter.ensure_newline()
                reporter.write_line(line)
                reporter.flush()
            else:
                print(line, file=sys.stderr, flush=True)

    # ------------------------------------------------------------ deciding

    def _decide(self, session: pytest.Session) -> None:
        mode = os.environ.get(ENV_MODE, "auto").strip().lower() or "auto"
        if in_vm():
            ok, why = native.probe(CHANNEL)
            self._set("native" if ok else "unavailable", why if ok else f"inside the VM: {why}")
            return
        if mode not in {"auto", "native", "vm"}:
            self._set("unavailable", f"{ENV_MODE}={mode!r} is not one of auto, native, vm")
            return
        native_why = f"{ENV_MODE}=vm"
        if mode in {"auto", "native"}:
            ok, native_why = native.ensure(CHANNEL)
            if ok:
                self._set("native", native_why)
                return
            if mode == "native":
                self._set("unavailable", f"{ENV_MODE}=native but {native_why}")
                return
        self.native_why = native_why
        self._run_vm(session, native_why)

    def _set(self, strategy: Strategy, reason: str, details: str = "") -> None:
        self.strategy, self.reason, self.details = strategy, reason, details

    def _run_vm(self, session: pytest.Session, native_why: str) -> None:
        """Start the VM on every selected vcan item; it runs in the background (``_vm_result``
        collects it at the first vcan item)."""
        items = [i for i in session.items if is_vcan(i)]
        self._say(
            f"no native {CHANNEL} ({native_why}); running {len(items)} vcan test(s) in QEMU, "
            "in the background while the other tests run"
        )
        cfg = self.config
        # -v at least: its per-test lines in job.log are what shows where a stuck run stopped.
        extra = ["-" + "v" * max(1, cfg.option.verbose), f"--tb={cfg.option.tbstyle}"]
        if cfg.option.showlocals:
            extra.append("-l")
        if cfg.option.capture != "fd":
            extra.append(f"--capture={cfg.option.capture}")
        if cfg.pluginmanager.has_plugin("hypothesispytest") and not _needs_hypothesis(cfg, items):
            # Its hooks import all of hypothesis (~8 s under TCG, a quarter of a smoke run) even
            # when no test uses it; @given tests would keep it.
            extra += ["-p", "no:hypothesispytest"]
        argv = vm.pytest_argv(sys.executable, cfg.rootpath, cfg.inipath, [i.nodeid for i in items], extra)
        job = vm.job_script(cfg.rootpath, argv, vm.guest_env(sys.executable), f"{len(items)} test(s)")
        pinned = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
        if pinned is not None and len(pinned) < min(2, os.cpu_count() or 1):
            # QEMU inherits it: both vCPUs would share one core (a leaked real-time pin did this)
            self._say(f"warning: this process is pinned to CPU {sorted(pinned)}; the VM inherits it and runs slower")
        vm.precompile(cfg.rootpath)
        self.background = VmInBackground(job).start()

    def _vm_result(self) -> None:
        """Wait for the background VM (printing its progress) and take its reports."""
        assert self.background is not None
        native_why = self.native_why
        bg, self.background = self.background, None
        self._say(f"waiting for the VM (started {time.monotonic() - bg.started:.0f} s ago); its progress:")
        waiting = time.monotonic()
        try:
            result = bg.wait(self._say)
        except (KeyboardInterrupt, SystemExit):
            bg.cancel()  # QEMU is in its own session: Ctrl-C does not reach it
            raise
        except vm.VmUnavailable as exc:
            self._set("unavailable", f"no native {CHANNEL} and the VM could not run: {exc.reason}")
            self.details = f"native {CHANNEL}: {native_why}\n{exc.details}".rstrip()
            self._say(f"VM unavailable after {time.monotonic() - bg.started:.0f} s: {exc.reason}")
            return
        except Exception as exc:  # a harness bug or odd host (unwritable cache, ...): report it
            self._set("unavailable", f"no native {CHANNEL} and the VM harness crashed: {exc!r}", bg.error_tb)
            self._say(f"VM harness crashed: {exc!r}")
            return
        waited = time.monotonic() - waiting
        self.vm_run = result
        self._load_reports(result)
        cpu = f", QEMU CPU {result.cpu_s:.0f} s" if result.cpu_s is not None else ""
        overlap = max(0.0, result.seconds - waited)
        self._set(
            "vm",
            f"ran in the QEMU VM in {result.seconds:.0f} s, {overlap:.0f} s of it while the other tests ran"
            f"{cpu} (logs: {result.run_dir})",
        )
        if result.problem or result.rc not in (0, 1):
            self.details = vm.describe_problem(result)

    def _load_reports(self, result: vm.VmRun) -> None:
        if not result.report_path.is_file():
            return
        for line in result.report_path.read_text(errors="replace").splitlines():
            if not line.strip():
                continue
            try:
                data: dict[str, Any] = json.loads(line)
                if isinstance(data.get("longrepr"), list):
                    # A skip's (path, lineno, reason) tuple comes back from JSON as a list.
                    data["longrepr"] = tuple(data["longrepr"])
                rep = self.config.hook.pytest_report_from_serializable(config=self.config, data=data)
            except (ValueError, KeyError, TypeError, AssertionError):
                continue  # a line cut short by a kill: the item falls back to "no result"
            if isinstance(rep, TestReport):
                self.results.setdefault(rep.nodeid, []).append(rep)
            elif rep is not None and rep.failed:
                self.collect_errors.append(f"{rep.nodeid}:\n{rep.longreprtext}")

    # ------------------------------------------------------------ pytest hooks

    @pytest.hookimpl(tryfirst=True)
    def pytest_runtestloop(self, session: pytest.Session) -> None:
        """Decide before the first test, so that a VM works while the host tests run."""
        if session.config.option.collectonly or self.strategy is not None or self.background is not None:
            return
        if session.testsfailed and not session.config.option.continue_on_collection_errors:
            return  # pytest stops here with the collection errors
        if any(is_vcan(i) for i in session.items):
            self._decide(session)

    @pytest.hookimpl(tryfirst=True)
    def pytest_runtest_protocol(self, item: pytest.Item, nextitem: pytest.Item | None) -> bool | None:
        if not is_vcan(item):
            return None
        if self.strategy is None and self.background is None:
            self._decide(item.session)
        if self.background is not None:
            self._vm_result()
        if self.strategy == "native":
            return None  # run it here, the normal way
        ihook = item.ihook
        ihook.pytest_runtest_logstart(nodeid=item.nodeid, location=item.location)
        for rep in self._reports_for(item):
            ihook.pytest_runtest_logreport(report=rep)
        ihook.pytest_runtest_logfinish(nodeid=item.nodeid, location=item.location)
        return True

    def _reports_for(self, item: pytest.Item) -> list[TestReport]:
        if self.strategy == "unavailable":
            if in_ci() or in_vm():
                return self._synth(item, "failed", self._unavailable_text(item))
            fix = f"fix: `{FIX_NATIVE}` (native) or `{FIX_VM}` (VM)"
            return self._synth(item, "skipped", f"{self.reason}; {fix}")
        got = self.results.get(item.nodeid, [])
        if got and got[-1].when == "teardown":
            return got
        # The VM stopped before this item finished (or never ran it): say why, loudly.
        text = self._missing_text(item, started=bool(got))
        if got:
            return [*got, self._report(item, "failed", text, "call" if len(got) == 1 else "teardown")]
        return self._synth(item, "failed", text)

    def _unavailable_text(self, item: pytest.Item) -> str:
        where = "CI=true" if in_ci() else "inside the VM"
        text = f"vcan tests cannot run ({where}, so this is a failure, not a skip): {self.reason}"
        if not self.problem_shown and self.details:
            self.problem_shown = True
            text += "\n\n" + self.details
        return text

    def _missing_text(self, item: pytest.Item, started: bool) -> str:
        assert self.vm_run is not None
        what = "did not finish" if started else "has no result"
        text = f"{item.nodeid} {what} in the VM."
        if self.collect_errors:
            text += "\n\ninner collection errors:\n" + "\n".join(self.collect_errors)
        if not self.problem_shown:
            self.problem_shown = True
            text += "\n\n" + vm.describe_problem(self.vm_run)
        else:
            text += f" {self.vm_run.problem} (details: first failure above, or the harness summary)"
        return text

    def _report(
        self,
        item: pytest.Item,
        outcome: Literal["passed", "failed", "skipped"],
        text: str,
        when: Literal["setup", "call", "teardown"],
    ) -> TestReport:
        longrepr: Any = text
        if outcome == "skipped":
            # Point every such skip at the harness, so `-ra` folds them into one summary line.
            longrepr = (__file__, 1, f"Skipped: {text}")
        return TestReport(
            nodeid=item.nodeid,
            location=item.location,
            keywords=dict.fromkeys(item.keywords, 1),
            outcome=outcome,
            longrepr=longrepr if outcome != "passed" else None,
            when=when,
        )

    def _synth(self, item: pytest.Item, outcome: Literal["failed", "skipped"], text: str) -> list[TestReport]:
        """Setup report carrying the outcome, plus the teardown report pytest expects."""
        return [
            self._report(item, outcome, text, "setup"),
            self._report(item, "passed", "", "teardown"),
        ]

    def pytest_sessionfinish(self, session: pytest.Session) -> None:
        if self.background is not None:  # -x, Ctrl-C, or a crash before any vcan item ran
            self.background.cancel()
            self.background, self.cancelled = None, True

    def pytest_terminal_summary(self, terminalreporter: Any) -> None:
        if self.cancelled:
            terminalreporter.write_sep("-", "vcan harness")
            terminalreporter.write_line("QEMU VM: stopped, the session ended before its tests were reached")
        if self.strategy is None:
            return
        tr = terminalreporter
        bad = self.strategy == "unavailable" and (in_ci() or in_vm())
        tr.write_sep("-", "vcan harness", red=bad, yellow=self.strategy == "unavailable" and not bad)
        label = {"native": "native", "vm": "QEMU VM", "unavailable": "UNAVAILABLE"}[self.strategy]
        tr.write_line(f"{label}: {self.reason}")
        if self.strategy == "unavailable":
            if bad:
                tr.write_line("vcan tests were selected but could not run: FAILED (CI policy)", red=True)
            tr.write_line(f"fix natively: {FIX_NATIVE}")
            tr.write_line(f"or prepare the VM: {FIX_VM}   (see docs/vcan-testing.md)")
        if self.vm_run is not None and self.vm_run.problem:
            tr.write_line(f"problem: {self.vm_run.problem}", red=True)
        if self.details and not self.problem_shown:
            tr.write_line(self.details)
