"""``f``, ``g``, ``k`` of a control-affine system at grid cells, computed once per cell.

The march evaluates the same band cells hundreds of times; their dynamics do not
change (the systems are time-invariant), so :class:`DynamicsTable` keeps them in
grid-sized arrays and computes a cell's ``f(x)``, ``g(x)``, ``k(x)`` the first
time it is asked for. The compiled Hamiltonian kernel then reads them by flat
cell index. The work is still in the cells asked for (each at most once); the
memory is ``grid.size * n * (1 + m + d)`` floats, so the table is only used
when that fits in ``max_bytes`` (see :meth:`fits`). A grid of at most
``FILL_ALL_CELLS`` cells is filled whole at the first miss: one call of the
system's ``f``, ``g``, ``k`` instead of one per iteration (a warm-started march on
101x101x64 spent 0.3 s in about 300 small fills). The values are the same either
way: the systems' ``f``, ``g``, ``k`` are elementwise in the states.

A table made ``with_llf_rates`` also keeps, per cell, what the LF block kernel (WENO5 or first
order with ``llf``) derives from ``f``, ``g``, ``k`` alone: the local Lax-Friedrichs coefficients
``alpha_i`` (the largest speed along each axis over the control and disturbance box) and the CFL
rate ``sum_i alpha_i / h_i``, computed when the cell's dynamics are, with the kernel's arithmetic
(the same bits). The kernel then reads ``n + 1`` numbers per cell in place of ``n (1 + 2 m + 2 d)``
multiply-adds and ``n`` divisions; the table grows by ``8 (n + 1)`` bytes per cell
(:meth:`DynamicsTable.nbytes`).
"""
from __future__ import annotations

import numpy as np

from .dynamics import ControlAffineDynamics
from .grid import Grid

try:
    import numba as nb
except ImportError:  # pragma: no cover
    nb = None

__all__ = ["DynamicsTable", "dynamics_arrays", "kernel_bounds", "DEFAULT_MAX_BYTES"]

#: grids of at most this many cells are filled whole at the first miss
FILL_ALL_CELLS = 1 << 21

#: from this many cells the compiled cell function fills the table on threads
_COMPILED_FILL_THREADED_CELLS = 50_000

#: largest table the evaluator builds by default (1 GiB: the 75x41x75x41 quadcopter needs 0.91 GB)
DEFAULT_MAX_BYTES = 1 << 30


def dynamics_arrays(dynamics: ControlAffineDynamics, x, m: int, out=None):
    """``f (n, M)``, ``g (n, m, M)``, ``k (n, d, M)`` at coordinates ``x`` (scalars broadcast);
    ``out``: the three arrays to write them into (else new ones)."""
    n, nu, nd = dynamics.state_dim, dynamics.control_dim, dynamics.disturbance_dim
    f = np.empty((n, m)) if out is None else out[0]
    for i, fi in enumerate(dynamics.f(x)):
        f[i] = fi
    g = np.empty((n, nu, m)) if out is None else out[1]
    for i, row in enumerate(dynamics.g(x)):
        for j, gij in enumerate(row):
            g[i, j] = gij
    k = np.empty((n, nd, m)) if out is None else out[2]
    for i, row in enumerate(dynamics.k(x)):
        for j, kij in enumerate(row):
            k[i, j] = kij
    return f, g, k


def _unknown_py(cells, known, out):
    """Write the cells with ``known[c] == False`` to ``out``; return how many."""
    k = 0
    for t in range(cells.size):
        c = cells[t]
        if not known[c]:
            out[k] = c
            k += 1
    return k


_unknown = nb.njit(cache=True)(_unknown_py) if nb is not None else None


def kernel_bounds(dynamics: ControlAffineDynamics) -> tuple[np.ndarray, ...]:
    """``(control_lo, control_hi, disturbance_lo, disturbance_hi)`` as the kernels take them (float64,
    at least 1-D)."""
    return tuple(np.atleast_1d(np.asarray(b, dtype=np.float64)) for b in
                 (dynamics.control_lo, dynamics.control_hi, dynamics.disturbance_lo, dynamics.disturbance_hi))


