"""The one evaluation core: numerical Hamiltonians at a given set of cells.

:class:`HamiltonianEvaluator` gathers each cell's stencil by flat index
(periodic axes wrap, other axes are extrapolated past the edge), forms the
upwind derivatives of the chosen scheme, and returns the local Lax-Friedrichs
numerical Hamiltonian

    H_num = H(x, (p+ + p-)/2) + sum_i alpha_i(x) (p+_i - p-_i) / 2,

with ``alpha_i(x) = max_{u,d} |x_i'|`` evaluated at the cell itself (local,
not global, Lax-Friedrichs: a global alpha over-dissipates). The work done is
proportional to the number of cells asked for, never to the grid size: every
solver (global, local, march) and the certificate call this one class.

Sign convention: values evolve backwards in time as ``V <- V + dt * min(0, H_num)``
(viability: a cell loses value when even the best control flows to lower values).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .dynamics import ControlAffineDynamics
from .finite_differences import Scheme, get_scheme
from .grid import Grid
from . import dilation
from . import fused_derivatives as fused

__all__ = ["HamiltonianEvaluator", "Evaluation", "BOUNDARY_CONDITIONS"]

#: how values are continued past a non-periodic edge
BOUNDARY_CONDITIONS = ("linear", "away_from_zero")

CHUNK = 1 << 17


@dataclass
class Evaluation:
    """Numerical Hamiltonian at some cells and the CFL rate ``sum_i alpha_i / h_i`` there."""

    hamiltonian: np.ndarray
    cfl_rate: np.ndarray


class HamiltonianEvaluator:
    """Evaluate numerical Hamiltonians of ``dynamics`` on ``grid`` at chosen cells.

    Args:
        grid: the state grid.
        dynamics: a control-affine system with ``state_dim == grid.ndim``.
        scheme: ``first``, ``eno2``, ``weno3`` or ``weno5``.
        boundary: ``linear`` (linear extrapolation past the edge) or
            ``away_from_zero`` (the ghost values grow in magnitude, as in
            hj_reachability's default).
        backend: ``numba`` (fused compiled gathers + derivatives, default
            when numba imports) or ``numpy`` (vectorised gathers; the reference).
    """

    def __init__(self, grid: Grid, dynamics: ControlAffineDynamics, scheme: str | Scheme = "weno5",
                 boundary: str = "linear", backend: str = "auto"):
        if dynamics.state_dim != grid.ndim:
            raise ValueError(f"system '{dynamics.name}' has {dynamics.state_dim} state axes but the "
                             f"grid has {grid.ndim}; give one grid entry per axis {dynamics.axis_names}")
        if boundary not in BOUNDARY_CONDITIONS:
            raise ValueError(f"boundary: unknown boundary condition {boundary!r}; "
                             f"choose one of {list(BOUNDARY_CONDITIONS)}")
        self.grid = grid
        self.dynamics = dynamics
        self.scheme = scheme if isinstance(scheme, Scheme) else get_scheme(scheme)
        self.boundary = boundary
        self._strides = grid.strides
        self._h = grid.spacing
        if backend == "auto":
            backend = "numba" if fused.AVAILABLE else "numpy"
        if backend not in ("numba", "numpy") or (backend == "numba" and not fused.AVAILABLE):
            raise ValueError(f"backend: {backend!r} is not available; use 'numpy' or install numba")
        self.backend = backend

    @property
    def radius(self) -> int:
        """Stencil radius along each axis, in cells."""
        return self.scheme.radius

    # ---- stencils -------------------------------------------------------
    def gather(self, values: np.ndarray, cells: np.ndarray, index: list[np.ndarray], axis: int) -> np.ndarray:
        """Values at offsets ``-r .. r`` along ``axis`` around ``cells``: shape ``(2r+1, M)``."""
        r = self.scheme.radius
        n = self.grid.shape[axis]
        stride = self._strides[axis]
        i = index[axis]
        out = np.empty((2 * r + 1, cells.size), dtype=values.dtype)
        out[r] = values[cells]
        periodic = self.grid.periodic[axis]
        near_lo = np.flatnonzero(i < r) if not periodic else None
        near_hi = np.flatnonzero(i >= n - r) if not periodic else None
        for o in range(-r, r + 1):
            if o == 0:
                continue
            if periodic:
                j = i + o
                j = np.where(j < 0, j + n, np.where(j >= n, j - n, j))
                out[r + o] = values[cells + (j - i) * stride]
                continue
            edge = near_lo if o < 0 else near_hi
            if edge.size == 0:
                out[r + o] = values[cells + o * stride]
                continue
            j = np.clip(i + o, 0, n - 1)
            out[r + o] = values[cells + (j - i) * stride]
            past = edge[(i[edge] + o < 0) | (i[edge] + o > n - 1)]
            if past.size:
                self._extrapolate(values, cells[past], i[past], axis, o, out[r + o], past)
        return out

    def _extrapolate(self, values, cells, i, axis, o, row, where) -> None:
        """Fill ghost values past a non-periodic edge, in place."""
        n = self.grid.shape[axis]
        stride = self._strides[axis]
        if o < 0:
            e, inner, k = 0, 1, -(i + o)
        else:
            e, inner, k = n - 1, n - 2, (i + o) - (n - 1)
        ve = values[cells + (e - i) * stride]
        vi = values[cells + (inner - i) * stride]
        if self.boundary == "linear":
            row[where] = ve + k * (ve - vi)
        else:
            row[where] = ve + k * np.sign(ve) * np.abs(ve - vi)

    def derivatives(self, values: np.ndarray, cells: np.ndarray, index: list[np.ndarray] | None = None):
        """Left and right derivatives ``(p_minus, p_plus)``, lists over axes of ``(M,)`` arrays."""
        cells = np.asarray(cells, dtype=np.int64)
        if self.backend == "numba":
            return fused.fused_derivatives(values, cells, self.grid, self.scheme.name, self.scheme.radius,
                                           self.boundary)
        index = self.grid.unravel(cells) if index is None else index
        pm, pp = [], []
        for d in range(self.grid.ndim):
            a, b = self.scheme.derivatives(self.gather(values, cells, index, d), self._h[d])
            pm.append(a)
            pp.append(b)
        return pm, pp

    # ---- Hamiltonians ---------------------------------------------------
    def _evaluate_chunk(self, values: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.backend == "numba":
            return self._evaluate_fused(values, cells)
        index = self.grid.unravel(cells)
        x = self.grid.coordinates(cells, index)
        pm, pp = self.derivatives(values, cells, None if self.backend == "numba" else index)
        pbar = [0.5 * (a + b) for a, b in zip(pm, pp)]
        ham = self.dynamics.hamiltonian(x, pbar)
        alpha = self.dynamics.max_speed(x)
        rate = np.zeros(cells.size)
        for d in range(self.grid.ndim):
            ham = ham + 0.5 * alpha[d] * (pp[d] - pm[d])
            rate = rate + alpha[d] / self._h[d]
        return np.broadcast_to(ham, cells.shape).astype(float, copy=False), rate

    def _evaluate_fused(self, values: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Compiled path: coordinates, then f/g/k in numpy, then one fused loop."""
        dyn = self.dynamics
        n, m, nd = self.grid.ndim, dyn.control_dim, dyn.disturbance_dim
        xa = fused.fused_coordinates(cells, self.grid)
        x = list(xa)
        f = np.empty((n, cells.size))
        for i, fi in enumerate(dyn.f(x)):
            f[i] = fi
        g = np.empty((n, m, cells.size))
        for i, row in enumerate(dyn.g(x)):
            for j, gij in enumerate(row):
                g[i, j] = gij
        k = np.empty((n, nd, cells.size))
        for i, row in enumerate(dyn.k(x)):
            for j, kij in enumerate(row):
                k[i, j] = kij
        return fused.fused_hamiltonian(
            values, cells, self.grid, self.scheme.name, self.scheme.radius, self.boundary, f, g,
            np.atleast_1d(np.asarray(dyn.control_lo, dtype=float)), np.atleast_1d(np.asarray(dyn.control_hi, dtype=float)),
            k, np.atleast_1d(np.asarray(dyn.disturbance_lo, dtype=float)),
            np.atleast_1d(np.asarray(dyn.disturbance_hi, dtype=float)))

    def evaluate(self, values: np.ndarray, cells: np.ndarray) -> Evaluation:
        """Numerical Hamiltonian and CFL rate at flat ``cells`` of the flat ``values``."""
        values = values.reshape(-1)
        cells = np.asarray(cells, dtype=np.int64).reshape(-1)
        if cells.size <= CHUNK:
            h, r = self._evaluate_chunk(values, cells)
            return Evaluation(h, r)
        ham = np.empty(cells.size)
        rate = np.empty(cells.size)
        for s in range(0, cells.size, CHUNK):
            ham[s:s + CHUNK], rate[s:s + CHUNK] = self._evaluate_chunk(values, cells[s:s + CHUNK])
        return Evaluation(ham, rate)

    def neighbours(self, cells: np.ndarray, mark: np.ndarray | None = None) -> np.ndarray:
        """Sorted unique cells whose stencil touches ``cells`` (the cross of radius r).

        ``mark`` is an optional reusable all-False bool scratch array of grid
        size; it is left all-False again.
        """
        return dilation.dilate(self.grid, self.scheme.radius, cells, mark)

    def neighbours_in_band(self, cells: np.ndarray, values: np.ndarray, lo: float, hi: float,
                           mark: np.ndarray | None = None) -> np.ndarray:
        """:meth:`neighbours` of ``cells`` that lie in the band ``lo < values < hi``, in one pass."""
        return dilation.dilate_in_band(self.grid, self.scheme.radius, cells, values, lo, hi, mark)

    def cfl_rates(self, cells: np.ndarray) -> np.ndarray:
        """``sum_i alpha_i(x) / h_i`` at flat ``cells`` (no Hamiltonians are computed)."""
        cells = np.asarray(cells, dtype=np.int64).reshape(-1)
        out = np.empty(cells.size)
        for s in range(0, cells.size, CHUNK):
            c = cells[s:s + CHUNK]
            alpha = self.dynamics.max_speed(self.grid.coordinates(c))
            out[s:s + CHUNK] = sum(np.broadcast_to(alpha[d], c.shape) / self._h[d] for d in range(self.grid.ndim))
        return out

    def max_cfl_rate(self) -> float:
        """``max_x sum_i alpha_i(x) / h_i`` over the whole grid (for a global time step)."""
        best = 0.0
        for s in range(0, self.grid.size, CHUNK):
            cells = np.arange(s, min(s + CHUNK, self.grid.size), dtype=np.int64)
            best = max(best, float(np.max(self.cfl_rates(cells))))
        return best
