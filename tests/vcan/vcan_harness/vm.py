"""Prepare and run the vcan QEMU VM: one boot, one job script, results back through a 9p share.

The guest is Debian's stock kernel plus a busybox initramfs (``vm/init.sh``) that mounts the
host's root read-only with a tmpfs overlay, chroots into it, creates vcan0 and runs ``job.sh``
from the read-write share ``hmanxfer`` (a fresh folder on the host per run). Progress markers
(``hman-vcan: ...``) arrive on the serial console, which QEMU connects to our stdout pipe.
"""

from __future__ import annotations

import math
import os
import queue
import re
import shlex
import shutil
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from vcan_harness import (
    CHANNEL,
    ENV_ACCEL,
    ENV_BOOT_TIMEOUT,
    ENV_CONSOLE,
    ENV_IN_VM,
    ENV_REPORT,
    ENV_SETUP_TIMEOUT,
    ENV_VM_CPUS,
    ENV_VM_DIR,
    ENV_VM_MEMORY,
    ENV_VM_TIMEOUT,
    FIX_VM,
    SETUP_SCRIPT,
    VCAN_TESTS_DIR,
    default_cache_dir,
    env_float,
)

Progress = Callable[[str], None]

XFER_IN_GUEST = "/hman-xfer"  # where init.sh mounts the results share inside the chroot
# The guest's TMPDIR, made by the job: a folder the host does not have, so it lives only in the
# overlay's tmpfs. Not the host's /tmp seen through the overlay: the host's own tests (run
# meanwhile) and other jobs change that while the VM runs, and an overlay's lower layer must not
# change under it (pytest's numbered tmp folders and their clean-up would meet there).
TMP_IN_GUEST = "/hman-vcan-tmp"
MARK = "hman-vcan: "
CONSOLE_TAIL = 60  # console lines kept for error reports
RUNS_KEPT = 5  # run folders (console.log, job.log, report) kept in the cache for debugging


class VmUnavailable(Exception):
    """The VM could not be prepared or booted: no test ran inside it."""

    def __init__(self, reason: str, details: str = "") -> None:
        super().__init__(reason)
        self.reason = reason
        self.details = details


@dataclass
class VmRun:
    """What came back from one VM run."""

    run_dir: Path
    seconds: float
    rc: int | None = None  # the job's exit code; None if it never finished
    problem: str = ""  # why the run did not finish cleanly ('' if it did)
    cpu_s: float | None = None  # QEMU's CPU seconds (all vCPU threads), None where unknown
    console_tail: list[str] = field(default_factory=list)

    @property
    def report_path(self) -> Path:
        return self.run_dir / "xfer" / "report.jsonl"

    @property
    def job_log(self) -> Path:
        return self.run_dir / "xfer" / "job.log"


# ------------------------------------------------------------------ preparing the image


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time so far of process ``pid`` and all its threads (Linux /proc), or None."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _sample_cpu(pid: int, into: list[float]) -> None:
    used = cpu_seconds(pid)
    if used is not None:
        into[:] = [used]


def _stream(
    cmd: Sequence[str],
    timeout: float,
    on_line: Callable[[str], bool | None],
    tick: Callable[[], bool] | None = None,
    cpu: list[float] | None = None,
) -> tuple[int | None, bool]:
    """Run ``cmd``, hand each output line to ``on_line`` as it comes, kill it after ``timeout``.

    ``on_line`` (per line) or ``tick`` (about once a second) may return True to stop early: the
    process is killed. Returns (exit code, or None if killed; timed_out). A reader thread keeps
    the waits bounded even when the child prints nothing. ``cpu``, if given, receives the
    child's CPU seconds, sampled about once a second (the last sample is within ~1 s of its total).
    """
    proc = subprocess.Popen(
        list(cmd),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,  # Ctrl-C in the terminal should reach pytest, not QEMU first
    )
    lines: queue.Queue[str | None] = queue.Queue()

    def reader() -> None:
        assert proc.stdout is not None
        for raw in proc.stdout:
            lines.put(raw.decode("utf-8", "replace").rstrip("\r\n").replace("\r", ""))
        lines.put(None)

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    deadline = time.monotonic() + timeout
    next_sample = time.monotonic()
    stopped = timed_out = eof = False
    try:
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                timed_out = True
                break
            if cpu is not None and time.monotonic() >= next_sample:
                _sample_cpu(proc.pid, cpu)
                next_sample = time.monotonic() + 1.0
            try:
                line = lines.get(timeout=min(remaining, 1.0))
            except queue.Empty:
                if tick is not None and tick():
                    stopped = True
                    break
                continue
            if line is None:
                eof = True
                break
            if on_line(line) or (tick is not None and tick()):
                stopped = True
                break
    finally:
        # Timeout, early stop, Ctrl-C or an error in a callback: never leave the child running.
        # After EOF the child is exiting on its own; give it a moment before killing it.
        if cpu is not None:
            _sample_cpu(proc.pid, cpu)  # a zombie's /proc entry still holds its totals
        if not eof and proc.poll() is None:
            proc.kill()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        thread.join(timeout=5)
    return (None if (timed_out or stopped) else proc.returncode), timed_out