class DynamicsTable:
    """Grid-sized ``f (n, N)``, ``g (n, m, N)``, ``k (n, d, N)``, filled cell by cell on first use (by the
    system's compiled cell function when it has one, else by its numpy ``f``, ``g``, ``k``);
    ``with_llf_rates``: also ``alpha (n, N)`` and ``rate (N,)``, the LF block kernel's local LF
    coefficients and CFL rates for the bounds the dynamics had when the table was made."""

    def __init__(self, grid: Grid, dynamics: ControlAffineDynamics, with_llf_rates: bool = False):
        n, nu, nd = dynamics.state_dim, dynamics.control_dim, dynamics.disturbance_dim
        self.grid = grid
        self.dynamics = dynamics
        self.f = np.empty((n, grid.size))
        self.g = np.empty((n, nu, grid.size))
        self.k = np.empty((n, nd, grid.size))
        self.known = np.zeros(grid.size, dtype=bool)
        #: cells whose dynamics were computed so far
        self.computed = 0
        self.alpha = np.empty((n, grid.size)) if with_llf_rates else None
        self.rate = np.empty(grid.size) if with_llf_rates else None
        self._rate_bounds = kernel_bounds(dynamics) if with_llf_rates else None
        #: the bounds as nested tuples of floats: compared at every call (cheaper than four array_equal)
        self._rate_key = None if self._rate_bounds is None else tuple(b.tolist() for b in self._rate_bounds)
        self._spacing = np.ascontiguousarray(grid.spacing, dtype=np.float64)
        self._float32 = None  # float32_arrays(), made once the table is whole

    @staticmethod
    def nbytes(grid: Grid, dynamics: ControlAffineDynamics, with_llf_rates: bool = False) -> int:
        """Memory the table of ``dynamics`` on ``grid`` takes."""
        n = dynamics.state_dim
        per_cell = 8 * n * (1 + dynamics.control_dim + dynamics.disturbance_dim) + 1
        return int(grid.size) * (per_cell + (8 * (n + 1) if with_llf_rates else 0))

    @classmethod
    def fits(cls, grid: Grid, dynamics: ControlAffineDynamics, max_bytes: int = DEFAULT_MAX_BYTES,
             with_llf_rates: bool = False) -> bool:
        """Whether the table is at most ``max_bytes``."""
        return cls.nbytes(grid, dynamics, with_llf_rates) <= max_bytes

    def llf_rates(self, ulo: np.ndarray, uhi: np.ndarray, dlo: np.ndarray,
                  dhi: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """``(alpha, rate)`` when the table keeps them and they are those of these bounds (the ones
        the kernel is given), else None: the kernel then computes them itself."""
        if self._rate_bounds is None:
            return None
        if self._rate_key != tuple(np.asarray(b, dtype=np.float64).tolist() for b in (ulo, uhi, dlo, dhi)):
            return None
        return self.alpha, self.rate

    def float32_arrays(self, ulo: np.ndarray, uhi: np.ndarray, dlo: np.ndarray,
                       dhi: np.ndarray) -> tuple | None:
        """``(f, g, k, alpha, ulo, uhi, dlo, dhi)`` rounded to float32, for the LF block kernel's float32
        Hamiltonian (``solver.precision: float32``), when every cell is known and the table keeps the LF
        rates of these bounds; else None (the kernel then computes the Hamiltonian in float64). Made once
        (a whole table does not change) and kept until :meth:`release_float32`: ``4 n (2 + m + d)`` bytes
        per cell more, not counted by :meth:`fits`. The CFL rates stay the float64 ``rate``."""
        if self.computed != self.known.size or self.llf_rates(ulo, uhi, dlo, dhi) is None:
            return None
        if self._float32 is None:
            self._float32 = tuple(np.ascontiguousarray(a, dtype=np.float32) for a in
                                  (self.f, self.g, self.k, self.alpha, *self._rate_bounds))
        return self._float32

    def release_float32(self) -> None:
        """Drop the float32 copy of :meth:`float32_arrays` (made again when asked for)."""
        self._float32 = None

    def _fill_rates(self, cells: np.ndarray) -> None:
        if self.alpha is None:
            return
        from . import fused_derivatives as fused

        ulo, uhi, dlo, dhi = self._rate_bounds
        fused.fill_llf_rates(cells, self.f, self.g, self.k, ulo, uhi, dlo, dhi, self._spacing, self.alpha,
                             self.rate)

    def _compute(self, cells: np.ndarray, coordinates, out: tuple | None = None) -> tuple:
        """``f``, ``g``, ``k`` of ``cells`` (into ``out`` when given): from the system's compiled cell
        function when it has one (threaded for large sets; numpy's values to the bit,
        ``test/engine/test_cell_dynamics.py``), else from its numpy ``f``, ``g``, ``k`` at
        ``coordinates(cells)``."""
        from .cell_dynamics import cell_arrays, compiled_dynamics

        dyn = self.dynamics
        cell = compiled_dynamics(dyn)
        if cell is None:
            return dynamics_arrays(dyn, list(coordinates(cells)), cells.size, out=out)
        params = np.ascontiguousarray(dyn.cell_parameters(), dtype=np.float64).reshape(-1)
        return cell_arrays(cell[0], params, cells, self.grid, dyn.control_dim, dyn.disturbance_dim,
                           threaded=cells.size >= _COMPILED_FILL_THREADED_CELLS, out=out)

    def ensure(self, cells: np.ndarray, coordinates) -> None:
        """Compute the dynamics of those ``cells`` not seen before; ``coordinates(cells) -> (n, M)``."""
        if self.computed == self.known.size:  # every cell known (the band is the whole grid): no scan
            return
        if _unknown is not None:
            out = np.empty(cells.size, dtype=np.int64)
            new = out[:_unknown(np.ascontiguousarray(cells, dtype=np.int64), self.known, out)]
        else:  # pragma: no cover
            new = cells[~self.known[cells]]
        if new.size == 0:
            return
        if self.computed == 0 and self.known.size <= FILL_ALL_CELLS:  # the whole table, written in place
            every = np.arange(self.known.size, dtype=np.int64)
            self._compute(every, coordinates, out=(self.f, self.g, self.k))
            self._fill_rates(every)
            self.known[:] = True
            self.computed = int(self.known.size)
            return
        f, g, k = self._compute(new, coordinates)
        self.f[:, new] = f
        self.g[:, :, new] = g
        self.k[:, :, new] = k
        self._fill_rates(new)
        self.known[new] = True
        self.computed += int(new.size)
