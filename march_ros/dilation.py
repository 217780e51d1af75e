"""Stencil dilation of a cell set: the cells whose Hamiltonian can change.

``dilate(cells)`` is the union of the axis-aligned crosses of radius ``r``
around ``cells`` (periodic axes wrap, other axes stop at the edge): exactly the
cells whose stencil reads a value in ``cells``. The march uses it as
``Q_{k+1} = dilate(Q_k^-)`` restricted to the band, so this module also offers
the fused "dilate, then keep cells with ``lo < V < hi``" in one pass.

A compiled (numba) kernel does the marking and the collection; the result is
sorted and unique. The only O(grid) work is a byte scan of the mark between the
smallest and largest marked flat index (an all-False scratch array of grid size
is passed in and left all-False again).
"""
from __future__ import annotations

import numpy as np

try:
    import numba as nb
except ImportError:  # pragma: no cover
    nb = None

__all__ = ["dilate", "dilate_in_band"]


def _dilate_py(cells, shape, strides, periodic, radius, mark, values, lo, hi, use_band, out):
    """Mark the crosses around ``cells``, collect marked cells (optionally in band), clear the mark."""
    ndim = shape.size
    size = mark.size
    first = size
    last = -1
    for t in range(cells.size):
        c = cells[t]
        rem = c
        for d in range(ndim - 1, -1, -1):
            n = shape[d]
            q = rem // n
            i = rem - q * n
            rem = q
            st = strides[d]
            for o in range(-radius, radius + 1):
                j = i + o
                if j < 0 or j >= n:
                    if not periodic[d]:
                        continue
                    j = j + n if j < 0 else j - n
                cc = c + (j - i) * st
                mark[cc] = True
                if cc < first:
                    first = cc
                if cc > last:
                    last = cc
    count = 0
    for cc in range(first, last + 1):
        if mark[cc]:
            mark[cc] = False
            if use_band:
                v = values[cc]
                if not (v > lo and v < hi):
                    continue
            out[count] = cc
            count += 1
    return count


if nb is not None:
    _dilate = nb.njit(cache=True)(_dilate_py)
else:  # pragma: no cover
    _dilate = _dilate_py


def _run(grid, radius: int, cells, mark, values, lo, hi, use_band) -> np.ndarray:
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    if cells.size == 0:
        return cells
    own = mark is None
    if own:
        mark = np.zeros(grid.size, dtype=bool)
    bound = min(grid.size, cells.size * (2 * radius * grid.ndim + 1))
    out = np.empty(bound, dtype=np.int64)
    vals = values if values is not None else np.zeros(1)
    n = _dilate(cells, np.asarray(grid.shape, dtype=np.int64), grid.strides,
                np.asarray(grid.periodic, dtype=np.bool_), int(radius), mark, vals, float(lo), float(hi),
                bool(use_band), out)
    return out[:n].copy()


def dilate(grid, radius: int, cells: np.ndarray, mark: np.ndarray | None = None) -> np.ndarray:
    """Sorted unique cells within the cross of ``radius`` around flat ``cells`` (cells included).

    ``mark`` is an optional reusable all-False bool scratch array of grid size.
    """
    return _run(grid, radius, cells, mark, None, 0.0, 0.0, False)


def dilate_in_band(grid, radius: int, cells: np.ndarray, values: np.ndarray, lo: float, hi: float,
                   mark: np.ndarray | None = None) -> np.ndarray:
    """``dilate(cells)`` restricted to cells with ``lo < values < hi`` (``values`` flat)."""
    return _run(grid, radius, cells, mark, values.reshape(-1), lo, hi, True)