def prepare(progress: Progress) -> Path:
    """Return a folder holding ``vmlinuz`` and ``initramfs.cpio.gz``, running setup_vm.sh if needed."""
    override = os.environ.get(ENV_VM_DIR)
    if override:
        vm_dir = Path(override)
        progress(f"using {ENV_VM_DIR}={vm_dir}")
    else:
        timeout = env_float(ENV_SETUP_TIMEOUT, 200)
        progress(f"preparing the VM image: {SETUP_SCRIPT.name} (cache {default_cache_dir()})")
        out: deque[str] = deque(maxlen=CONSOLE_TAIL)
        found: list[str] = []

        def on_line(line: str) -> None:
            out.append(line)
            if line.startswith("HMAN_VCAN_VM_DIR="):
                found.append(line.split("=", 1)[1])
            elif line.startswith("[vcan-setup]"):
                progress(line)

        rc, timed_out = _stream(["bash", str(SETUP_SCRIPT)], timeout, on_line)
        if timed_out:
            raise VmUnavailable(f"{SETUP_SCRIPT.name} timed out after {timeout:.0f} s", "\n".join(out))
        if rc != 0 or not found:
            last = next((ln for ln in reversed(out) if "ERROR" in ln), out[-1] if out else "")
            last = last.replace("[vcan-setup] ERROR: ", "")
            raise VmUnavailable(f"{SETUP_SCRIPT.name} failed (exit {rc}): {last.strip()}", "\n".join(out))
        vm_dir = Path(found[-1])
    missing = [n for n in ("vmlinuz", "initramfs.cpio.gz") if not (vm_dir / n).is_file()]
    if missing:
        raise VmUnavailable(f"VM image folder {vm_dir} lacks {', '.join(missing)}")
    if shutil.which("qemu-system-x86_64") is None:
        raise VmUnavailable(f"qemu-system-x86_64 is not installed (run: {FIX_VM})")
    return vm_dir


# ------------------------------------------------------------------ the job script


# Variables passed from the host into the guest's environment, besides the ones the harness sets.
PASS_ENV = ("CI", "PYTHONHASHSEED", "TZ", "LANG", "LC_ALL")
PASS_ENV_PREFIXES = ("HYPOTHESIS_", "HMAN_")
HARNESS_ENV_PREFIX = "HMAN_VCAN_"  # control variables of this harness: never forwarded


def guest_env(python: str) -> dict[str, str]:
    """The environment the job runs with inside the guest (real absolute host paths).

    Bytecode writing stays on (even if the host turns it off): the guest's root is a tmpfs
    overlay, so the first interpreter that imports a module without a ``.pyc`` (the checkout's
    own, on a host that never writes them) leaves one there for all later ones, which saves
    each ``hman`` child ~1.5 s of compiling under TCG; nothing reaches the host."""
    env = {
        k: v
        for k, v in os.environ.items()
        if (k in PASS_ENV or k.startswith(PASS_ENV_PREFIXES)) and not k.startswith(HARNESS_ENV_PREFIX)
    }
    bindir = str(Path(python).parent)
    home = os.environ.get("HOME", "")
    pythonpath = [str(VCAN_TESTS_DIR), *filter(None, os.environ.get("PYTHONPATH", "").split(":"))]
    env.update(
        {
            "PATH": f"{bindir}:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
            "HOME": home if home.startswith("/") else "/root",
            "TMPDIR": TMP_IN_GUEST,
            "PYTHONUNBUFFERED": "1",
            "PYTHONPATH": ":".join(pythonpath),
            ENV_IN_VM: "1",
            ENV_REPORT: f"{XFER_IN_GUEST}/report.jsonl",
            ENV_CONSOLE: "/dev/console",
        }
    )
    env.setdefault("LANG", "C.UTF-8")
    return env


