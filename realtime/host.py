"""The host's side of the preflight (``hman check --json``): what the loop's real-time set-up
needs from this PC and what the CAN interface is set to.

Read from the kernel's own interfaces, each where it exists: ``resource.getrlimit``
(RLIMIT_RTPRIO, RLIMIT_MEMLOCK), ``/sys/devices/system/cpu/isolated``, ``/sys/kernel/realtime``
(1 on PREEMPT_RT), ``uname -v`` (PREEMPT_RT / PREEMPT / PREEMPT_DYNAMIC) with ``/proc/cmdline``
(``preempt=``), ``/sys/class/net/IF/tx_queue_len`` and ``ip -details -statistics link show IF``
(iproute2's ``can state … (berr-counter tx N rx N) restart-ms N`` and ``bitrate N`` lines).
"""

from __future__ import annotations

import os
import re
import resource
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hman_driver.config import HManConfig
from hman_driver.preflight import Preflight

#: this project's choice, not a standard: the kernel's default for a CAN interface is 10 frames,
#: and a full queue refuses a send with ENOBUFS (a burst of set-up SDOs plus the cycle's frames)
MIN_TXQUEUELEN = 100


@dataclass
class HostView:
    """Where the host's facts are read from (a test points these at files it wrote)."""

    root: Path = Path("/")
    uname_v: str | None = None
    ip_details: str | None = None  # `ip -details -statistics link show IF`; None: run it
    rtprio: tuple[int, int] | None = None  # (soft, hard); None: getrlimit
    memlock: tuple[int, int] | None = None
    euid: int | None = None

    def read(self, rel: str) -> str | None:
        try:
            return (self.root / rel).read_text().strip()
        except OSError:
            return None


def parse_cpu_list(text: str) -> set[int]:
    """A kernel CPU list (``1,3-5``) as a set."""
    cpus: set[int] = set()
    for part in filter(None, (p.strip() for p in text.split(","))):
        lo, _, hi = part.partition("-")
        cpus.update(range(int(lo), int(hi or lo) + 1))
    return cpus


def preemption(view: HostView) -> str:
    """``PREEMPT_RT``, ``full``, ``dynamic:<mode>`` or ``none/voluntary``."""
    if view.read("sys/kernel/realtime") == "1":
        return "PREEMPT_RT"
    v = view.uname_v if view.uname_v is not None else os.uname().version
    if "PREEMPT_RT" in v:
        return "PREEMPT_RT"
    if "PREEMPT_DYNAMIC" in v:
        m = re.search(r"\bpreempt=(\w+)", view.read("proc/cmdline") or "")
        return f"dynamic:{m.group(1) if m else 'default'}"
    if re.search(r"\bPREEMPT\b", v):
        return "full"
    return "none/voluntary"


def parse_ip_details(text: str) -> dict[str, Any]:
    """The CAN fields of ``ip -details -statistics link show``."""
    out: dict[str, Any] = {}
    if m := re.search(r"<([^>]*)>", text):
        out["up"] = "UP" in m.group(1).split(",")
    if m := re.search(r"\bqlen (\d+)", text):
        out["txqueuelen"] = int(m.group(1))
    if m := re.search(r"can (?:<[^>]*> )?state (\S+)", text):
        out["state"] = m.group(1)
    if m := re.search(r"berr-counter tx (\d+) rx (\d+)", text):
        out["tx_errors"], out["rx_errors"] = int(m.group(1)), int(m.group(2))
    if m := re.search(r"restart-ms (\d+)", text):
        out["restart_ms"] = int(m.group(1))
    if m := re.search(r"\bbitrate (\d+)", text):
        out["bitrate"] = int(m.group(1))
    return out


