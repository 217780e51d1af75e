"""TVD Runge-Kutta updates restricted to a set of cells, and the CFL time step.

The update is done in place on the flat value array: only the given cells
change, and each stage evaluates Hamiltonians only there (so a stage costs
``len(cells)`` Hamiltonians). Orders 1, 2, 3 are the Shu-Osher TVD schemes.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from .cell_index import named_copy

try:
    import numba as nb
    from numba import prange
except ImportError:  # pragma: no cover
    nb = None
    prange = range

__all__ = ["tvd_rk_update", "euler_update_leaky", "euler_update_all", "kernel_update", "RK_ORDERS", "TIME_STEPS", "cfl_time_step", "local_time_steps"]

RK_ORDERS = (1, 2, 3)

#: ``uniform``: one step per iteration from the CFL bound of the active cells;
#: ``local``: every cell its own CFL step (steady-state iteration: the fixed
#: point, hence the kernel, is the same; intermediate values are not a time slice)
TIME_STEPS = ("uniform", "local")

Rate = Callable[[np.ndarray, np.ndarray], np.ndarray]


def cfl_time_step(cfl: float, cfl_rate: float, max_dt: float | None = None) -> float:
    """``cfl / max(sum_i alpha_i / h_i)``, optionally capped at ``max_dt``."""
    dt = cfl / cfl_rate if cfl_rate > 0 else np.inf
    if max_dt is not None:
        dt = min(dt, max_dt)
    if not np.isfinite(dt):
        raise ValueError("time step: the dynamics are zero everywhere active; set max_dt")
    return float(dt)


def local_time_steps(cfl: float, cfl_rate: np.ndarray, max_dt: float | None = None) -> np.ndarray:
    """Per-cell steps ``cfl / (sum_i alpha_i / h_i)`` (0 where nothing moves), optionally capped."""
    rate = np.asarray(cfl_rate, dtype=float)
    dt = np.divide(cfl, rate, out=np.zeros_like(rate), where=rate > 0)
    if max_dt is not None:
        np.minimum(dt, max_dt, out=dt)
    return dt


def tvd_rk_update(values: np.ndarray, cells: np.ndarray, rate: Rate, dt, order: int,
                  first_rate: np.ndarray | None = None, whole_grid: bool = False) -> int:
    """Advance ``values`` (flat, in place) at ``cells`` by one TVD-RK step of ``order``.

    ``rate(values, cells)`` returns the time derivative at ``cells``; pass
    ``first_rate`` when the first stage was already evaluated. ``dt`` is a
    number or one step per cell (local time stepping). ``whole_grid``: ``cells``
    is ``arange(values.size)`` (the global solver), so the values are read and
    written whole instead of through the index (the same numbers; an indexed
    store of every cell of a 75x75 grid took 30 us). Returns the number of
    Hamiltonians evaluated here.
    """
    if order not in RK_ORDERS:
        raise ValueError(f"rk_order: must be one of {RK_ORDERS}, got {order!r}")
    at = slice(None) if whole_grid else cells
    count = 0
    if first_rate is None:
        first_rate = rate(values, cells)
        count += cells.size
    v0 = values[at].copy() if whole_grid else values[at]
    values[at] = v0 + dt * first_rate
    if order == 1:
        return count
    k = rate(values, cells)
    count += cells.size
    if order == 2:
        values[at] = 0.5 * v0 + 0.5 * (values[at] + dt * k)
        return count
    values[at] = 0.75 * v0 + 0.25 * (values[at] + dt * k)
    k = rate(values, cells)
    count += cells.size
    values[at] = v0 / 3.0 + (2.0 / 3.0) * (values[at] + dt * k)
    return count


#: cells per block of the march's RK1 pass
_EULER_BLOCK = 4096


def _euler_leaky_py(values, cells, ham, cfl_rate, tol, cfl, max_dt, local, leaky_out, marking, flags, eval_set,
                    eval_keep, last_eval, low_set, last_low, stamp):
    """The march's RK1 pass (:func:`euler_update_leaky`) by blocks of cells: the largest CFL rate, the
    count of leaky cells and of non-finite Hamiltonians per block; then, when every Hamiltonian is
    finite, each block's updates written from its offset in ``leaky_out`` (the leaky cells in the
    order of ``cells``) and, with ``marking``, the march's per-cell marks (:class:`~march_ros.dilation.CellFlags`)
    of its cells: at every evaluated cell ``flags = (flags | eval_set) & eval_keep`` and
    ``last_eval = stamp``; with ``marking == 2`` at every leaky cell also ``flags |= low_set`` and
    ``last_low = stamp``. The serial build runs the blocks in turn, the threaded one on threads: the
    same numbers. Returns ``(leaky cells, change of the kernel count, smallest dt, non-finite
    Hamiltonians)``; with any non-finite Hamiltonian nothing is written."""
    m = cells.size
    nblk = (m + _EULER_BLOCK - 1) // _EULER_BLOCK
    tops = np.zeros(nblk)
    counts = np.zeros(nblk, dtype=np.int64)
    bads = np.zeros(nblk, dtype=np.int64)
    for b in prange(nblk):
        t0 = b * _EULER_BLOCK
        t1 = min(m, t0 + _EULER_BLOCK)
        top = 0.0
        k = 0
        bad = 0
        for t in range(t0, t1):
            if cfl_rate[t] > top:
                top = cfl_rate[t]
            h = ham[t]
            if h < -tol:
                k += 1
            if not np.isfinite(h):
                bad += 1
        tops[b] = top
        counts[b] = k
        bads[b] = bad
    nbad = 0
    for b in range(nblk):
        nbad += bads[b]
    if nbad > 0:
        return 0, 0, np.inf, nbad
    dt_uniform = 0.0
    if not local:
        top = 0.0
        for b in range(nblk):
            if tops[b] > top:
                top = tops[b]
        dt_uniform = cfl / top if top > 0 else np.inf
        if max_dt > 0:
            dt_uniform = min(dt_uniform, max_dt)
    offsets = np.zeros(nblk, dtype=np.int64)
    for b in range(1, nblk):
        offsets[b] = offsets[b - 1] + counts[b - 1]
    gains = np.zeros(nblk, dtype=np.int64)
    dt_mins = np.full(nblk, np.inf)
    for b in prange(nblk):
        t0 = b * _EULER_BLOCK
        t1 = min(m, t0 + _EULER_BLOCK)
        k = offsets[b]
        gained = 0
        dt_min = np.inf
        for t in range(t0, t1):
            c = cells[t]
            if marking > 0:
                flags[c] = (flags[c] | eval_set) & eval_keep
                last_eval[c] = stamp
            h = ham[t]
            if not h < -tol:
                continue
            if marking == 2:
                flags[c] |= low_set
                last_low[c] = stamp
            if local:
                r = cfl_rate[t]
                dt = cfl / r if r > 0 else 0.0
                if max_dt > 0:
                    dt = min(dt, max_dt)
            else:
                dt = dt_uniform
            v0 = values[c]
            v1 = v0 + dt * h
            values[c] = v1
            gained += (1 if v1 >= 0 else 0) - (1 if v0 >= 0 else 0)
            dt_min = min(dt_min, dt)
            leaky_out[k] = c
            k += 1
        gains[b] = gained
        dt_mins[b] = dt_min
    k = 0
    for b in range(nblk):
        k += counts[b]
    return k, gains.sum(), dt_mins.min() if nblk else np.inf, 0


if nb is not None:
    _euler_leaky = nb.njit(cache=True)(_euler_leaky_py)
    _euler_leaky_threaded = nb.njit(cache=True, parallel=True)(named_copy(_euler_leaky_py, "_euler_leaky_threaded_py"))
else:  # pragma: no cover
    _euler_leaky = _euler_leaky_threaded = _euler_leaky_py

#: from this many evaluated cells the march's RK1 pass runs on threads (the same numbers)
EULER_PARALLEL_MIN_CELLS = 50_000

_NO_BYTES = np.zeros(1, dtype=np.uint8)


def euler_update_leaky(values: np.ndarray, cells: np.ndarray, ham: np.ndarray, cfl_rate: np.ndarray, tol: float,
                       cfl: float, max_dt: float | None, local: bool, marks: tuple | None = None,
                       non_finite: Callable[[np.ndarray, np.ndarray], None] | None = None
                       ) -> tuple[np.ndarray, int, float]:
    """The march's TVD-RK1 step in one compiled pass over the evaluated ``cells``.

    The leaky cells (``ham < -tol``) get ``V += dt * ham`` with ``dt`` from
    :func:`local_time_steps` (``local``) or :func:`cfl_time_step` over all the
    evaluated cells, the same arithmetic as :func:`tvd_rk_update` of order 1; from
    ``EULER_PARALLEL_MIN_CELLS`` cells on threads, block by block (the same numbers).
    ``marks``: :meth:`~march_ros.dilation.CellFlags.iteration_marks`, the march's per-cell marks of
    the evaluated (and lowered) cells, written in the same pass. A NaN or infinite Hamiltonian is
    never read as "not leaky": nothing is written and ``non_finite(ham, cells)`` is called, which
    raises (None: a ValueError naming the first such cell).
    Returns ``(leaky cells, change of the kernel count, smallest dt used)``.
    """
    out = np.empty(cells.size, dtype=np.int64)
    kernel = _euler_leaky_threaded if cells.size >= EULER_PARALLEL_MIN_CELLS else _euler_leaky
    if marks is None:
        marks = (0, _NO_BYTES, 0, 255, _NO_BYTES, 0, _NO_BYTES, 0)
    marking, flags, eval_set, eval_keep, last_eval, low_set, last_low, stamp = marks
    k, gained, dt_min, bad = kernel(values, np.ascontiguousarray(cells, dtype=np.int64), ham, cfl_rate, float(tol),
                                    float(cfl), float(max_dt) if max_dt is not None else 0.0, bool(local), out,
                                    int(marking), flags, np.uint8(eval_set), np.uint8(eval_keep), last_eval,
                                    np.uint8(low_set), last_low, np.uint8(stamp))
    if bad:
        if non_finite is not None:
            non_finite(ham, cells)
        first = int(cells[int(np.flatnonzero(~np.isfinite(ham))[0])])
        raise ValueError(f"{int(bad)} non-finite Hamiltonians (first at cell {first}); check the system's "
                         "f/g/k and the values near that cell")
    if k and not np.isfinite(dt_min):
        raise ValueError("time step: the dynamics are zero everywhere active; set max_dt")
    return out[:k].copy(), int(gained), float(dt_min) if k else 0.0


def _euler_all_py(values, rate, dt, per_cell, kernel):
    """``values += dt * rate`` at every cell (``per_cell``: ``dt[c]``, else ``dt[0]``), and ``kernel``
    (``values >= 0``, bool) brought up to date; returns whether it changed and the new count."""
    changed = False
    count = 0
    for c in range(values.size):
        v1 = values[c] + (dt[c] if per_cell else dt[0]) * rate[c]
        values[c] = v1
        k = v1 >= 0
        if k != kernel[c]:
            changed = True
            kernel[c] = k
        count += 1 if k else 0
    return changed, count


def _kernel_update_py(values, kernel):
    """``kernel`` (bool) set to ``values >= 0``; returns whether it changed and the new count."""
    changed = False
    count = 0
    for c in range(values.size):
        k = values[c] >= 0
        if k != kernel[c]:
            changed = True
            kernel[c] = k
        count += 1 if k else 0
    return changed, count


_euler_all = nb.njit(cache=True)(_euler_all_py) if nb is not None else None
_kernel_update = nb.njit(cache=True)(_kernel_update_py) if nb is not None else None


def euler_update_all(values: np.ndarray, rate: np.ndarray, dt, kernel: np.ndarray) -> tuple[bool, int]:
    """The global solver's TVD-RK1 step on every cell of the flat ``values`` in one compiled pass:
    ``values + dt * rate`` (``dt`` a number or one step per cell), the arithmetic of
    :func:`tvd_rk_update` of order 1, with the kernel mask ``kernel`` (``values >= 0``) updated in
    the same pass. Returns ``(the kernel changed, kernel cells)``."""
    step = np.ascontiguousarray(np.atleast_1d(np.asarray(dt, dtype=np.float64)))
    if _euler_all is None:  # pragma: no cover
        values[:] = values + dt * rate
        return kernel_update(values, kernel)
    changed, count = _euler_all(values, np.ascontiguousarray(rate, dtype=np.float64), step, step.size > 1, kernel)
    return bool(changed), int(count)


def kernel_update(values: np.ndarray, kernel: np.ndarray) -> tuple[bool, int]:
    """Set the bool mask ``kernel`` to ``values >= 0`` (flat); returns ``(it changed, kernel cells)``."""
    if _kernel_update is None:  # pragma: no cover
        new = values >= 0
        changed = bool(np.any(new != kernel))
        kernel[:] = new
        return changed, int(np.count_nonzero(new))
    changed, count = _kernel_update(values, kernel)
    return bool(changed), int(count)
