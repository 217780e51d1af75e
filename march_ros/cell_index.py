"""Multi-indices of flat (C-order) grid cells, for the compiled kernels that walk cell lists.

``unravel`` divides once per axis; ``next_index`` steps from the previous cell of a sorted list
(the common case: the next cell of a line, or a few further) with an addition and at most one
carry, and falls back to ``unravel`` for anything else. Integer arithmetic only: the kernels'
values do not depend on which of the two ran. ``named_copy`` gives a loop a second name for its
threaded build.
"""
from __future__ import annotations

try:
    import numba as nb
except ImportError:  # pragma: no cover
    nb = None

__all__ = ["unravel", "next_index", "named_copy"]


def _unravel_py(c, shape, idx):
    """Multi-index of flat cell c (C order) into idx: one division per axis."""
    rem = c
    for d in range(shape.size - 1, -1, -1):
        q = rem // shape[d]
        idx[d] = rem - q * shape[d]
        rem = q


unravel = nb.njit(cache=True, inline="always")(_unravel_py) if nb is not None else _unravel_py


def _next_index_py(c, prev, shape, idx):
    """Multi-index of flat cell c into idx, which holds that of cell prev (negative: none yet): a
    step forward by less than the last axis's length is an addition on the last axis and at most
    one carry up the axes; anything else :func:`unravel`."""
    step = c - prev
    d = shape.size - 1
    if prev >= 0 and step > 0 and step < shape[d]:
        idx[d] += step
        if idx[d] >= shape[d]:
            idx[d] -= shape[d]
            d -= 1
            idx[d] += 1
            while d > 0 and idx[d] == shape[d]:
                idx[d] = 0
                d -= 1
                idx[d] += 1
    else:
        unravel(c, shape, idx)


next_index = nb.njit(cache=True, inline="always")(_next_index_py) if nb is not None else _next_index_py


def named_copy(fn, name: str):
    """The same Python function under another name, for a second (threaded) build of one loop: numba's
    on-disk cache is keyed by the function's qualified name, not by ``parallel=``, so two builds of
    one function would load each other's machine code (the threaded build then silently ran the
    serial loop)."""
    import types

    copy = types.FunctionType(fn.__code__, fn.__globals__, name, fn.__defaults__, fn.__closure__)
    copy.__qualname__ = name
    copy.__doc__ = fn.__doc__
    return copy
