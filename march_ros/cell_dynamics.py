"""Compiled per-cell dynamics: ``f``, ``g``, ``k`` of the evaluated cells from their coordinates.

A system with a :attr:`~march_ros.dynamics.ControlAffineDynamics.cell_function` (every built-in
system) has the dynamics of the cells a Hamiltonian call evaluates computed by :func:`cell_arrays`
(compiled, threaded for large calls) into per-cell arrays that the Hamiltonian kernel reads as it
reads the per-cell arrays of the numpy path, so no grid-sized
:class:`~march_ros.dynamics_table.DynamicsTable` (``grid.size * n * (1 + m + d)`` floats) is needed and
the Hamiltonians are the table's to the bit (the kernel runs the same loop). The fill is compiled once,
with numba's on-disk cache, for all the functions of :data:`CELL_FUNCTIONS`, dispatched by number
(numba caches neither a function that takes a compiled function as an argument nor one built in a
closure). A system whose cell function is not listed here (a user system), or that overrides ``f``,
``g`` or ``k`` of the class that defined it, keeps the table.

numba's cache of a function is keyed by the hash of its own source file, not of the files of the
functions it calls (nor of its decorator's options): :func:`stamp_with_dependencies` makes the caches of
this module's functions depend on the system modules and ``dynamics.py`` (:func:`~march_ros.dynamics.jit_cell`)
too, so that editing a cell function recompiles what inlines it.
"""
from __future__ import annotations

import hashlib
import os
import sys

import numpy as np

from .cell_index import named_copy as _named_copy
from .dynamics import ControlAffineDynamics
from .systems import (cruise, double_integrator, double_integrator_unstable, planar_quadrotor, quadcopter,
                      rotating_drift, unicycle)

try:
    import numba as nb
except ImportError:  # pragma: no cover
    nb = None

__all__ = ["CELL_FUNCTIONS", "cell_dynamics", "block_dynamics", "cell_arrays", "compiled_dynamics",
           "stamp_with_dependencies", "AVAILABLE"]

AVAILABLE = nb is not None
_BLOCK = 2048
_MODULES = (cruise, quadcopter, unicycle, double_integrator, double_integrator_unstable, rotating_drift,
            planar_quadrotor)
#: the cell functions the kernel knows; a system's number is its place here
CELL_FUNCTIONS = (cruise.cruise_cell, quadcopter.quadcopter_cell, unicycle.unicycle_cell,
                  double_integrator.double_integrator_cell,
                  double_integrator_unstable.double_integrator_unstable_cell, rotating_drift.rotating_drift_cell,
                  planar_quadrotor.planar_quadrotor_cell)
#: the files the machine code of this module's compiled functions depends on besides this one
DEPENDENCIES = tuple(os.path.abspath(m.__file__) for m in _MODULES) + (os.path.abspath(sys.modules[
    ControlAffineDynamics.__module__].__file__),)


def _file_hash(path: str) -> bytes:
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).digest()


def stamp_with_dependencies(module_file: str, dependencies=DEPENDENCIES) -> bool:
    """Make numba's cache of the functions of ``module_file`` also depend on the contents of
    ``dependencies`` (the files of the compiled functions they call). Call before their ``njit``
    decorators run. Returns False when numba's cache internals are not the expected ones (the cache
    then depends on ``module_file`` alone, numba's default)."""
    if not AVAILABLE:
        return False
    try:
        from numba.core import caching
        base_user, base_tree = caching.UserProvidedCacheLocator, caching.InTreeCacheLocator
        impl = caching.CacheImpl
    except (ImportError, AttributeError):  # pragma: no cover
        return False
    target = os.path.abspath(module_file)
    deps = tuple(dependencies)

    class _Stamped:
        def get_source_stamp(self):
            return (super().get_source_stamp(), *(_file_hash(f) for f in deps))

    class _UserProvided(_Stamped, base_user):
        @classmethod
        def from_function(cls, py_func, py_file):
            return super().from_function(py_func, py_file) if os.path.abspath(py_file) == target else None

    class _InTree(_Stamped, base_tree):
        @classmethod
        def from_function(cls, py_func, py_file):
            from numba.core import config

            if config.CACHE_DIR or os.path.abspath(py_file) != target:
                return None
            return super().from_function(py_func, py_file)

    impl._locator_classes[0:0] = [_UserProvided, _InTree]
    return True


