"""A trial's closing estimates: the mean of a DEKF trace over the end of an action's window.

The loop's summary (``realtime.trial.summarize``) and recognition's MP features (recomputed from
the recording) both take them here, so the two cannot drift apart.
"""

from __future__ import annotations

import math

import numpy as np

#: κ̂, d̂ (and F̂0) over the last 2 s of the indentation: the paper's "last 2 s of interaction".
INDENTATION_LAST_S = 2.0
#: μ̂ over the last 1 s of the sliding.
SLIDING_LAST_S = 1.0


def window_mean(t: np.ndarray, v: np.ndarray, t0: float, t1: float, last_s: float) -> float:
    """Mean of ``v`` over the samples with ``t`` in the last ``last_s`` s (at most half) of
    [t0, t1], ends included; NaN if there is none."""
    span = min(last_s, 0.5 * (t1 - t0))
    sel = (t >= t1 - span) & (t <= t1)
    vals = v[sel]
    return float(vals.mean()) if vals.size else math.nan
