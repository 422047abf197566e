"""The loop's handle on the recorder process: spawn it, wait for it, read its report.

``python -m recognition.recording.process`` in a fresh interpreter (nothing of the loop's process — bus,
emulator threads, ``__main__`` — is copied or re-run), with the hand-off pipe's read end and a
status pipe passed as file descriptors. The status pipe carries one JSON line when the process
is ready (or could not create the file) and one with its report when the file is finished.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

PIPE_SIZE = 1 << 20  # ≈ 1.5 s of records at 1 kHz in the kernel before the loop's backlog is used
PACKAGE_ROOT = Path(__file__).resolve().parents[1]  # the folder holding the recording package


class RecorderError(RuntimeError):
    """The recorder process could not start or create the file."""


class RecorderProcess:
    """One recorder process; :attr:`fd` is the write end of its hand-off pipe (non-blocking)."""

    def __init__(self, path: Path, options: Mapping[str, Any], *, big_pipe: bool) -> None:
        r, w = os.pipe()
        sr, sw = os.pipe()
        env = dict(os.environ)
        # the child imports this package however the parent found it (checkout or install)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(PACKAGE_ROOT), env.get("PYTHONPATH", "")) if p)
        cmd = [sys.executable, "-m", "recognition.recording.process", "--data-fd", str(r), "--status-fd", str(sw)]
        cmd += ["--path", str(path), "--options", json.dumps(dict(options))]
        try:
            self.proc = subprocess.Popen(cmd, pass_fds=(r, sw), env=env, stdin=subprocess.DEVNULL)
        finally:
            os.close(r)
            os.close(sw)
        self.fd, self.status_fd = w, sr
        self._status_buf = b""
        os.set_blocking(self.fd, False)
        self.pipe_size = 65536
        # A large pipe absorbs recorder stalls without touching the loop. With back-pressure
        # (blocking) it would only add lag: what sits in the pipe is lost on a SIGKILL.
        if big_pipe:
            with contextlib.suppress(AttributeError, OSError):
                import fcntl

                fcntl.fcntl(self.fd, fcntl.F_SETPIPE_SZ, PIPE_SIZE)
                self.pipe_size = fcntl.fcntl(self.fd, fcntl.F_GETPIPE_SZ)

    def status_line(self, timeout: float) -> dict[str, Any] | None:
        """The recorder's next JSON status line, or None on timeout / end of file."""
        if self.status_fd < 0:
            return None
        deadline = time.monotonic() + timeout
        while b"\n" not in self._status_buf:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self.status_fd], [], [], left)[0]:
                return None
            chunk = os.read(self.status_fd, 65536)
            if not chunk:
                return None
            self._status_buf += chunk
        line, _, self._status_buf = self._status_buf.partition(b"\n")
        return json.loads(line)

    def wait_ready(self, timeout: float) -> dict[str, Any]:
        """The ready line; RecorderError if the process failed or did not start in time."""
        msg = self.status_line(timeout)
        if msg is None:
            code = self.proc.poll()
            self.kill()
            if code is not None:
                raise RecorderError(f"recorder process exited at start (exit code {code})")
            raise RecorderError(f"recorder process did not start within {timeout:.0f} s")
        if not msg.get("ready"):
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(5)
            raise RecorderError(msg.get("error", "recorder process failed"))
        return msg

    def close_pipe(self) -> None:
        """End of the hand-off stream: the recorder finishes the file."""
        if self.fd >= 0:
            with contextlib.suppress(OSError):
                os.close(self.fd)
            self.fd = -1

    def wait_report(self, timeout: float) -> tuple[dict[str, Any] | None, str]:
        """(the final report line, "") or (None, why not); the process is reaped either way."""
        msg = self.status_line(timeout)
        why = ""
        if msg is None:
            code = self.proc.poll()
            why = (
                f"recorder did not finish within {timeout:.0f} s"
                if code is None
                else f"recorder process exited without a report (exit code {code})"
            )
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
        if self.status_fd >= 0:
            os.close(self.status_fd)
            self.status_fd = -1
        return msg, why

    def kill(self) -> None:
        self.close_pipe()
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
