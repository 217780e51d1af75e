"""Stencil dilation of a cell set: the cells whose Hamiltonian can change.

``dilate(cells)`` is the union of the axis-aligned crosses of radius ``r``
around ``cells`` (periodic axes wrap, other axes stop at the edge): exactly the
cells whose stencil reads a value in ``cells``. The march uses it as
``Q_{k+1} = dilate(Q_k^-)`` restricted to the band, so this module also offers
the fused "dilate, then keep cells with ``lo < V < hi``" in one pass.

A compiled (numba) kernel does the marking and the collection; the result is
sorted and unique. The serial build (small sets) lists cells as it marks them and
sorts the list, or scans the marked span when that is shorter than the sort: its cost is in the
number of cells alone. The threaded build
(large sets) scans the marked span block by block instead (a byte per cell of the
span, shared by the threads). An all-False scratch array of grid size is passed
in and left all-False again. A set that covers a large part of the grid (at
least ``1 / DENSE_MIN_FRACTION_INV`` of it, e.g. the march from ``l``, whose band
is the whole grid) is dilated densely instead: the set as a grid-shaped mask,
OR-ed with its shifts along each axis (numpy slices, periodic axes wrapped), then
the band test and ``flatnonzero``; the same sorted list, about three times faster
there, and still within a constant factor of the number of cells.

Two filters walk each given cell's cross and stop at the first hit, so their cost
is in the number of cells given: ``stale_cells`` (a cell changed since the cell
was last evaluated) and ``near_kernel`` (a kernel cell within reach: the tube of
``outside_cells``). :class:`CellFlags` is the march's compact form of the stamps
``stale_cells`` reads.
"""
from __future__ import annotations

import math

import numpy as np

from .cell_index import next_index as _next_index
from .cell_index import named_copy as _named_copy

try:
    import numba as nb
    from numba import prange
except ImportError:  # pragma: no cover
    nb = None
    prange = range

__all__ = ["dilate", "dilate_in_band", "stale_cells", "near_kernel", "near_kernel_mask", "CellFlags"]


def _mark_cross_py(c, idx, shape, strides, periodic, radius, mark, found, count):
    """Set bit 1 of ``mark`` on the cross around cell ``c`` (multi-index ``idx``); return the lowest
    and highest cell set and ``count`` (when ``found`` is not empty, each newly marked cell is
    appended to it there).

    Along an axis where the previous cell is also an input cell (bit 2), that cell's segment
    already covers ``i - r .. i + r - 1``, so only ``i + r`` is written: a thick set costs about
    one write per axis and cell instead of ``2 r + 1``."""
    ndim = shape.size
    listing = found.size > 0
    lo_c = c
    hi_c = c
    for d in range(ndim - 1, -1, -1):
        n = shape[d]
        i = idx[d]
        st = strides[d]
        start = -radius
        if i > 0:
            if mark[c - st] & 2:
                start = radius
        elif periodic[d] and n > 1:
            if mark[c + (n - 1) * st] & 2:
                start = radius
        for o in range(start, radius + 1):
            cc = _neighbour(c, i, o, n, st, periodic[d])
            if cc < 0:
                continue
            if listing and not mark[cc] & 1:
                found[count] = cc
                count += 1
            mark[cc] |= 1
            lo_c = min(lo_c, cc)
            hi_c = max(hi_c, cc)
    return lo_c, hi_c, count


def _keep_py(values, cc, lo, hi, use_band):
    """Whether marked cell ``cc`` is output: always, or (``use_band``) when ``lo < values[cc] < hi``."""
    if not use_band:
        return True
    v = values[cc]
    return v > lo and v < hi