# The checkout's own code; the venv's site-packages were byte-compiled by pip at install time.
_SKIP_DIRS = re.compile(r"[/\\](\.venv|\.git|build|dist|recordings|node_modules)([/\\]|$)")


def precompile(root: Path) -> bool:
    """Byte-compile the checkout's modules on the host (``__pycache__`` next to them, about a
    second) before the guest boots. The guest sees the checkout through its overlay; without this
    its first process compiles every module of the stack under TCG, 10-40x slower than here (and
    CI's clean clone has no ``.pyc`` at all). Timestamp-checked, so an edited file is recompiled
    as usual. False if some file did not compile (the guest then reports the error itself)."""
    import compileall

    return bool(compileall.compile_dir(str(root), quiet=1, workers=0, rx=_SKIP_DIRS))


def job_script(cwd: Path, argv: Sequence[str], env: dict[str, str], label: str) -> str:
    """A bash script that runs ``argv`` in ``cwd`` in the guest, output to job.log, rc to rc."""
    exports = "\n".join(f"export {k}={shlex.quote(v)}" for k, v in sorted(env.items()))
    cmd = " ".join(shlex.quote(a) for a in argv)
    return f"""#!/bin/bash
# Written by tests/vcan/vcan_harness/vm.py; runs inside the vcan VM's chroot.
{exports}
mkdir -p "$TMPDIR" || {{ echo 3 > {XFER_IN_GUEST}/rc; exit 3; }}
cd {shlex.quote(str(cwd))} || {{ echo 3 > {XFER_IN_GUEST}/rc; exit 3; }}
echo "{MARK}stage job {label}"
{cmd} > {XFER_IN_GUEST}/job.log 2>&1
rc=$?
echo "$rc" > {XFER_IN_GUEST}/rc
exit "$rc"
"""


def pytest_argv(
    python: str, rootdir: Path, inifile: Path | None, nodeids: Iterable[str], extra: Sequence[str]
) -> list[str]:
    """The inner pytest command line: same rootdir and ini file, native vcan, our reporter."""
    argv = [python, "-m", "pytest", "-p", "vcan_harness.report", "-p", "no:cacheprovider"]
    argv += ["--rootdir", str(rootdir), "--color=no"]
    if inifile is not None:
        argv += ["-c", str(inifile)]
    argv += [*extra, "--", *nodeids]
    return argv


# ------------------------------------------------------------------ running the VM


def _new_run_dir() -> Path:
    runs = default_cache_dir() / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    old = sorted(p for p in runs.iterdir() if p.is_dir())
    for stale in old[: max(0, len(old) - (RUNS_KEPT - 1))]:
        shutil.rmtree(stale, ignore_errors=True)
    run_dir = runs / f"{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"
    (run_dir / "xfer").mkdir(parents=True)
    return run_dir


