"""Exact Euclidean distance transform of a cell mask, separable and threaded.

``squared_distance_to(features, spacing)`` gives, for every cell, the squared
Euclidean distance (in state units, axis ``d`` scaled by ``spacing[d]``) to the
nearest cell where ``features`` is True; 0 on those cells, ``inf`` if there is
none. It is what :func:`march_ros.grid.signed_distance` measures with.

The squared distance separates over the axes (Saito-Toriwaki; the 1-D step is
the lower envelope of parabolas of Felzenszwalb and Huttenlocher): one pass per
axis, in axis order, each pass replacing every line ``f`` along that axis by
``out[p] = min_q f[q] + ((p - q) h)^2``. The first pass starts from ``0`` on the
features and ``inf`` elsewhere. Each pass treats its lines independently, so
the lines run on numba's threads; the passes need one float64 array of the
grid's size and nothing per axis (``scipy.ndimage.distance_transform_edt``
holds an int32 index per axis and cell, and runs on one thread with the GIL
held).

Rounding: the value of a cell is the floating-point sum
``((a_0 + a_1) + a_2) + ...`` of the per-axis terms ``a_d = ((p_d - q_d) h_d)^2``
of its nearest feature ``q``, the order in which scipy adds them too. The
envelope's breakpoints are computed in floating point; each cell also compares
the parabolas on either side of its own, so a breakpoint rounded to the wrong
side of a cell cannot leave it a larger value than its neighbouring parabola
gives. ``test/engine/test_distance_transform.py`` checks the result against a
brute-force minimum over all features and against scipy.
"""
from __future__ import annotations

import math

import numpy as np

try:
    import numba as nb
except ImportError:  # pragma: no cover
    nb = None

__all__ = ["squared_distance_to", "PARALLEL_MIN_CELLS"]

#: below this many cells one thread does all lines (thread start-up is not amortised)
PARALLEL_MIN_CELLS = 50_000


def _envelope_line_py(f, n, h, out, v, z):
    """``out[p] = min_q f[q] + ((p - q) h)^2`` for one line ``f`` of ``n`` values (``inf`` = no feature).

    ``v`` (int) and ``z`` (float, ``n + 1`` entries) are scratch: the envelope's parabolas and breakpoints."""
    inf = math.inf
    k = -1
    for q in range(n):
        fq = f[q]
        if fq == inf:
            continue
        s = -inf
        while k >= 0:
            r = v[k]
            # breakpoint of the parabolas of r and q, in cells: where f[r] + (p-r)^2 h^2 = f[q] + (p-q)^2 h^2
            s = ((fq - f[r]) / (h * h) + (q * q - r * r)) / (2.0 * (q - r))
            if s <= z[k]:
                k -= 1
                s = -inf
            else:
                break
        k += 1
        v[k] = q
        z[k] = s
    if k < 0:
        for p in range(n):
            out[p] = inf
        return
    z[k + 1] = inf
    j = 0
    for p in range(n):
        while z[j + 1] < p:
            j += 1
        d = (p - v[j]) * h
        best = f[v[j]] + d * d
        if j > 0:  # a breakpoint rounded past p: the neighbouring parabolas too
            d = (p - v[j - 1]) * h
            c = f[v[j - 1]] + d * d
            if c < best:
                best = c
        if j < k:
            d = (p - v[j + 1]) * h
            c = f[v[j + 1]] + d * d
            if c < best:
                best = c
        out[p] = best


def _lines_py(a, t0, t1, n, n_inner, h):
    """Lines ``t0 .. t1 - 1`` of ``a`` viewed as ``(n_outer, n, n_inner)`` (C order) transformed in place;
    line ``t`` is outer index ``t // n_inner``, inner index ``t % n_inner``."""
    f = np.empty(n)
    out = np.empty(n)
    v = np.empty(n, dtype=np.int64)
    z = np.empty(n + 1)
    for t in range(t0, t1):
        o = t // n_inner
        base = o * n * n_inner + (t - o * n_inner)
        for p in range(n):
            f[p] = a[base + p * n_inner]
        _envelope_line(f, n, h, out, v, z)
        for p in range(n):
            a[base + p * n_inner] = out[p]


def _pass_py(a, n_outer, n, n_inner, h):
    """One pass along the middle axis of ``a`` viewed as ``(n_outer, n, n_inner)``, in place."""
    _lines(a, 0, n_outer * n_inner, n, n_inner, h)


def _pass_threaded_py(a, n_outer, n, n_inner, h):
    """:func:`_pass_py` with blocks of consecutive lines on numba's threads (neighbouring lines share
    cache lines when the axis is not the last one)."""
    lines = n_outer * n_inner
    block = 256
    for b in nb.prange((lines + block - 1) // block):
        _lines(a, b * block, min(lines, (b + 1) * block), n, n_inner, h)


if nb is not None:
    _envelope_line = nb.njit(cache=True, inline="always")(_envelope_line_py)
    _lines = nb.njit(cache=True)(_lines_py)
    _pass = nb.njit(cache=True)(_pass_py)
    _pass_threaded = nb.njit(cache=True, parallel=True)(_pass_threaded_py)
else:  # pragma: no cover
    _envelope_line = _envelope_line_py
    _lines = _lines_py
    _pass = _pass_py
    _pass_threaded = _pass_py


def squared_distance_to(features: np.ndarray, spacing) -> np.ndarray:
    """Squared Euclidean distance from every cell to the nearest True cell of ``features`` (0 there).

    ``spacing``: the cell size per axis (a number or one per axis). Returns a float64 array of
    ``features.shape``; ``inf`` everywhere when ``features`` has no True cell. Axes do not wrap (pad a
    periodic axis first, as :func:`march_ros.grid.signed_distance` does)."""
    features = np.asarray(features, dtype=bool)
    shape = features.shape
    h = np.broadcast_to(np.asarray(spacing, dtype=float), (len(shape),))
    if not np.all(np.isfinite(h)) or np.any(h <= 0):
        raise ValueError(f"squared_distance_to: spacing must be finite and > 0, got {h.tolist()}")
    a = np.where(features, 0.0, math.inf).reshape(-1)
    if a.size == 0:
        return a.reshape(shape)
    run = _pass_threaded if a.size >= PARALLEL_MIN_CELLS else _pass
    for d, n in enumerate(shape):
        n_outer = int(np.prod(shape[:d], dtype=np.int64))
        n_inner = int(np.prod(shape[d + 1:], dtype=np.int64))
        run(a, n_outer, int(n), n_inner, float(h[d]))
    return a.reshape(shape)