def _dilate_py(cells, shape, strides, periodic, radius, mark, values, lo, hi, use_band):
    """Mark the crosses around ``cells``, collect marked cells (optionally in band), clear the mark.

    ``mark`` is the uint8 view of the all-False scratch: bit 2 flags input cells, bit 1 output.
    Each cell is listed when it is first marked and the list is sorted, so the cost is in the
    number of cells; when the marked span is short (at most ``_SCAN_PER_SORTED * n (1 + log2 n)``
    bytes for ``n`` listed cells) it is scanned in order instead, which gives the same list without
    the sort (a periodic axis can stretch the span over the grid: then the list is sorted)."""
    for t in range(cells.size):
        mark[cells[t]] = 2
    found = np.empty(cells.size * (2 * radius * shape.size + 1), dtype=np.int64)
    count = 0
    first = mark.size
    last = -1
    idx = np.empty(shape.size, dtype=np.int64)
    prev = -1
    for t in range(cells.size):
        c = cells[t]
        _next_index(c, prev, shape, idx)
        prev = c
        lo_c, hi_c, count = _mark_cross(c, idx, shape, strides, periodic, radius, mark, found, count)
        first = min(first, lo_c)
        last = max(last, hi_c)
    kept = 0
    if count > 0 and last - first + 1 <= _SCAN_PER_SORTED * count * (1 + np.log2(count)):
        # the marked span is short: collecting it in order is cheaper than sorting the list
        for cc in range(first, last + 1):
            if mark[cc]:
                mark[cc] = 0
                if _keep(values, cc, lo, hi, use_band):
                    found[kept] = cc
                    kept += 1
        return found[:kept].copy()
    found = np.sort(found[:count])
    for t in range(count):
        cc = found[t]
        mark[cc] = 0
        if _keep(values, cc, lo, hi, use_band):
            found[kept] = cc
            kept += 1
    for t in range(cells.size):  # an input cell is always in its own cross; cleared above
        mark[cells[t]] = 0
    return found[:kept].copy()


#: the serial build scans the marked span instead of sorting the listed cells when the span is at most
#: this many bytes per ``n log2 n`` of the ``n`` listed cells (measured: a byte of scan costs about a
#: tenth of a sort step; both give the same sorted list)
_SCAN_PER_SORTED = 4

#: block of the mark scanned by one thread in the threaded build
_SCAN_BLOCK = 1 << 16

#: input cells marked by one thread at a time in the threaded build (its multi-index stepped within)
_MARK_BLOCK = 1024


def _dilate_threaded_py(cells, shape, strides, periodic, radius, mark, values, lo, hi, use_band):
    """:func:`_dilate_py` on all cores: input flags, then marking in parallel (bit 2 is only read
    and bit 1 only set while marking, so threads may race on a byte harmlessly), then the marked
    span scanned block by block: count, prefix sum, write (the same sorted list)."""
    size = mark.size
    for t in prange(cells.size):
        mark[cells[t]] = 2
    nolist = np.empty(0, dtype=np.int64)
    nmb = (cells.size + _MARK_BLOCK - 1) // _MARK_BLOCK
    lows = np.empty(nmb, dtype=np.int64)
    highs = np.empty(nmb, dtype=np.int64)
    for b in prange(nmb):  # blocks of cells, each stepping its multi-index from cell to cell
        idx = np.empty(shape.size, dtype=np.int64)
        prev = -1
        lo_b = size
        hi_b = -1
        for t in range(b * _MARK_BLOCK, min(cells.size, (b + 1) * _MARK_BLOCK)):
            c = cells[t]
            _next_index(c, prev, shape, idx)
            prev = c
            lo_c, hi_c, _ = _mark_cross(c, idx, shape, strides, periodic, radius, mark, nolist, 0)
            lo_b = min(lo_b, lo_c)
            hi_b = max(hi_b, hi_c)
        lows[b] = lo_b
        highs[b] = hi_b
    first = size
    last = -1
    for b in range(nmb):
        first = min(first, lows[b])
        last = max(last, highs[b])
    if last < first:
        return np.empty(0, dtype=np.int64)
    nblk = (last - first + _SCAN_BLOCK) // _SCAN_BLOCK
    counts = np.zeros(nblk + 1, dtype=np.int64)
    for b in prange(nblk):
        start = first + b * _SCAN_BLOCK
        stop = min(last + 1, start + _SCAN_BLOCK)
        k = 0
        for cc in range(start, stop):
            if mark[cc] and _keep(values, cc, lo, hi, use_band):
                k += 1
        counts[b + 1] = k
    for b in range(nblk):
        counts[b + 1] += counts[b]
    out = np.empty(counts[nblk], dtype=np.int64)
    for b in prange(nblk):
        start = first + b * _SCAN_BLOCK
        stop = min(last + 1, start + _SCAN_BLOCK)
        k = counts[b]
        for cc in range(start, stop):
            if mark[cc]:
                mark[cc] = 0
                if _keep(values, cc, lo, hi, use_band):
                    out[k] = cc
                    k += 1
    return out