# before the njit decorators below: their caches also depend on the cell functions' files
stamp_with_dependencies(__file__)

if AVAILABLE:
    _c0, _c1, _c2, _c3, _c4, _c5, _c6 = CELL_FUNCTIONS

    @nb.njit(cache=True, fastmath=False, inline="always", error_model="numpy")
    def cell_dynamics(sid, x, p, f, g, k):
        """Write ``f (n,)``, ``g (n, m)``, ``k (n, d)`` of system number ``sid`` at state ``x``."""
        if sid == 0:
            _c0(x, p, f, g, k)
        elif sid == 1:
            _c1(x, p, f, g, k)
        elif sid == 2:
            _c2(x, p, f, g, k)
        elif sid == 3:
            _c3(x, p, f, g, k)
        elif sid == 4:
            _c4(x, p, f, g, k)
        elif sid == 5:
            _c5(x, p, f, g, k)
        elif sid == 6:
            _c6(x, p, f, g, k)

    @nb.njit(cache=True, fastmath=False, inline="always", error_model="numpy")
    def _state(c, prev, shape, lo, h, idx, x):
        """Multi-index (C order) and coordinates ``lo + h * index`` of flat cell ``c``; ``idx`` holds
        the index of ``prev`` (the next cell in C order is a carry, no division)."""
        if c == prev + 1:
            d = shape.size - 1
            idx[d] += 1
            while idx[d] == shape[d] and d > 0:
                idx[d] = 0
                d -= 1
                idx[d] += 1
        else:
            rem = c
            for d in range(shape.size - 1, -1, -1):
                q = rem // shape[d]
                idx[d] = rem - q * shape[d]
                rem = q
        for d in range(shape.size):
            x[d] = lo[d] + h[d] * idx[d]

    @nb.njit(cache=True, fastmath=False, inline="always", error_model="numpy")
    def _store(col, f1, g1, k1, fa, ga, ka):
        for i in range(f1.size):
            fa[i, col] = f1[i]
            for j in range(g1.shape[1]):
                ga[i, j, col] = g1[i, j]
            for j in range(k1.shape[1]):
                ka[i, j, col] = k1[i, j]

    @nb.njit(cache=True, fastmath=False, error_model="numpy")
    def block_dynamics(sid, cells, t0, t1, shape, lo, h, p, fa, ga, ka):
        """f, g, k of system number ``sid`` at ``cells[t0:t1]`` into the columns ``t0 .. t1`` of
        ``fa (n, M)``, ``ga (n, m, M)``, ``ka (n, d, M)``, from each cell's coordinates (grid corner
        ``lo``, spacing ``h``) computed in the arithmetic of the numpy path (``fastmath=False``: no
        fused multiply-add). The system is chosen once per block and its cell function inlined into
        the loop (a call per cell, or a choice per cell, cost more than the dynamics: numba counts the
        references of every array passed)."""
        n = shape.size
        idx = np.empty(n, dtype=np.int64)
        xs = np.empty(n)
        f1 = np.empty(n)
        g1 = np.empty((n, ga.shape[1]))
        k1 = np.empty((n, ka.shape[1]))
        if sid == 0:
            for t in range(t0, t1):
                _state(cells[t], cells[t - 1] if t > t0 else -2, shape, lo, h, idx, xs)
                _c0(xs, p, f1, g1, k1)
                _store(t, f1, g1, k1, fa, ga, ka)
        elif sid == 1:
            for t in range(t0, t1):
                _state(cells[t], cells[t - 1] if t > t0 else -2, shape, lo, h, idx, xs)
                _c1(xs, p, f1, g1, k1)
                _store(t, f1, g1, k1, fa, ga, ka)
        elif sid == 2:
            for t in range(t0, t1):
                _state(cells[t], cells[t - 1] if t > t0 else -2, shape, lo, h, idx, xs)
                _c2(xs, p, f1, g1, k1)
                _store(t, f1, g1, k1, fa, ga, ka)
        elif sid == 3:
            for t in range(t0, t1):
                _state(cells[t], cells[t - 1] if t > t0 else -2, shape, lo, h, idx, xs)
                _c3(xs, p, f1, g1, k1)
                _store(t, f1, g1, k1, fa, ga, ka)
        elif sid == 4:
            for t in range(t0, t1):
                _state(cells[t], cells[t - 1] if t > t0 else -2, shape, lo, h, idx, xs)
                _c4(xs, p, f1, g1, k1)
                _store(t, f1, g1, k1, fa, ga, ka)
        elif sid == 5:
            for t in range(t0, t1):
                _state(cells[t], cells[t - 1] if t > t0 else -2, shape, lo, h, idx, xs)
                _c5(xs, p, f1, g1, k1)
                _store(t, f1, g1, k1, fa, ga, ka)
        elif sid == 6:
            for t in range(t0, t1):
                _state(cells[t], cells[t - 1] if t > t0 else -2, shape, lo, h, idx, xs)
                _c6(xs, p, f1, g1, k1)
                _store(t, f1, g1, k1, fa, ga, ka)

    def _cell_arrays_py(sid, cells, shape, lo, h, p, fa, ga, ka):
        m = cells.size
        for blk in nb.prange((m + _BLOCK - 1) // _BLOCK):
            block_dynamics(sid, cells, blk * _BLOCK, min(m, (blk + 1) * _BLOCK), shape, lo, h, p, fa, ga, ka)

    _cell_arrays_serial = nb.njit(cache=True, fastmath=False, error_model="numpy")(_cell_arrays_py)
    _cell_arrays_parallel = nb.njit(cache=True, parallel=True, fastmath=False, error_model="numpy")(
        _named_copy(_cell_arrays_py, "_cell_arrays_py_threaded"))
else:  # pragma: no cover
    cell_dynamics = block_dynamics = None


def cell_arrays(sid: int, params: np.ndarray, cells: np.ndarray, grid, nu: int, nd: int, threaded: bool = False,
                arrays: tuple | None = None, out: tuple | None = None):
    """Per-cell ``f (n, M)``, ``g (n, m, M)``, ``k (n, d, M)`` of system number ``sid`` (parameters
    ``params``) at flat ``cells`` of ``grid``: what :func:`~march_ros.dynamics_table.dynamics_arrays` gives
    at the cells' coordinates, to the bit, from the compiled cell function. ``arrays``: the grid's
    ``(shape, lo, spacing)`` as int64 and float64 arrays (None: made here). ``out``: the three arrays
    to write them into (column ``t`` for ``cells[t]``; else new ones)."""
    n, m = grid.ndim, cells.size
    f, g, k = (np.empty((n, m)), np.empty((n, nu, m)), np.empty((n, nd, m))) if out is None else out
    if arrays is None:
        arrays = (np.asarray(grid.shape, dtype=np.int64), np.asarray(grid.lo, dtype=np.float64), grid.spacing)
    shape, lo, h = arrays
    run = _cell_arrays_parallel if threaded else _cell_arrays_serial
    run(int(sid), np.ascontiguousarray(cells, dtype=np.int64), shape, lo, h, params, f, g, k)
    return f, g, k


def compiled_dynamics(dynamics: ControlAffineDynamics) -> tuple[int, np.ndarray] | None:
    """``(number, parameters)`` of the system's compiled cell function for the kernel, or None when it
    has none the kernel knows, or overrides ``f``, ``g``, ``k`` or ``cell_parameters`` of the class that
    defined it, in a subclass or on the instance (e.g. ``self.f = ...`` in ``__init__``: the numpy
    functions are then the system's, and the table is filled from them)."""
    if not AVAILABLE:
        return None
    if any(name in vars(dynamics) for name in ("f", "g", "k", "cell_parameters", "cell_function")):
        return None
    cls = type(dynamics)
    fn = getattr(cls, "cell_function", None)
    if fn is None:
        return None
    sid = next((i for i, c in enumerate(CELL_FUNCTIONS) if c is fn), None)
    if sid is None:
        return None
    owner = next(c for c in cls.__mro__ if "cell_function" in c.__dict__)
    if any(getattr(cls, name) is not getattr(owner, name) for name in ("f", "g", "k", "cell_parameters")):
        return None
    return sid, np.ascontiguousarray(dynamics.cell_parameters(), dtype=np.float64).reshape(-1)