def qemu_command(vm_dir: Path, xfer: Path) -> list[str]:
    """QEMU command line; TCG because KVM guests hang on the CI machines (docs/vcan-testing.md)."""
    accel = os.environ.get(ENV_ACCEL, "tcg")
    mem = int(env_float(ENV_VM_MEMORY, 2048))
    cpus = int(env_float(ENV_VM_CPUS, 2))
    esc = str(xfer).replace(",", ",,")  # QEMU option syntax doubles commas in values
    return [
        "qemu-system-x86_64",
        "-accel", accel,
        "-cpu", "max",  # without it numpy & co. die with SIGILL under TCG
        "-smp", str(cpus),
        "-m", str(mem),
        "-nodefaults", "-no-user-config", "-no-reboot",
        "-display", "none", "-monitor", "none", "-serial", "stdio",
        "-kernel", str(vm_dir / "vmlinuz"),
        "-initrd", str(vm_dir / "initramfs.cpio.gz"),
        # Not "quiet": the kernel's own boot messages are what explains a guest that hangs.
        "-append", "console=ttyS0 panic=-1 mitigations=off",
        "-virtfs",
        "local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap",
        "-virtfs", f"local,path={esc},mount_tag=hmanxfer,security_model=none",
    ]  # fmt: skip


def run(
    job: str,
    progress: Progress,
    vm_dir: Path | None = None,
    stop: threading.Event | None = None,
    counting_from: Callable[[], float | None] | None = None,
) -> VmRun:
    """Boot the VM once, run ``job`` (a bash script) in it, and return what came back.

    Raises VmUnavailable when the guest never got as far as running the job (setup, QEMU or
    boot failure, or no vcan0 in the guest). Once the job has started, problems (timeout,
    crash) are reported in ``VmRun.problem`` with whatever partial results exist. Setting
    ``stop`` (checked about once a second) kills QEMU: the session that wanted the results ended.
    ``counting_from`` (a VM in the background) gives the ``time.monotonic()`` from which the
    run's timeout counts, None while it does not count yet (the host's other tests still run).
    """
    vm_dir = vm_dir or prepare(progress)
    run_dir = _new_run_dir()
    xfer = run_dir / "xfer"
    (xfer / "job.sh").write_text(job)
    # 560 s: all vcan tests (emulator + stack as processes, a trial) need ~3 min of TCG on an
    # idle 2-core machine, up to twice that on a busy one; with set-up the vcan part stays
    # under CI's 10 min (docs/vcan-testing.md). A VM in the background shares the machine with
    # the host's tests meanwhile: its 560 s count from their end, so it never has less time
    # after them than a VM started then had.
    timeout = env_float(ENV_VM_TIMEOUT, 560)
    since = "" if counting_from is None else " (counted from the end of the other tests)"
    boot_timeout = min(env_float(ENV_BOOT_TIMEOUT, 180), timeout)
    cmd = qemu_command(vm_dir, xfer)
    (run_dir / "qemu-cmd.txt").write_text(shlex.join(cmd) + "\n")

    tail: deque[str] = deque(maxlen=CONSOLE_TAIL)
    console = (run_dir / "console.log").open("w", encoding="utf-8")
    started = time.monotonic()
    state = {"job": False, "fail": "", "last_test": "", "timed_out": False}
    cpu: list[float] = []

    def stamp() -> str:
        return f"+{time.monotonic() - started:5.1f}s"

    def on_line(line: str) -> bool:
        console.write(line + "\n")
        console.flush()
        tail.append(line)
        if not line.startswith(MARK):
            if "Kernel panic" in line:
                state["fail"] = state["fail"] or line.strip()
            return False
        what, _, rest = line[len(MARK) :].partition(" ")
        if what == "stage":
            progress(f"{stamp()} {rest}")
            if rest.startswith("vcan"):
                state["job"] = True
        elif what == "FAIL":
            state["fail"] = f"guest init failed: {rest}"
            progress(f"{stamp()} FAIL {rest}")
        elif what == "test-start":
            state["last_test"] = rest
        elif what.startswith("test-"):
            progress(f"{stamp()} {what[5:]:>7} {rest}")
        elif what == "collected":
            progress(f"{stamp()} inner pytest collected {rest}, running")
        elif what == "pytest-exit":
            progress(f"{stamp()} inner pytest exit status {rest}")
        return False

    def watchdog() -> bool:
        if stop is not None and stop.is_set():
            state["fail"] = "stopped: the pytest session ended before the VM finished"
            return True
        begun = started if counting_from is None else counting_from()
        if begun is not None and time.monotonic() - max(begun, started) > timeout:
            state["timed_out"] = True
            return True
        # A guest that hangs while booting (as KVM guests do here) prints nothing: stop it early.
        if not state["job"] and time.monotonic() - started > boot_timeout:
            state["fail"] = f"guest did not get vcan0 up within {boot_timeout:.0f} s"
            return True
        return False

    accel = os.environ.get(ENV_ACCEL, "tcg")
    progress(f"booting QEMU ({accel}, {cpus_mem()}), timeout {timeout:.0f} s{since}; logs in {run_dir}")
    try:
        try:
            _stream(cmd, math.inf, on_line, watchdog, cpu)  # the watchdog keeps the time
        except OSError as exc:
            raise VmUnavailable(f"could not start QEMU: {exc}") from exc
    finally:
        console.close()
    seconds = time.monotonic() - started
    timed_out = bool(state["timed_out"])
    result = VmRun(run_dir=run_dir, seconds=seconds, console_tail=list(tail), cpu_s=cpu[0] if cpu else None)
    rc_file = xfer / "rc"
    if rc_file.is_file():
        try:
            result.rc = int(rc_file.read_text().strip())
        except ValueError:
            result.rc = None
    if not state["job"]:
        why = state["fail"] or (
            f"VM timed out after {timeout:.0f} s before vcan0 was up"
            if timed_out
            else "QEMU exited before the guest had vcan0 up"
        )
        raise VmUnavailable(why, _tail_text(result.console_tail, run_dir))
    if result.rc is None:
        during = f" while running {state['last_test']}" if state["last_test"] else ""
        if timed_out:
            result.problem = f"VM killed after the {timeout:.0f} s timeout{since}{during}"
        else:
            result.problem = state["fail"] or f"VM stopped before the job finished{during}"
    used = f", QEMU used {result.cpu_s:.0f} s of CPU" if result.cpu_s is not None else ""
    progress(f"{stamp()} VM finished: {'rc=' + str(result.rc) if result.rc is not None else result.problem}{used}")
    return result