def _neighbour_py(c, i, o, n, st, periodic):
    """The cell ``o`` steps from flat cell ``c`` (index ``i`` on an axis of length ``n``, stride ``st``)
    along that axis: wrapped on a periodic axis (any ``o``, even past the axis length), -1 past the
    edge of another."""
    j = i + o
    if j < 0 or j >= n:
        if not periodic:
            return -1
        j %= n
    return c + (j - i) * st


def _any_at_least_py(cells, shape, strides, periodic, radius, a, floor, hits):
    """Set ``hits[t]``: ``a[x] >= floor[t]`` for some ``x`` in the cross around ``c = cells[t]``
    (``c`` included)."""
    ndim = shape.size
    for t in range(cells.size):
        c = cells[t]
        least = floor[t]
        hit = a[c] >= least
        rem = c
        d = ndim - 1
        while d >= 0 and not hit:
            n = shape[d]
            q = rem // n
            i = rem - q * n
            rem = q
            for o in range(-radius, radius + 1):
                if o == 0:
                    continue
                x = _neighbour(c, i, o, n, strides[d], periodic[d])
                if x >= 0 and a[x] >= least:
                    hit = True
                    break
            d -= 1
        hits[t] = hit


def _mark_lowered_py(cells, flags, lowered_bits, last_low, stamp):
    """Set ``lowered_bits`` of ``flags`` and the epoch stamp ``last_low`` at ``cells`` (distinct cells:
    the threaded build writes each from one thread)."""
    for t in prange(cells.size):
        c = cells[t]
        flags[c] |= lowered_bits
        last_low[c] = stamp


def _mark_evaluated_py(cells, flags, evaluated_bit, stale_bit, last_eval, stamp):
    """Set ``evaluated_bit``, clear ``stale_bit`` of ``flags`` and set the epoch stamp ``last_eval`` at ``cells``
    (distinct cells, as :func:`_mark_lowered_py`)."""
    keep = 255 ^ stale_bit
    for t in prange(cells.size):
        c = cells[t]
        flags[c] = (flags[c] | evaluated_bit) & keep
        last_eval[c] = stamp


#: from this many input cells the threaded build is used whatever the span it scans
PARALLEL_MIN_CELLS = 50_000

#: from this many input cells the threaded build is used when the span it scans is short:
#: :func:`_threaded_pays`
SPAN_PARALLEL_MIN_CELLS = 4_096

#: the threaded build's scan of the marked span is taken for a set of ``n`` cells whose span holds at
#: most this many bytes per cell of its crosses (``n (2 r ndim + 1)``). Measured on the 2-core
#: machine: the scan costs about 1 ns a byte, the serial build 7-40 ns per cell of a cross (4-D to
#: 6-D, its sort included)
_SPAN_BYTES_PER_CROSS_CELL = 8

if nb is not None:
    _mark_cross = nb.njit(cache=True, inline="always")(_mark_cross_py)
    _keep = nb.njit(cache=True, inline="always")(_keep_py)
    _dilate = nb.njit(cache=True)(_dilate_py)
    _dilate_threaded = nb.njit(cache=True, parallel=True)(_dilate_threaded_py)
    _neighbour = nb.njit(cache=True, inline="always")(_neighbour_py)
    _any_at_least = nb.njit(cache=True)(_any_at_least_py)
    _mark_lowered = nb.njit(cache=True)(_mark_lowered_py)
    _mark_evaluated = nb.njit(cache=True)(_mark_evaluated_py)
    _mark_lowered_threaded = nb.njit(cache=True, parallel=True)(_named_copy(_mark_lowered_py, "_mark_lowered_threaded_py"))
    _mark_evaluated_threaded = nb.njit(cache=True, parallel=True)(
        _named_copy(_mark_evaluated_py, "_mark_evaluated_threaded_py"))
else:  # pragma: no cover
    _neighbour = _neighbour_py
    _any_at_least = _any_at_least_py
    _mark_lowered = _mark_lowered_threaded = _mark_lowered_py
    _mark_evaluated = _mark_evaluated_threaded = _mark_evaluated_py
    _mark_cross = _mark_cross_py
    _keep = _keep_py
    _dilate = _dilate_py
    _dilate_threaded = _dilate_threaded_py

#: sets of at least grid.size / DENSE_MIN_FRACTION_INV cells are dilated densely
DENSE_MIN_FRACTION_INV = 8


