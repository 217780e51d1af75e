"""Compiled per-cell dynamics: ``f``, ``g``, ``k`` computed inside the Hamiltonian kernel.

A system with a :attr:`~march_ros.dynamics.ControlAffineDynamics.cell_function` (every built-in
system) has its dynamics computed in the compiled kernel from each cell's coordinates, so the
kernel needs no grid-sized :class:`~march_ros.dynamics_table.DynamicsTable` (``grid.size * n *
(1 + m + d)`` floats). The kernel is compiled once, with numba's on-disk cache, for all of them: it
calls :func:`cell_dynamics` with the system's number in :data:`CELL_FUNCTIONS` (numba caches
neither a kernel that takes a compiled function as an argument nor one built in a closure, so the
functions are dispatched by number). A system whose cell function is not listed here (a user
system), or that overrides ``f``, ``g`` or ``k`` of the class that defined it, keeps the table.

numba's cache of a function is keyed by the hash of its own source file, not of the files of the
functions it calls: :func:`stamp_with_dependencies` makes the caches of the kernel module's functions
depend on this module and the system modules too, so that editing a cell function recompiles the
kernel.
"""
from __future__ import annotations

import hashlib
import os

import numpy as np

from .dynamics import ControlAffineDynamics
from .systems import cruise, double_integrator, double_integrator_unstable, quadcopter, rotating_drift, unicycle

try:
    import numba as nb
except ImportError:  # pragma: no cover
    nb = None

__all__ = ["CELL_FUNCTIONS", "cell_dynamics", "compiled_dynamics", "stamp_with_dependencies", "AVAILABLE"]

AVAILABLE = nb is not None
_MODULES = (cruise, quadcopter, unicycle, double_integrator, double_integrator_unstable, rotating_drift)
#: the cell functions the kernel knows; a system's number is its place here
CELL_FUNCTIONS = (cruise.cruise_cell, quadcopter.quadcopter_cell, unicycle.unicycle_cell,
                  double_integrator.double_integrator_cell,
                  double_integrator_unstable.double_integrator_unstable_cell, rotating_drift.rotating_drift_cell)
#: the files the compiled kernel's machine code depends on besides its own
DEPENDENCIES = tuple(os.path.abspath(m.__file__) for m in (*_MODULES,)) + (os.path.abspath(__file__),)

if AVAILABLE:
    _c0, _c1, _c2, _c3, _c4, _c5 = CELL_FUNCTIONS

    @nb.njit(cache=True, fastmath=False, error_model="numpy")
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
else:  # pragma: no cover
    cell_dynamics = None


def compiled_dynamics(dynamics: ControlAffineDynamics) -> tuple[int, np.ndarray] | None:
    """``(number, parameters)`` of the system's compiled cell function for the kernel, or None when it
    has none the kernel knows (or overrides ``f``, ``g`` or ``k`` of the class that defined it)."""
    if not AVAILABLE:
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
