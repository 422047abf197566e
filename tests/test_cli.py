"""The ``hman`` command line: each command is found (modules imported only for the command that
runs), bad input exits with a message naming it, and ``hman check --enable`` on the built-in emulator
brings both drives up and reports what it configured."""

from __future__ import annotations

import subprocess
import sys

import pytest

from realtime.cli import COMMANDS, build_parser, command_of, main


def test_every_command_is_in_the_full_parser() -> None:
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert set(sub.choices) == set(COMMANDS)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("argv", "command"),
    [
        (["run", "--object", "sponge"], "run"),
        (["-v", "sim", "--channel", "vcan0"], "sim"),
        (["--verbose", "inspect", "f.mcap"], "inspect"),
        (["nonsense"], None),
        (["--", "run"], None),
        ([], None),
    ],
)
def test_command_of_finds_the_first_word(argv: list[str], command: str | None) -> None:
    assert command_of(argv) == command


def test_a_command_imports_only_its_own_module() -> None:
    """`hman sim` must not pay for `hman campaign` or the recognition code (seconds each in the
    vcan tests' VM): checked in a fresh interpreter."""
    code = (
        "import sys; from realtime.cli import build_parser; build_parser('sim'); "
        "print(sorted(m for m in sys.modules if m.startswith(('realtime.cli.', 'recognition', 'sklearn'))))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "realtime.cli.sim_cmd" in out
    for heavy in ("campaign_cmd", "recognise_cmd", "bench_cmd", "'recognition", "sklearn"):
        assert heavy not in out, out


def test_the_emulator_does_not_import_scipy() -> None:
    """The plant's one root (Hunt–Crossley x, once per object) is solved without scipy.optimize,
    whose import is most of an `hman sim` start (physics/contact.py says why)."""
    code = (
        "import sys, sim_backend; from sim_backend.physics import hunt_crossley_x; hunt_crossley_x(0.3); "
        "print(sorted(m for m in sys.modules if m.startswith('scipy')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out


def test_unknown_command_exits_2_naming_the_choices(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["nonsense"]) == 2
    err = capsys.readouterr().err
    assert "nonsense" in err and "run" in err and "campaign" in err


def test_check_enable_on_the_built_in_emulator(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", "--enable", "--cycles", "50"]) == 0
    out = capsys.readouterr().out
    head, table = out.split("\n", 1)
    assert "this ENABLES both drives" in head
    assert table.count("OPERATION ENABLED") == 2
    assert "cycles: 50/50 complete" in out and "unknown ids 0, bad lengths 0" in out
    assert "heartbeat: all drives alive" in out
    assert "master heartbeat: 0x77F every 20 ms; the drives quick stop after 100 ms without it" in out
    assert out.rstrip().endswith("hman check: OK")