def _near_mask_py(kern, shape, periodic, radius, out):
    """``out[c] = 1`` where a cell with ``kern`` set lies within ``radius`` of ``c`` along some axis
    (flat C-order uint8 arrays of the grid; ``out`` all-zero on entry). Per axis, each line is swept
    forward and backward, counting the steps since the last ``kern`` cell (capped past ``radius``),
    the lines of an axis side by side (the contiguous inner index innermost); a periodic line is
    swept twice around, the first time only to carry the count across the wrap. The cost is in the
    grid's cells times the axes, whatever the radius."""
    ndim = shape.size
    cap = radius + 1
    for d in range(ndim):
        n = shape[d]
        inner = 1
        for e in range(d + 1, ndim):
            inner *= shape[e]
        outer = 1
        for e in range(d):
            outer *= shape[e]
        laps = 2 if periodic[d] else 1
        dist = np.empty(inner, dtype=np.int64)
        for o in range(outer):
            for direction in range(2):
                for i in range(inner):
                    dist[i] = cap
                for lap in range(laps):
                    write = lap == laps - 1
                    for jj in range(n):
                        j = jj if direction == 0 else n - 1 - jj
                        base = (o * n + j) * inner
                        for i in range(inner):
                            if kern[base + i]:
                                dist[i] = 0
                            elif dist[i] < cap:
                                dist[i] += 1
                            if write and dist[i] <= radius:
                                out[base + i] = 1


_near_mask = nb.njit(cache=True)(_near_mask_py) if nb is not None else _near_mask_py


def _or_shifted(out: np.ndarray, m: np.ndarray, shape: tuple, d: int, s: int, periodic: bool) -> None:
    """``out |= m`` shifted by ``s`` cells each way along axis ``d`` (flat C-order arrays of the grid;
    periodic: wrapped, else cut at the edge). Every axis but the last is the middle axis of a 3-D view
    with contiguous inner blocks. The last axis (when ``2 s <= n``) is shifted as the flat array
    (contiguous), and the ``s`` columns at either end, where that shift reads the neighbouring line,
    are set again from their own line."""
    n = shape[d]
    inner = math.prod(shape[d + 1:])
    if inner > 1 or 2 * s > n:
        m3 = m.reshape(-1, n, inner)
        o3 = out.reshape(-1, n, inner)
        o3[:, s:, :] |= m3[:, :n - s, :]
        o3[:, :n - s, :] |= m3[:, s:, :]
        if periodic:
            o3[:, :s, :] |= m3[:, n - s:, :]
            o3[:, n - s:, :] |= m3[:, :s, :]
        return
    t = np.empty_like(m)
    t[s:] = m[:-s]  # t[:s] is in the first line's end columns, set below
    t[:-s] |= m[s:]
    t2 = t.reshape(-1, n)
    m2 = m.reshape(-1, n)
    t2[:, :s] = m2[:, s:2 * s]  # x < s: only x + s is on the line (x - s only when periodic)
    t2[:, n - s:] = m2[:, n - 2 * s:n - s]  # x >= n - s: only x - s
    if periodic:
        t2[:, :s] |= m2[:, n - s:]
        t2[:, n - s:] |= m2[:, :s]
    out |= t


#: cells per block of the dense dilation's compiled passes
_DENSE_BLOCK = 16384


def _set_cells_py(cells, mask):
    """``mask[c] = 1`` for every ``c`` in ``cells`` (threaded build: each cell written by one thread)."""
    for t in prange(cells.size):
        mask[cells[t]] = 1


def _band_count_py(out, values, lo, hi, use_band, counts):
    """Pass 1 of the dense dilation's collection: ``out[c] = 0`` where ``c`` fails the band test
    (``use_band``: ``lo < values[c] < hi``), and ``counts[b]`` the cells left in block ``b``
    (``out`` holds 0 or 1; the loop is free of branches)."""
    n = out.size
    for b in prange(counts.size):
        c0 = b * _DENSE_BLOCK
        c1 = min(n, c0 + _DENSE_BLOCK)
        k = 0
        if use_band:
            for c in range(c0, c1):
                v = values[c]
                o = out[c] & (v > lo) & (v < hi)
                out[c] = o
                k += o
        else:
            for c in range(c0, c1):
                k += out[c]
        counts[b] = k


