"""The steepness of V at its zero level, for the certificate's leak test relative to a cell's own rate.

A cell leaks when its numerical Hamiltonian is below ``-tol``. Where V is flat along part of its
zero level, a Hamiltonian just above ``-tol`` still moves the boundary there fast: the level set's
outward speed is ``-H / |grad V|``. The certificate (:func:`march_ros.certificate.flat_leaky_cells`)
therefore also fails a cell *at the zero level* (an axis neighbour on the other side of zero) whose
``H < -TOL_RATE_FRACTION * rate``, its rate being its CFL rate ``sum_i alpha_i / h_i`` times its
*steepness*, the largest change of V to an axis neighbour, computed here.

The solvers' own leak test stays absolute. Lowering these cells in the march too was tried: its
fixed points passed this test and still held 24 to 264 cells more than one cell outside the exact
kernel (docs/numerics.md, "Leak tolerance"), so the test only refuses.
"""
from __future__ import annotations

import numpy as np

from .grid import Grid

try:
    import numba as nb
except ImportError:  # pragma: no cover
    nb = None

__all__ = ["zero_level_steepness"]


def _steepness_py(values, cells, shape, strides, periodic, out):
    """``out[t]``: the largest ``|V(c) - V(nb)|`` over the axis neighbours of flat cell ``c = cells[t]``
    (periodic axes wrap), or -1 when no neighbour lies on the other side of zero
    (``(a >= 0) != (b >= 0)``)."""
    for t in range(cells.size):
        c = cells[t]
        v = values[c]
        top = 0.0
        across = False
        for d in range(shape.size):
            n = shape[d]
            st = strides[d]
            i = (c // st) % n
            for step in (-1, 1):
                j = i + step
                if j < 0 or j >= n:
                    if not periodic[d]:
                        continue
                    j = j % n
                w = values[c + (j - i) * st]
                diff = abs(v - w)
                if diff > top:
                    top = diff
                if (v >= 0) != (w >= 0):
                    across = True
        out[t] = top if across else -1.0


if nb is not None:
    _steepness = nb.njit(cache=True)(_steepness_py)
else:  # pragma: no cover
    _steepness = _steepness_py


def _geometry(grid: Grid):
    return (np.asarray(grid.shape, dtype=np.int64), np.asarray(grid.strides, dtype=np.int64),
            np.asarray(grid.periodic, dtype=np.bool_))


def zero_level_steepness(grid: Grid, values: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Per flat cell of ``cells``: the largest change of the flat ``values`` to an axis neighbour, or -1
    when the cell is not at the zero level (no neighbour on the other side of zero)."""
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    out = np.empty(cells.size)
    _steepness(np.ascontiguousarray(values, dtype=np.float64).reshape(-1), cells, *_geometry(grid), out)
    return out
