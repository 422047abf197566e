"""The recognise progress: a bar with an ETA on a TTY, a line every N seconds elsewhere."""

from __future__ import annotations

import io

from realtime.cli.progress import Progress, eta_s


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_eta_is_the_mean_rate_so_far() -> None:
    assert eta_s(0, 10, 5.0) is None
    assert eta_s(2, 10, 4.0) == 16.0  # 2 s each, 8 left
    assert eta_s(10, 10, 4.0) == 0.0


def test_not_a_tty_prints_a_line_at_the_start_every_n_seconds_and_once_at_the_end() -> None:
    clock, out = Clock(), io.StringIO()
    p = Progress("hman recognise:", "decoded", stream=out, every_s=10.0, tty=False, clock=clock)
    p.update(0, 4, " files")
    for k, t in ((1, 3.0), (2, 11.0), (3, 12.0)):
        clock.t = 100.0 + t
        p.update(k, 4, " files")
    clock.t = 130.0
    p.update(4, 4, " files")
    p.update(4, 4, " files")
    assert out.getvalue().splitlines() == [
        "hman recognise: decoded 0/4 files, 0 s",
        "hman recognise: decoded 2/4 files, 11 s, ETA 11 s",
        "hman recognise: decoded 4/4 files, 30 s",
    ]


def test_a_tty_gets_a_bar_redrawn_in_place() -> None:
    clock, out = Clock(), io.StringIO()
    p = Progress("x:", "repetitions", stream=out, tty=True, clock=clock)
    clock.t = 110.0
    p.update(1, 4)
    text = out.getvalue()
    assert text.startswith("\r[#######.....................] x: repetitions 1/4, 10 s, ETA 30 s")
    assert "\n" not in text
    clock.t = 140.0
    p.update(4, 4)
    assert out.getvalue().endswith("x: repetitions 4/4, 40 s\x1b[K\n")