def _band_collect_py(out, offsets, cells):
    """Pass 2: the set cells of block ``b`` written, in order, from ``cells[offsets[b]]``. Free of
    branches on ``out``: every cell is written at the block's next free slot, which only a set cell
    advances, so each slot ends up holding its set cell; a write past the block's last slot (the
    next block's first) is skipped."""
    n = out.size
    m = cells.size
    for b in prange(offsets.size):
        c0 = b * _DENSE_BLOCK
        c1 = min(n, c0 + _DENSE_BLOCK)
        k = offsets[b]
        end = offsets[b + 1] if b + 1 < offsets.size else m
        for c in range(c0, c1):
            if k < end:
                cells[k] = c
            k += out[c]


if nb is not None:
    _set_cells = nb.njit(cache=True, parallel=True)(_set_cells_py)
    _band_count = nb.njit(cache=True, parallel=True)(_band_count_py)
    _band_collect = nb.njit(cache=True, parallel=True)(_band_collect_py)


def _dense_cross(grid, radius: int, cells, mark, values, lo, hi, use_band) -> np.ndarray:
    """The dilation of a large set on the whole grid: the set as a fresh grid-sized mask (``mark`` is
    not used, so nothing is cleared afterwards), OR-ed with its shifts along each axis (``radius`` of
    them each way; periodic axes wrap, other axes stop at the edge; :func:`_or_shifted`), then the band
    test and the listing in two threaded passes by blocks (:func:`_band_count`, :func:`_band_collect`;
    numpy's comparisons and ``flatnonzero`` without numba)."""
    shape = tuple(int(n) for n in grid.shape)
    m = np.zeros(grid.size, dtype=bool)
    if nb is not None:
        _set_cells(cells, m.view(np.uint8))
    else:  # pragma: no cover
        m[cells] = True
    out = m.copy()
    for d, n in enumerate(shape):
        for s in range(1, min(radius, n - 1) + 1):
            _or_shifted(out, m, shape, d, s, bool(grid.periodic[d]))
    if nb is None:  # pragma: no cover
        if use_band:
            out &= values > lo
            out &= values < hi
        return np.flatnonzero(out)
    counts = np.empty((out.size + _DENSE_BLOCK - 1) // _DENSE_BLOCK, dtype=np.int64)
    vals = values if use_band else np.zeros(1)
    _band_count(out.view(np.uint8), vals, float(lo), float(hi), bool(use_band), counts)
    offsets = np.zeros(counts.size, dtype=np.int64)
    np.cumsum(counts[:-1], out=offsets[1:])
    found = np.empty(int(counts.sum()), dtype=np.int64)
    _band_collect(out.view(np.uint8), offsets, found)
    return found


def _threaded_pays(grid, radius: int, cells: np.ndarray) -> bool:
    """Whether the threaded build dilates ``cells`` faster: a large set (``PARALLEL_MIN_CELLS``), or
    one of ``SPAN_PARALLEL_MIN_CELLS`` whose marked span is short. The span is bounded by that of
    the cells widened by the longest step of a cross (``radius`` strides; a periodic axis's wrap is
    up to its length), so a thin slab of a 6-D grid, whose span holds two whole strides of the
    first axis, stays serial. Both builds give the same list."""
    n = cells.size
    if n >= PARALLEL_MIN_CELLS:
        return True
    if n < SPAN_PARALLEL_MIN_CELLS:
        return False
    reach = max((int(m) - 1 if p else radius) * int(st)
                for m, p, st in zip(grid.shape, grid.periodic, grid.strides))
    span = int(cells.max()) - int(cells.min()) + 2 * reach + 1
    return span <= _SPAN_BYTES_PER_CROSS_CELL * n * (2 * radius * len(grid.shape) + 1)


def _run(grid, radius: int, cells, mark, values, lo, hi, use_band) -> np.ndarray:
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    if cells.size == 0:
        return cells
    if mark is None:
        mark = np.zeros(grid.size, dtype=bool)
    if cells.size * DENSE_MIN_FRACTION_INV >= grid.size:
        return _dense_cross(grid, radius, cells, mark, values, lo, hi, use_band)
    vals = values if values is not None else np.zeros(1)
    kernel = _dilate_threaded if _threaded_pays(grid, radius, cells) else _dilate
    return kernel(cells, np.asarray(grid.shape, dtype=np.int64), grid.strides,
                  np.asarray(grid.periodic, dtype=np.bool_), int(radius), mark.view(np.uint8), vals, float(lo),
                  float(hi), bool(use_band))


def dilate(grid, radius: int, cells: np.ndarray, mark: np.ndarray | None = None) -> np.ndarray:
    """Sorted unique cells within the cross of ``radius`` around flat ``cells`` (cells included).

    ``mark`` is an optional reusable all-False bool scratch array of grid size.
    """
    return _run(grid, radius, cells, mark, None, 0.0, 0.0, False)


def dilate_in_band(grid, radius: int, cells: np.ndarray, values: np.ndarray, lo: float, hi: float,
                   mark: np.ndarray | None = None) -> np.ndarray:
    """``dilate(cells)`` restricted to cells with ``lo < values < hi`` (``values`` flat)."""
    return _run(grid, radius, cells, mark, values.reshape(-1), lo, hi, True)


def _cross_hits(grid, radius: int, cells, a: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """Mask over ``cells``: ``a >= floor`` (per cell) somewhere in the cell's cross of ``radius``."""
    hits = np.empty(cells.size, dtype=np.bool_)
    _any_at_least(cells, np.asarray(grid.shape, dtype=np.int64), grid.strides,
                  np.asarray(grid.periodic, dtype=np.bool_), int(radius), a, floor, hits)
    return hits


def _any_in_cross_at_least(grid, radius: int, cells, a: np.ndarray, floor: np.ndarray) -> np.ndarray:
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    return cells[_cross_hits(grid, radius, cells, a, floor)]


def stale_cells(grid, radius: int, cells: np.ndarray, last_change: np.ndarray, last_eval: np.ndarray) -> np.ndarray:
    """Those of ``cells`` whose cross of ``radius`` (the cell included) holds a cell changed at or
    after the cell's own last evaluation: ``last_change[x] >= last_eval[c]`` (iteration numbers,
    flat grid-sized integer arrays; -1 = never). The others' Hamiltonians read nothing new."""
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    return _any_in_cross_at_least(grid, radius, cells, last_change, np.ascontiguousarray(last_eval[cells]))


#: bits of the march's per-cell flags (one byte per cell, :class:`CellFlags`)
EVALUATED, STALE, LOWERED, EPOCH_LOWERED = 1, 2, 4, 8

#: iterations of one epoch of :class:`CellFlags`' one-byte stamps
EPOCH_ITERATIONS = 255


class CellFlags:
    """The march's per-cell bookkeeping: a flag byte and two one-byte iteration stamps per cell.

    Flags: ``EVALUATED`` (the cell has been evaluated), ``STALE`` (a cell of its cross of ``radius``,
    itself included, was lowered at or after its last evaluation, as of the end of an earlier epoch),
    ``LOWERED`` (lowered since the last :meth:`take_lowered`) and ``EPOCH_LOWERED`` (lowered in this
    epoch). Stamps: the iteration, counted from the start of the epoch (1, 2, ...; 0 = not in this
    epoch), of each cell's last evaluation and last lowering. Each :meth:`evaluated` call starts an
    iteration; after ``epoch`` of them the epoch is folded into ``STALE`` (the cells of the crosses of
    the epoch's lowered cells that a lowering made stale) and the stamps start again from 0.

    Marking costs one write per evaluated or lowered cell; the crosses are read only by :meth:`stale`
    (a check's candidates) and by the fold (once per ``epoch`` iterations). :meth:`stale` gives the
    cells :func:`stale_cells` gives with full iteration stamps: never evaluated, or a lowering in the
    cross at or after the last evaluation."""

    def __init__(self, grid, radius: int, epoch: int = EPOCH_ITERATIONS):
        if not 1 <= int(epoch) <= 255:
            raise ValueError(f"epoch: {epoch} iterations do not fit a one-byte stamp; use 1..255")
        self.grid = grid
        self.radius = int(radius)
        self.epoch = int(epoch)
        self.flags = np.zeros(grid.size, dtype=np.uint8)
        self.last_eval = np.zeros(grid.size, dtype=np.uint8)
        self.last_low = np.zeros(grid.size, dtype=np.uint8)
        self.stamp = 0  # the current iteration within the epoch (0: none yet)

    def evaluated(self, cells: np.ndarray) -> None:
        """An iteration starts: ``cells`` were evaluated (their stencils read nothing lowered since)."""
        if self.stamp >= self.epoch:
            self._fold()
        self.stamp += 1
        mark = _mark_evaluated_threaded if cells.size >= PARALLEL_MIN_CELLS else _mark_evaluated
        mark(np.ascontiguousarray(cells, dtype=np.int64), self.flags, EVALUATED, STALE, self.last_eval, self.stamp)

    def iteration_marks(self, lowered: bool) -> tuple:
        """Start an iteration as :meth:`evaluated` does, for a compiled pass that marks the cells itself
        (:func:`~march_ros.time_integration.euler_update_leaky`): ``(marking, flags, evaluated bits,
        mask kept at evaluation, evaluation stamps, lowered bits, lowering stamps, stamp)``, with
        ``marking`` 2 when the pass also marks the cells it lowers as :meth:`lowered` does
        (``lowered``), else 1. The pass writes exactly what :meth:`evaluated` and :meth:`lowered` write."""
        if self.stamp >= self.epoch:
            self._fold()
        self.stamp += 1
        return (2 if lowered else 1, self.flags, EVALUATED, 255 ^ STALE, self.last_eval, LOWERED | EPOCH_LOWERED,
                self.last_low, self.stamp)

    def lowered(self, cells: np.ndarray) -> None:
        """``cells`` were lowered (after this iteration's :meth:`evaluated`): the cells of their crosses are stale."""
        if self.stamp == 0:
            self.stamp = 1
        mark = _mark_lowered_threaded if cells.size >= PARALLEL_MIN_CELLS else _mark_lowered
        mark(np.ascontiguousarray(cells, dtype=np.int64), self.flags, LOWERED | EPOCH_LOWERED, self.last_low,
             self.stamp)

    def _fold(self) -> None:
        """End the epoch: ``STALE`` on the cells its lowerings made stale, then the stamps cleared."""
        low = np.flatnonzero(self.flags & EPOCH_LOWERED)
        if low.size:
            near = dilate(self.grid, self.radius, low)
            self.flags[near[self._lowered_since(near)]] |= np.uint8(STALE)
            self.flags[low] &= np.uint8(255 ^ EPOCH_LOWERED)
            self.last_low[low] = 0
        self.last_eval.fill(0)
        self.stamp = 0

    def never_evaluated(self) -> np.ndarray:
        """Mask of the cells never evaluated."""
        return (self.flags & EVALUATED) == 0

    def take_lowered(self) -> np.ndarray:
        """The cells lowered since the last call (sorted); their ``LOWERED`` bits are cleared."""
        cells = np.flatnonzero(self.flags & LOWERED)
        self.flags[cells] &= np.uint8(255 ^ LOWERED)
        return cells

    def _lowered_since(self, cells: np.ndarray) -> np.ndarray:
        """Mask over ``cells``: a cell of the cell's cross (itself included) was lowered in this epoch at
        or after the cell's last evaluation in it. With stamps counted from 1 and 0 for none in this
        epoch, that is a lowering stamp of at least ``max(last evaluation, 1)``: any lowering of the
        epoch counts for a cell last evaluated before it."""
        return _cross_hits(self.grid, self.radius, cells, self.last_low, np.maximum(self.last_eval[cells], 1))

    def stale(self, cells: np.ndarray) -> np.ndarray:
        """Those of ``cells`` never evaluated or stale."""
        cells = np.ascontiguousarray(cells, dtype=np.int64)
        f = self.flags[cells]
        out = ((f & EVALUATED) == 0) | ((f & STALE) != 0)
        rest = np.flatnonzero(~out)
        out[rest[self._lowered_since(cells[rest])]] = True
        return cells[out]


def near_kernel(grid, radius: int, cells: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Those of ``cells`` whose cross of ``radius`` (the cell included) holds a kernel cell
    (``values >= 0``, flat): with ``radius`` the stencil radius, the cells some kernel cell's
    Hamiltonian reads. Cost in the number of ``cells``."""
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    return _any_in_cross_at_least(grid, radius, cells, values.reshape(-1), np.zeros(cells.size))


def near_kernel_mask(grid, radius: int, values: np.ndarray) -> np.ndarray:
    """Flat mask of every cell within the cross of ``radius`` of a kernel cell (``values >= 0``): the
    dilation of the kernel, by a sweep of each axis's lines (:func:`_near_mask`), whose cost does not
    grow with ``radius`` (the tube of ``outside_cells``, e.g. 9 cells, is recomputed whenever the
    kernel changes)."""
    mask = np.zeros(grid.size, dtype=bool)
    kern = np.ascontiguousarray(values.reshape(-1) >= 0)
    _near_mask(kern.view(np.uint8), np.asarray(grid.shape, dtype=np.int64), np.asarray(grid.periodic, dtype=np.bool_),
               int(radius), mask.view(np.uint8))
    return mask
