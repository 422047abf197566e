"""docs/deploy.md: every ``hman`` command of its ```sh blocks runs on the built-in emulator and
exits 0; every other line is one of the system tools the guide is about (not run here)."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from realtime.cli import main

REPO = Path(__file__).resolve().parents[1]
GUIDE = REPO / "docs" / "deploy.md"
SYSTEM_TOOLS = {"sudo", "ip", "candump", "cat", "echo"}
ROBOT_BUS = ["--interface", "socketcan", "--channel", "can0"]


def guide_commands() -> list[list[str]]:
    blocks = re.findall(r"```sh\n(.*?)```", GUIDE.read_text(encoding="utf-8"), re.S)
    return [shlex.split(line) for b in blocks for line in b.splitlines() if line.strip()]


def on_the_emulator(argv: list[str], tmp: Path) -> list[str]:
    """The guide's command as the test runs it: the built-in emulator instead of can0, flat out,
    a short loop benchmark, recordings in ``tmp``."""
    out = []
    i = 0
    while i < len(argv):
        if argv[i : i + 4] == ROBOT_BUS:
            i += 4
            continue
        a = argv[i]
        out.append(str(tmp / a.removeprefix("recordings/")) if a.startswith("recordings/") else a)
        i += 1
    if out[0] == "bench" and "--duration" in out:
        out[out.index("--duration") + 1] = "1"
    if out[0] == "calibrate":  # something to touch, and no operator to confirm the move
        out += ["--object", "sponge", "--pace", "flat-out", "--yes"]
    if out[0] in ("run", "session"):
        out += ["--pace", "flat-out", "--indentation-s", "1", "--sliding-s", "0.5"]
    return out


def test_the_guide_has_the_steps() -> None:
    cmds = [c for c in guide_commands() if c[0] == "hman"]
    firsts = {(c[1], "--dry-run" in c, "--preflight" in c or "--json" in c) for c in cmds}
    assert ("run", True, False) in firsts and ("check", False, True) in firsts
    assert {"session", "bench", "inspect", "recognise", "calibrate"} <= {c[1] for c in cmds}


def test_every_other_line_is_a_system_tool() -> None:
    others = [c for c in guide_commands() if c[0] != "hman"]
    assert others and all(c[0] in SYSTEM_TOOLS for c in others), others


def test_every_hman_command_of_the_guide_runs_on_the_emulator(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(REPO)  # the guide's paths (config/first-run.yaml) are the checkout's
    ran = 0
    for argv in guide_commands():
        if argv[0] != "hman":
            continue
        cmd = on_the_emulator(argv[1:], tmp_path)
        rc = main(cmd)
        captured = capsys.readouterr()
        assert rc == 0, f"{shlex.join(argv)} → {cmd}: exit {rc}\n{captured.out[-2000:]}\n{captured.err}"
        ran += 1
    assert ran >= 10
    assert (tmp_path / "session" / "session.json").is_file()
