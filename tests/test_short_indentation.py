"""A 1 s indentation identifies the object (issue: short-indentation transient).

Whole stack on the in-process emulator, flat out, as ``hman run --object sponge --actions
tap,indentation --indentation-s 1 --seed N``. The sponge straddles the indentation's force-mode
threshold (κ·2 cm vs 8 N): seed 0 draws κ 436 N/m (force mode), seed 1 κ 385 N/m (the paper's
position sine). Before, seed 0 ended κ̂ +18 %, d̂ +91 %: the emulator kept its force-mode landing
in the Hunt–Crossley impact law for 1.3 s, and the tap before it had collapsed P_θ on the impact's
force (docs/estimation.md, "Short indentations")."""

from __future__ import annotations

import argparse

import pytest

from realtime.cli.common import load
from realtime.cli.run_cmd import run_trial


def _errors(seed: int) -> tuple[float, float]:
    """(κ̂, d̂) relative errors of a tap + 1 s indentation on the sponge with emulator seed ``seed``."""
    args = argparse.Namespace(
        config=None, interface=None, channel=None, object="sponge", seed=seed, trial=0,
        pace="flat-out", no_record=True, record=None, progress=None,
    )  # fmt: skip
    cfg = load(args, {"actions": {"indentation": {"duration_s": 1.0}}})
    done = run_trial(args, cfg, ["tap", "indentation"], say=None)
    assert done.result.completed, done.result.reason
    est, truth = done.result.estimates, done.truth
    assert truth is not None
    return tuple(est[k] / truth[k] - 1.0 for k in ("stiffness", "viscosity"))  # type: ignore[return-value]


@pytest.mark.parametrize(
    ("seed", "kappa_tol", "d_tol"),
    [
        (0, 0.025, 0.05),  # force mode: measured −1.1 %, −2.4 % (before: +18 %, +91 %)
        (1, 0.005, 0.01),  # position mode: measured −0.06 %, −0.20 % (before: −0.06 %, +2.9 %)
    ],
)
def test_one_second_indentation_lands_on_the_object(seed: int, kappa_tol: float, d_tol: float) -> None:
    k_err, d_err = _errors(seed)
    assert abs(k_err) < kappa_tol
    assert abs(d_err) < d_tol
