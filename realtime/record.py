"""The per-cycle record: one flat tuple of floats per cycle, declared once in RECORD below.

The loop appends one tuple per cycle (cheapest thing CPython can do); analysis and the recorder
turn the list into arrays afterwards."""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from itertools import chain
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
    """Rows → (n, len(COLUMNS)) float array. ``np.fromiter`` over the flattened rows: numpy's
    nested-sequence path (``np.asarray(rows)``) took ~0.1 s for a 30 s trial, ~3 µs per cycle."""
    width = len(COLUMNS)
    if not rows:
        return np.zeros((0, width))
    if any(len(r) != width for r in (rows[0], rows[-1])):
        raise ValueError(f"record rows have {len(rows[0])} values, expected {width} (COLUMNS)")
    flat = np.fromiter(chain.from_iterable(rows), dtype=float, count=width * len(rows))
    return flat.reshape(len(rows), width)


#: rows per block of :class:`Rows` (480 kB each): the record grows a block at a time, never by
#: reallocating (and copying) what is already there in the middle of a trial
ROWS_PER_BLOCK = 1024


class Rows:
    """The loop's record as it runs: every row packed as native doubles into preallocated blocks
    (8 bytes a value; a list of the row tuples kept 1.7 million float objects alive for a 30 s
    trial, whose allocation, conversion to numpy and freeing cost ~5 µs per cycle; packing a row
    costs ~0.8 µs), and the last row as built."""

    __slots__ = ("_block_bytes", "_blocks", "_off", "_pack_into", "_row_bytes", "last")

    def __init__(self) -> None:
        packer = struct.Struct(f"={len(COLUMNS)}d")
        self._pack_into = packer.pack_into
        self._row_bytes = packer.size
        self._block_bytes = ROWS_PER_BLOCK * packer.size
        self._blocks = [bytearray(self._block_bytes)]
        self._off = 0  # bytes used in the last block
        self.last: tuple[float, ...] | None = None

    def append(self, row: tuple[float, ...]) -> None:
        off = self._off
        if off == self._block_bytes:
            self._blocks.append(bytearray(self._block_bytes))
            off = 0
        self._pack_into(self._blocks[-1], off, *row)
        self._off = off + self._row_bytes
        self.last = row

    def __len__(self) -> int:
        return (len(self._blocks) - 1) * ROWS_PER_BLOCK + self._off // self._row_bytes

    def to_array(self) -> np.ndarray:
        """The rows as a (n, len(COLUMNS)) float array (one copy out of the blocks)."""
        n = len(self)
        flat = np.concatenate([np.frombuffer(b, dtype=np.float64) for b in self._blocks])
        return flat[: n * len(COLUMNS)].reshape(n, len(COLUMNS))


class Series:
    """Column access by name over the recorded rows: ``series["kappa"]``."""

    def __init__(self, rows: list[tuple[float, ...]] | np.ndarray | Rows) -> None:
        if isinstance(rows, Rows):
            self.data = rows.to_array()
        else:
            self.data = rows if isinstance(rows, np.ndarray) else to_array(rows)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[:, INDEX[name]]

    def __len__(self) -> int:
        return self.data.shape[0]