def _ip_details(channel: str) -> str | None:
    ip = shutil.which("ip")
    if ip is None:
        return None
    try:
        r = subprocess.run(
            [ip, "-details", "-statistics", "link", "show", channel],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout if r.returncode == 0 else None


def _limit(v: int) -> int | str:
    return "unlimited" if v == resource.RLIM_INFINITY else v


def check_host(cfg: HManConfig, pf: Preflight, strict: bool, view: HostView | None = None) -> None:
    """Fill ``pf.host``; with ``strict`` (a real robot) what the loop lacks is a problem."""
    view = view or HostView()
    loop = cfg.loop
    euid = os.geteuid() if view.euid is None else view.euid
    rtprio = view.rtprio or resource.getrlimit(resource.RLIMIT_RTPRIO)
    memlock = view.memlock or resource.getrlimit(resource.RLIMIT_MEMLOCK)
    isolated = parse_cpu_list(view.read("sys/devices/system/cpu/isolated") or "")
    model = preemption(view)
    pf.host = {
        "root": euid == 0,
        "rtprio_limit": _limit(rtprio[0]),
        "memlock_limit": _limit(memlock[0]),
        "isolated_cpus": sorted(isolated),
        "loop_cpu": loop.cpu,
        "preemption": model,
    }

    def need(what: str, fix: str) -> None:
        if strict:
            pf.add(what, fix, "host")

    if euid != 0 and rtprio[0] != resource.RLIM_INFINITY and rtprio[0] < loop.realtime_priority:
        need(
            f"host: rtprio limit {rtprio[0]} is below loop.realtime_priority = {loop.realtime_priority}",
            "add '@realtime - rtprio 95' to /etc/security/limits.d/hman.conf, put the user in group "
            "realtime, log in again (docs/deploy.md)",
        )
    if loop.lock_memory and euid != 0 and memlock[0] != resource.RLIM_INFINITY:
        need(
            f"host: memlock limit {memlock[0]} B is not unlimited (loop.lock_memory is true)",
            "add '@realtime - memlock unlimited' to /etc/security/limits.d/hman.conf and log in again",
        )
    if loop.cpu is not None and loop.cpu not in isolated:
        need(
            f"host: loop.cpu = {loop.cpu} is not isolated (isolated: {sorted(isolated) or 'none'})",
            f"boot with isolcpus={loop.cpu} nohz_full={loop.cpu} and move IRQs off it (docs/deploy.md)",
        )
    if model not in ("PREEMPT_RT", "full", "dynamic:full"):
        need(
            f"host: kernel preemption is {model}",
            "use a PREEMPT_RT (linux-image-rt-*) or lowlatency kernel, or boot with preempt=full",
        )


def check_can_interface(
    cfg: HManConfig, channel: str, pf: Preflight, strict: bool, view: HostView | None = None
) -> None:
    """``pf.bus`` gets the interface's state, counters, bit rate, restart-ms and txqueuelen."""
    view = view or HostView()
    text = view.ip_details if view.ip_details is not None else _ip_details(channel)
    info = parse_ip_details(text) if text else {}
    qlen = view.read(f"sys/class/net/{channel}/tx_queue_len")
    if qlen is not None and qlen.isdigit():
        info["txqueuelen"] = int(qlen)
    pf.bus["interface"] = {"channel": channel, **info}
    if not strict:
        return
    if not text:
        pf.add(
            f"bus: no interface {channel} (or no `ip` to read it)",
            f"sudo ip link set {channel} up type can bitrate {cfg.can.bitrate_bit_per_s} restart-ms 100",
            "bus",
        )
        return
    if not info.get("up", False):
        pf.add(
            f"bus: {channel} is down",
            f"sudo ip link set {channel} up type can bitrate {cfg.can.bitrate_bit_per_s} restart-ms 100",
            "bus",
        )
    if "bitrate" in info and info["bitrate"] != cfg.can.bitrate_bit_per_s:
        pf.add(
            f"bus: {channel} runs at {info['bitrate']} bit/s, can.bitrate_bit_per_s is {cfg.can.bitrate_bit_per_s}",
            f"sudo ip link set {channel} down; sudo ip link set {channel} up type can bitrate {cfg.can.bitrate_bit_per_s} restart-ms 100",
            "bus",
        )
    state = info.get("state")
    if state is not None and state != "ERROR-ACTIVE":
        pf.add(
            f"bus: {channel} is {state} (tx errors {info.get('tx_errors', '?')}, rx errors {info.get('rx_errors', '?')})",
            "check termination (120 Ω at both ends), wiring and that every node runs at the same bit rate; "
            "watch candump; a bus-off interface restarts after restart-ms",
            "bus",
        )
    if info.get("restart_ms", None) == 0:
        pf.add(
            f"bus: {channel} restart-ms is 0: after a bus-off it stays off until restarted by hand",
            f"sudo ip link set {channel} type can restart-ms 100 (with the interface down)",
            "bus",
        )
    if info.get("txqueuelen", MIN_TXQUEUELEN) < MIN_TXQUEUELEN:
        pf.add(
            f"bus: {channel} txqueuelen {info['txqueuelen']} is below {MIN_TXQUEUELEN}",
            f"sudo ip link set {channel} txqueuelen 1000",
            "bus",
        )