def cpus_mem() -> str:
    """Human summary of the VM size, for progress lines."""
    return f"{int(env_float(ENV_VM_CPUS, 2))} CPUs, {int(env_float(ENV_VM_MEMORY, 2048))} MiB"


def _tail_text(lines: Sequence[str], run_dir: Path) -> str:
    body = "\n".join(lines[-CONSOLE_TAIL:]) or "(no console output)"
    return f"console tail (full log: {run_dir / 'console.log'}):\n{body}"


def describe_problem(result: VmRun) -> str:
    """Problem, console tail and job.log tail, for failure reports."""
    parts = [result.problem or f"inner pytest exited with {result.rc}"]
    parts.append(_tail_text(result.console_tail, result.run_dir))
    if result.job_log.is_file():
        log = result.job_log.read_text(errors="replace").splitlines()[-40:]
        parts.append(f"inner pytest output tail ({result.job_log}):\n" + "\n".join(log))
    return "\n\n".join(parts)


def main(argv: Sequence[str] | None = None) -> int:
    """``python tests/vcan/vm/run_in_vm.py CMD...``: run a shell command in the VM (debug aid)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in {"-h", "--help"}:
        print(
            "usage: run_in_vm.py CMD [ARG...]\n"
            f"Boots the vcan VM ({CHANNEL} up), runs CMD in the current directory inside it and "
            "prints its output."
        )
        return 0 if args else 2

    def progress(msg: str) -> None:
        print(f"[vcan-vm] {msg}", file=sys.stderr, flush=True)

    env = guest_env(sys.executable)
    job = job_script(Path.cwd(), args, env, label=shlex.join(args))
    try:
        result = run(job, progress)
    except VmUnavailable as exc:
        print(f"[vcan-vm] VM unavailable: {exc.reason}\n{exc.details}", file=sys.stderr)
        return 3
    if result.job_log.is_file():
        sys.stdout.write(result.job_log.read_text(errors="replace"))
    if result.rc is None:
        print(f"[vcan-vm] {describe_problem(result)}", file=sys.stderr)
        return 3
    return result.rc


__all__ = [
    "VmRun",
    "VmUnavailable",
    "describe_problem",
    "guest_env",
    "job_script",
    "main",
    "prepare",
    "pytest_argv",
    "run",
]
