"""Stencil dilation of a cell set: the cells whose Hamiltonian can change.

``dilate(cells)`` is the union of the axis-aligned crosses of radius ``r``
around ``cells`` (periodic axes wrap, other axes stop at the edge): exactly the
cells whose stencil reads a value in ``cells``. The march uses it as
``Q_{k+1} = dilate(Q_k^-)`` restricted to the band, so this module also offers
the fused "dilate, then keep cells with ``lo < V < hi``" in one pass.

A compiled (numba) kernel does the marking and the collection (threaded for
large inputs); the result is sorted and unique. The only O(grid) work is a byte scan of the mark between the
smallest and largest marked flat index (an all-False scratch array of grid size
is passed in and left all-False again).
"""
from __future__ import annotations

import numpy as np

try:
    import numba as nb
    from numba import prange
except ImportError:  # pragma: no cover
    nb = None
    prange = range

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


#: block of the mark scanned by one thread in the threaded build
_SCAN_BLOCK = 1 << 16


def _dilate_threaded_py(cells, shape, strides, periodic, radius, mark, values, lo, hi, use_band, out):
    """:func:`_dilate_py` on all cores: marking in parallel (every write stores True, so threads
    may race on a byte harmlessly), then the marked span scanned block by block: count, prefix
    sum, write (so the output is the same sorted list)."""
    ndim = shape.size
    size = mark.size
    first = size
    last = -1
    for t in prange(cells.size):
        c = cells[t]
        rem = c
        lo_c = c
        hi_c = c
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
                lo_c = min(lo_c, cc)
                hi_c = max(hi_c, cc)
        first = min(first, lo_c)
        last = max(last, hi_c)
    if last < first:
        return 0
    nblk = (last - first + _SCAN_BLOCK) // _SCAN_BLOCK
    counts = np.zeros(nblk + 1, dtype=np.int64)
    for b in prange(nblk):
        start = first + b * _SCAN_BLOCK
        stop = min(last + 1, start + _SCAN_BLOCK)
        k = 0
        for cc in range(start, stop):
            if mark[cc]:
                if use_band:
                    v = values[cc]
                    if not (v > lo and v < hi):
                        continue
                k += 1
        counts[b + 1] = k
    for b in range(nblk):
        counts[b + 1] += counts[b]
    for b in prange(nblk):
        start = first + b * _SCAN_BLOCK
        stop = min(last + 1, start + _SCAN_BLOCK)
        k = counts[b]
        for cc in range(start, stop):
            if mark[cc]:
                mark[cc] = False
                if use_band:
                    v = values[cc]
                    if not (v > lo and v < hi):
                        continue
                out[k] = cc
                k += 1
    return counts[nblk]


#: below this many input cells the serial build is used (thread start-up is not amortised)
PARALLEL_MIN_CELLS = 50_000

if nb is not None:
    _dilate = nb.njit(cache=True)(_dilate_py)
    _dilate_threaded = nb.njit(cache=True, parallel=True)(_dilate_threaded_py)
else:  # pragma: no cover
    _dilate = _dilate_py
    _dilate_threaded = _dilate_threaded_py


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
    kernel = _dilate_threaded if cells.size >= PARALLEL_MIN_CELLS else _dilate
    n = kernel(cells, np.asarray(grid.shape, dtype=np.int64), grid.strides,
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
