"""The vcan harness's VM in the background, on the host, without booting anything.

These are not vcan tests (no marker): QEMU is replaced by a stand-in (``vm.run`` or the QEMU
command), so they run with the host suite and check that the VM starts before the first host test,
that its results reach the vcan items, and that a session that ends first stops it.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import pytest
from vcan_harness import plugin, vm

pytest_plugins = ["pytester"]

BOUND_S = 10.0  # a bound on waits for a thread, never a timing assertion

INNER_TESTS = """
import pytest

def test_host():
    pass

@pytest.mark.vcan
def test_on_vcan():
    pass
"""


class FakeVm:
    """Stands in for ``vm.run``: says it started, then returns at once or waits to be stopped."""

    def __init__(self, tmp: Path, wait_for_stop: bool = False) -> None:
        self.tmp = tmp
        self.wait_for_stop = wait_for_stop
        self.started = threading.Event()
        self.stopped = False
        self.jobs: list[str] = []

    def __call__(self, job: str, progress: Any, stop: threading.Event | None = None, **kwargs: Any) -> vm.VmRun:
        self.jobs.append(job)
        self.started.set()
        progress("fake guest booted")
        if self.wait_for_stop:
            assert stop is not None
            self.stopped = stop.wait(BOUND_S)
        (self.tmp / "xfer").mkdir(parents=True, exist_ok=True)
        return vm.VmRun(run_dir=self.tmp, seconds=0.0, rc=0)  # no report: the item has no result


class HostTestWaits:
    """Plugin for the inner session: the host test waits (bounded) for the VM to have started,
    and records whether it had."""

    def __init__(self, fake: FakeVm) -> None:
        self.fake = fake
        self.vm_running_during_host_test: bool | None = None

    @pytest.hookimpl(tryfirst=True)
    def pytest_runtest_call(self, item: pytest.Item) -> None:
        if item.name == "test_host":
            self.vm_running_during_host_test = self.fake.started.wait(BOUND_S)


@pytest.fixture
def inner(pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch) -> pytest.Pytester:
    monkeypatch.setenv("HMAN_VCAN_MODE", "vm")
    monkeypatch.setattr(vm, "precompile", lambda root: True)  # a process pool: seconds, for nothing here
    monkeypatch.delenv("HMAN_VCAN_IN_VM", raising=False)
    pytester.makeini("[pytest]\nmarkers =\n    vcan: on vcan0\n")
    pytester.makeconftest(
        "from vcan_harness.plugin import install\n\ndef pytest_configure(config):\n    install(config)\n"
    )
    pytester.makepyfile(test_inner=INNER_TESTS)
    return pytester


def test_the_vm_runs_while_the_host_tests_run(inner: pytest.Pytester, monkeypatch: pytest.MonkeyPatch) -> None:
    fake = FakeVm(inner.path / "run")
    monkeypatch.setattr(vm, "run", fake)
    waits = HostTestWaits(fake)
    rec = inner.inline_run("-p", "no:cacheprovider", "-p", "no:hypothesispytest", plugins=[waits])
    assert waits.vm_running_during_host_test is True  # started before the host test ran
    assert len(fake.jobs) == 1 and "test_inner.py::test_on_vcan" in fake.jobs[0]
    assert "test_inner.py::test_host" not in fake.jobs[0]  # only vcan items go to the VM
    reports = {r.nodeid.split("::")[-1]: r for r in rec.getreports("pytest_runtest_logreport") if r.failed}
    assert set(reports) == {"test_on_vcan"}  # the fake sent no report back: said so, loudly
    assert "has no result in the VM" in reports["test_on_vcan"].longreprtext


def test_a_session_that_ends_first_stops_the_vm(inner: pytest.Pytester, monkeypatch: pytest.MonkeyPatch) -> None:
    inner.makepyfile(test_inner=INNER_TESTS.replace("    pass", "    assert False", 1))
    fake = FakeVm(inner.path / "run", wait_for_stop=True)
    monkeypatch.setattr(vm, "run", fake)
    result = inner.runpytest_inprocess("-x", "-p", "no:cacheprovider", "-p", "no:hypothesispytest")
    assert fake.started.is_set() and fake.stopped  # -x ended the session: the VM was told to stop
    result.stdout.fnmatch_lines(["*QEMU VM: stopped, the session ended before its tests were reached*"])


def test_background_queues_progress_until_waited_for_and_hands_back_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    release = threading.Event()

    def run(job: str, progress: Any, **kwargs: Any) -> vm.VmRun:
        progress("one")
        assert release.wait(BOUND_S)
        progress("two")
        raise vm.VmUnavailable("no kernel")

    monkeypatch.setattr(vm, "run", run)
    said: list[str] = []
    bg = plugin.VmInBackground("job").start()
    release.set()
    with pytest.raises(vm.VmUnavailable, match="no kernel"):
        bg.wait(said.append)
    assert said == ["one", "two"]


def test_stop_kills_the_vm_process(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``vm.run(stop=…)`` kills QEMU (here ``sleep``, which would run a minute) at its next check."""
    monkeypatch.setenv("HMAN_VCAN_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(vm, "qemu_command", lambda vm_dir, xfer: ["sleep", "60"])
    stop = threading.Event()
    stop.set()
    with pytest.raises(vm.VmUnavailable, match="the pytest session ended"):  # not "QEMU exited …"
        vm.run("job", lambda line: None, vm_dir=tmp_path, stop=stop)


def test_the_timeout_of_a_vm_in_the_background_counts_from_the_end_of_the_host_tests(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A 0.1 s timeout does not fire while ``counting_from`` says the host's tests still run
    (None), only after it gives a start: the VM never has less time after the host tests than
    one started then. The stand-in for QEMU says vcan0 is up, then prints a line every 0.1 s."""
    monkeypatch.setenv("HMAN_VCAN_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("HMAN_VCAN_VM_TIMEOUT", "0.1")
    guest = f"echo '{vm.MARK}stage vcan vcan0 up'; while :; do echo tick; sleep 0.1; done"
    monkeypatch.setattr(vm, "qemu_command", lambda vm_dir, xfer: ["bash", "-c", guest])
    asked: list[float | None] = []

    def counting_from() -> float | None:  # the host's tests end at the 6th check
        asked.append(None if len(asked) < 5 else asked[5] if len(asked) > 5 else time.monotonic())
        return asked[-1]

    result = vm.run("job", lambda line: None, vm_dir=tmp_path, counting_from=counting_from)
    assert "VM killed after the 0 s timeout (counted from the end of the other tests)" in result.problem
    assert asked[:5] == [None] * 5 and len(asked) >= 7  # ran on through the Nones, then timed out
