"""The per-cycle record: one flat tuple of floats per cycle, declared once in RECORD below.

The loop appends one tuple per cycle (cheapest thing CPython can do); analysis and the recorder
turn the list into arrays afterwards."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

#: The names ``make_row`` takes: the cycle's values in ``Trial.run``.
ROW_INPUTS: tuple[str, ...] = (
    "t", "wall", "lateness", "compute", "st", "w", "xi", "origin", "theta", "pxi", "pth", "fh",
    "sp", "u", "out", "action", "contact", "healthy",
)  # fmt: skip

#: The loop record, the one declaration of it: (column, the expression over ROW_INPUTS that
#: fills it), in row order. COLUMNS are its names and ``make_row`` is compiled from it, so the
#: row the loop builds and the names the recorder, replay and analysis use cannot drift apart.
RECORD: tuple[tuple[str, str], ...] = (
    ("t", "t"),  # robot time (s)
    ("wall", "wall"),  # wall-clock time of the cycle's wake-up (s since the epoch)
    ("lateness", "lateness"),  # s
    ("compute", "compute"),  # s
    # measured finger position (m), velocity (m/s), contact force (N)
    ("x_n", "st.x_normal"),
    ("x_t", "st.x_tangential"),
    ("v_n", "st.v_normal"),
    ("v_t", "st.v_tangential"),
    ("f_n", "st.force_normal"),
    ("f_t", "st.force_tangential"),
    # raw wrench, sensor frame (NaN: no sample this cycle)
    ("fx", "w.fx if w is not None else nan"),
    ("fy", "w.fy if w is not None else nan"),
    ("fz", "w.fz if w is not None else nan"),
    ("tx", "w.tx if w is not None else nan"),
    ("ty", "w.ty if w is not None else nan"),
    ("tz", "w.tz if w is not None else nan"),
    # motor space
    ("q1", "st.q[0]"),
    ("q2", "st.q[1]"),
    ("tau1", "st.torque[0]"),
    ("tau2", "st.torque[1]"),
    ("sw1", "float(st.statusword[0])"),
    ("sw2", "float(st.statusword[1])"),
    # ξ̂ (x⊥ absolute: the filter's is relative to its origin)
    ("xh_n", "xi[0] + origin"),
    ("vh_n", "xi[1]"),
    ("xh_t", "xi[2]"),
    ("vh_t", "xi[3]"),
    ("mu", "xi[4]"),
    # θ̂
    ("f0", "theta[0]"),
    ("kappa", "theta[1]"),
    ("d", "theta[2]"),
    # covariance diagonals
    ("p_xn", "pxi[0]"),
    ("p_vn", "pxi[1]"),
    ("p_xt", "pxi[2]"),
    ("p_vt", "pxi[3]"),
    ("p_mu", "pxi[4]"),
    ("p_f0", "pth[0]"),
    ("p_kappa", "pth[1]"),
    ("p_d", "pth[2]"),
    # estimated contact force
    ("fh_n", "fh[0]"),
    ("fh_t", "fh[1]"),
    # reference
    ("r_n", "sp.r_normal"),
    ("rd_n", "sp.rd_normal"),
    ("r_t", "sp.r_tangential"),
    ("rd_t", "sp.rd_tangential"),
    # command (applied)
    ("u_n", "u.u_normal"),
    ("u_t", "u.u_tangential"),
    ("iota_n", "out.iota_normal"),
    ("iota_t", "out.iota_tangential"),
    ("phi_n", "out.phi_normal"),
    ("phi_t", "out.phi_tangential"),
    ("sat_n", "float(out.saturated_normal)"),
    ("sat_t", "float(out.saturated_tangential)"),
    # action index, flags
    ("action", "float(action)"),
    ("contact", "float(contact)"),
    ("healthy", "float(healthy)"),
    ("fresh", "float(st.drives_fresh and st.force_fresh)"),
    ("origin", "origin"),  # x⊥ origin of the DEKF (0 = home, then the surface); f0 is relative to it
)
COLUMNS: tuple[str, ...] = tuple(name for name, _ in RECORD)


def _compile_row(record: tuple[tuple[str, str], ...], inputs: tuple[str, ...]) -> Callable[..., tuple[float, ...]]:
    """``make_row(*inputs)`` → the record tuple, as the source of one function (the loop's hot
    path: a plain tuple display, as fast as writing it out in Trial.run)."""
    body = "".join(f"        {expr},  # {name}\n" for name, expr in record)
    src = f"def make_row({', '.join(inputs)}):\n    return (\n{body}    )\n"
    namespace: dict[str, Any] = {"nan": math.nan, "float": float}
    exec(compile(src, "<realtime.record.RECORD>", "exec"), namespace)
    return namespace["make_row"]


#: ``make_row(t, wall, lateness, compute, st, w, xi, origin, theta, pxi, pth, fh, sp, u, out,
#: action, contact, healthy)`` → one record tuple in COLUMNS order
make_row = _compile_row(RECORD, ROW_INPUTS)
INDEX = {name: i for i, name in enumerate(COLUMNS)}


def to_array(rows: list[tuple[float, ...]]) -> np.ndarray:
    """Rows → (n, len(COLUMNS)) float array."""
    if not rows:
        return np.zeros((0, len(COLUMNS)))
    return np.asarray(rows, dtype=float)


class Series:
    """Column access by name over the recorded rows: ``series["kappa"]``."""

    def __init__(self, rows: list[tuple[float, ...]] | np.ndarray) -> None:
        self.data = rows if isinstance(rows, np.ndarray) else to_array(rows)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[:, INDEX[name]]

    def __len__(self) -> int:
        return self.data.shape[0]
