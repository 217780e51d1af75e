"""The one evaluation core: numerical Hamiltonians at a given set of cells.

:class:`HamiltonianEvaluator` gathers each cell's stencil by flat index
(periodic axes wrap, other axes are extrapolated past the edge), forms the
upwind derivatives ``p-``, ``p+`` of the chosen scheme, and returns the
numerical Hamiltonian, one of two (``dissipation``; the default ``auto`` takes
``upwind`` for the first-order scheme and ``llf`` for ENO2/WENO3/WENO5).
``upwind`` is the monotone upwind Hamiltonian of a control-affine system

    H_num = max_u min_d sum_i [ v_i (p+_i + p-_i)/2 + |v_i| (p+_i - p-_i)/2 ],   v = f + g u + k d,

i.e. each axis takes the one-sided difference upwind of the velocity the control
actually produces (``v_i p+_i`` where ``v_i > 0``, ``v_i p-_i`` where ``v_i < 0``),
maximised over the control box (exactly when there is no disturbance,
:func:`upwind_hamiltonian`). It is
monotone (nondecreasing in every ``p+_i``, nonincreasing in every ``p-_i``),
consistent (``p- = p+ = p`` gives ``H(x, p)``) and Lipschitz, so with the CFL
step ``dt sum_i max_u |v_i| / h_i <= 1`` the first-order scheme converges to the
viscosity solution (Barles-Souganidis); the dissipation it carries is that of the
chosen control's own velocity. ``dissipation="llf"`` is local Lax-Friedrichs,

    H_num = H(x, (p+ + p-)/2) + sum_i alpha_i(x) (p+_i - p-_i) / 2,   alpha_i(x) = max_{u,d} |x_i'|,

also monotone and consistent, but its dissipation uses the largest speed of any
control on every axis: at a local maximum of V it lowers V even where a control
holds the state still (quadcopter hover), which erodes the first-order
quadcopter kernel to nothing on the grids used here. The work done is
proportional to the number of cells asked for, never to the grid size: every
solver (global, local, march) and the certificate call this one class.

Sign convention: values evolve backwards in time as ``V <- V + dt * min(0, H_num)``
(viability: a cell loses value when even the best control flows to lower values).
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from .cell_dynamics import compiled_dynamics
from .dynamics import ControlAffineDynamics
from .dynamics_table import DEFAULT_MAX_BYTES, DynamicsTable, dynamics_arrays, kernel_bounds
from .finite_differences import Scheme, get_scheme
from .grid import Grid
from . import dilation
from . import fused_derivatives as fused

__all__ = ["HamiltonianEvaluator", "Evaluation", "BOUNDARY_CONDITIONS", "DISSIPATIONS", "DYNAMICS_SOURCES",
           "resolve_dissipation", "upwind_hamiltonian"]

#: how values are continued past a non-periodic edge
BOUNDARY_CONDITIONS = ("linear", "away_from_zero")
#: numerical Hamiltonians: ``auto`` (= upwind for the first-order scheme, llf for the others),
#: monotone upwind, or local Lax-Friedrichs
DISSIPATIONS = ("auto", "upwind", "llf")
#: where the compiled kernel gets a cell's f, g, k: ``auto`` (the grid-sized dynamics table when it fits in
#: ``table_bytes``, it is the faster; else the system's compiled cell function when it has one), ``compiled``
#: (the cell function; an error for a system without one) or ``table`` (the table when it fits, else
#: computed by numpy for each call's cells)
DYNAMICS_SOURCES = ("auto", "compiled", "table")


def resolve_dissipation(dissipation: str, scheme: str) -> str:
    """``auto`` -> ``upwind`` for the ``first`` scheme, ``llf`` for eno2/weno3/weno5; else unchanged.

    The first-order scheme needs the upwind Hamiltonian (local LF erodes the quadcopter kernel to
    nothing). The higher-order schemes keep local LF: upwind gives them quadcopter kernels 4-17 %
    larger, and on the 21x17x31x17 neural-candidate grid a V that the CBF-QP filter handles worse
    (10 of 1000 upright Monte Carlo starts leave 1 <= z <= 9, 0 with llf; docs/decisions/0001-llf-vs-upwind.md)."""
    if dissipation not in DISSIPATIONS:
        raise ValueError(f"dissipation: unknown numerical Hamiltonian {dissipation!r}; "
                         f"choose one of {list(DISSIPATIONS)}")
    if dissipation == "auto":
        return "upwind" if scheme == "first" else "llf"
    return dissipation

CHUNK = 1 << 17
#: cells per call of the serial kernel with compiled dynamics: their per-cell f, g, k (n (1 + m + d)
#: floats a cell) stay a few MB however many cells are asked for; the threaded build takes
#: COMPILED_CHUNK_THREADED cells a call (each call starts the threads twice: the dynamics, the kernel)
COMPILED_CHUNK = 1 << 14
COMPILED_CHUNK_THREADED = 1 << 16


@dataclass
class Evaluation:
    """Numerical Hamiltonian at some cells and the CFL rate ``sum_i alpha_i / h_i`` there."""

    hamiltonian: np.ndarray
    cfl_rate: np.ndarray


#: relative pivot size under which a candidate vertex system counts as singular
PIVOT_TOL = 1e-12
#: relative slack with which a candidate control still counts as inside the box (it is then clipped)
BOX_TOL = 1e-9


def _solve_batched(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``a x = b`` for every cell: ``a (M, q, q)``, ``b (M, q)``, in the arithmetic of the
    compiled ``_solve_small``: closed form for q = 1, 2, else Gaussian elimination with partial
    pivoting. Returns ``(x, ok)``; ``ok`` is False where the system is singular (a zero 1x1, a
    determinant / pivot below ``PIVOT_TOL`` times the largest entry (squared))."""
    a = a.copy()
    b = b.copy()
    m, q = b.shape
    if q == 1:
        ok = a[:, 0, 0] != 0.0
        return (b[:, 0] / np.where(ok, a[:, 0, 0], 1.0))[:, None], ok
    rows = np.arange(m)
    scale = np.abs(a).reshape(m, -1).max(axis=1)
    ok = scale > 0
    if q == 2:
        det = a[:, 0, 0] * a[:, 1, 1] - a[:, 0, 1] * a[:, 1, 0]
        ok &= np.abs(det) > PIVOT_TOL * scale * scale
        det = np.where(ok, det, 1.0)
        x0 = (b[:, 0] * a[:, 1, 1] - a[:, 0, 1] * b[:, 1]) / det
        x1 = (a[:, 0, 0] * b[:, 1] - a[:, 1, 0] * b[:, 0]) / det
        return np.stack([x0, x1], axis=1), ok
    for c in range(q):
        piv = c + np.argmax(np.abs(a[:, c:, c]), axis=1)
        ok &= np.abs(a[rows, piv, c]) > PIVOT_TOL * scale
        swap_a = a[rows, piv].copy()
        a[rows, piv] = a[:, c]
        a[:, c] = swap_a
        swap_b = b[rows, piv].copy()
        b[rows, piv] = b[:, c]
        b[:, c] = swap_b
        den = np.where(ok, a[:, c, c], 1.0)
        for r in range(c + 1, q):
            fac = a[:, r, c] / den
            a[:, r, c:] -= fac[:, None] * a[:, c, c:]
            b[:, r] -= fac * b[:, c]
    x = np.zeros((m, q))
    for c in range(q - 1, -1, -1):
        acc = b[:, c].copy()
        for r in range(c + 1, q):
            acc -= a[:, c, r] * x[:, r]
        x[:, c] = acc / np.where(ok, a[:, c, c], 1.0)
    return x, ok


def upwind_hamiltonian(f: np.ndarray, g: np.ndarray, k: np.ndarray, ulo, uhi, dlo, dhi,
                       pbar: np.ndarray, jump: np.ndarray) -> np.ndarray:
    """Monotone upwind numerical Hamiltonian of a control-affine system (numpy reference).

    ``H_num = max_u min_d sum_i [ v_i pbar_i + |v_i| jump_i ]`` with ``v = f + g u + k d``,
    i.e. each axis is differenced upwind of the velocity that control and disturbance actually
    produce (``v_i p+_i`` where ``v_i > 0``, ``v_i p-_i`` where ``v_i < 0``). The function of ``u``
    is piecewise linear with kinks where some ``v_i(u) = 0``, so its maximum over the box is at
    a vertex of the box cut by those hyperplanes: every point where ``m`` independent
    constraints ``u_j = lo_j``, ``u_j = hi_j`` or ``v_i(u) = 0`` hold is a candidate, so without
    a disturbance this is the exact maximum over the box. With a disturbance, the candidates of
    every disturbance vertex are scored by the minimum over the disturbance box's vertices (not
    necessarily the exact max-min). Either way the candidate set depends on ``x`` only and holds
    the box's vertices, so the scheme is monotone and consistent (``p- = p+`` gives ``H``).
    The compiled kernel, without a disturbance, tries only the hyperplanes of axes with
    ``p+_i < p-_i`` (on the others the term is a max of two linear functions, which cannot put
    the maximum off the remaining vertices): the same maximum, fewer candidates.

    Args: ``f (n, M)``, ``g (n, m, M)``, ``k (n, nd, M)``, the control/disturbance bounds, and
    ``pbar = (p+ + p-)/2``, ``jump = (p+ - p-)/2``, both ``(n, M)``.
    """
    n, nu, mcells = g.shape[0], g.shape[1], f.shape[1]
    nd = k.shape[1]
    ulo, uhi = np.atleast_1d(ulo).astype(float), np.atleast_1d(uhi).astype(float)
    dlo, dhi = np.atleast_1d(dlo).astype(float), np.atleast_1d(dhi).astype(float)
    dverts = [np.array([dhi[j] if (dv >> j) & 1 else dlo[j] for j in range(nd)]) for dv in range(1 << nd)]
    slack = BOX_TOL * (uhi - ulo)

    def value(u: np.ndarray) -> np.ndarray:  # min over disturbance vertices, u (m, M)
        worst = np.full(mcells, np.inf)
        for d in dverts:
            s = np.zeros(mcells)
            for i in range(n):
                v = f[i] + (g[i] * u).sum(axis=0) + (k[i] * d[:, None]).sum(axis=0)
                s = s + v * pbar[i] + np.abs(v) * jump[i]
            worst = np.minimum(worst, s)
        return worst

    best = np.full(mcells, -np.inf)
    for d in dverts:
        w = f + (k * d[None, :, None]).sum(axis=1)
        for code in range(3 ** nu):
            digits = [(code // 3 ** j) % 3 for j in range(nu)]  # 0 free, 1 at lo, 2 at hi
            free = [j for j in range(nu) if digits[j] == 0]
            u = np.zeros((nu, mcells))
            wf = w.copy()
            for j in range(nu):
                if digits[j]:
                    u[j] = ulo[j] if digits[j] == 1 else uhi[j]
                    wf = wf + g[:, j] * u[j]
            q = len(free)
            if q == 0:
                best = np.maximum(best, value(u))
                continue
            for axes in itertools.combinations(range(n), q):
                a = np.moveaxis(g[np.ix_(axes, free)], -1, 0)  # (M, q, q)
                x, ok = _solve_batched(a, -wf[list(axes)].T)
                for c, j in enumerate(free):
                    ok &= (x[:, c] >= ulo[j] - slack[j]) & (x[:, c] <= uhi[j] + slack[j])
                    u[j] = np.clip(x[:, c], ulo[j], uhi[j])
                if ok.any():
                    best = np.where(ok, np.maximum(best, value(u)), best)
    return best


class HamiltonianEvaluator:
    """Evaluate numerical Hamiltonians of ``dynamics`` on ``grid`` at chosen cells.

    Args:
        grid: the state grid.
        dynamics: a control-affine system with ``state_dim == grid.ndim``.
        scheme: ``first``, ``eno2``, ``weno3`` or ``weno5``.
        boundary: ``linear`` (linear extrapolation past the edge) or
            ``away_from_zero`` (the ghost values grow in magnitude, as in
            hj_reachability's default).
        dissipation: ``upwind`` (monotone upwind Hamiltonian), ``llf`` (local
            Lax-Friedrichs) or ``auto`` (default: upwind for ``first``, llf for the
            other schemes); see the module docstring.
        backend: ``numba`` (fused compiled gathers + derivatives, default
            when numba imports) or ``numpy`` (vectorised gathers; the reference).
        table_bytes: the numba backend keeps each evaluated cell's ``f, g, k``
            in a grid-wide :class:`DynamicsTable` when it takes at most this many
            bytes (0: never; the dynamics are then recomputed at every call).
        dynamics_source: ``auto`` (default), ``compiled`` or ``table`` (:data:`DYNAMICS_SOURCES`, the
            setting ``solver.dynamics``): with the compiled cell function of the system
            (:mod:`march_ros.cell_dynamics`), the numba backend computes the evaluated cells' ``f, g, k``
            from their coordinates, :data:`COMPILED_CHUNK` cells a call, and builds no table. ``auto``
            takes the table when it fits in ``table_bytes`` (faster per Hamiltonian) and the compiled
            cell function otherwise. The Hamiltonians are the same to the bit either way on the
            built-in systems (test/engine/test_cell_dynamics.py); with the table's LF rates on at most
            4 axes the LF block kernel sums across cells in axis order, so a user system with dense
            4-D dynamics can differ between the two in the last bits.
    """

    def __init__(self, grid: Grid, dynamics: ControlAffineDynamics, scheme: str | Scheme = "weno5",
                 boundary: str = "linear", backend: str = "auto", dissipation: str = "auto",
                 table_bytes: int = DEFAULT_MAX_BYTES, dynamics_source: str = "auto"):
        if dynamics.state_dim != grid.ndim:
            raise ValueError(f"system '{dynamics.name}' has {dynamics.state_dim} state axes but the "
                             f"grid has {grid.ndim}; give one grid entry per axis {dynamics.axis_names}")
        if boundary not in BOUNDARY_CONDITIONS:
            raise ValueError(f"boundary: unknown boundary condition {boundary!r}; "
                             f"choose one of {list(BOUNDARY_CONDITIONS)}")
        self.grid = grid
        self.dynamics = dynamics
        self.scheme = scheme if isinstance(scheme, Scheme) else get_scheme(scheme)
        for d in range(grid.ndim):  # the stencils wrap an index once: a shorter periodic axis is read past its end
            if grid.periodic[d] and grid.shape[d] < self.scheme.radius:
                raise ValueError(f"grid.shape[{d}]={grid.shape[d]}: the periodic axis needs at least "
                                 f"{self.scheme.radius} points for scheme {self.scheme.name} (stencil radius "
                                 f"{self.scheme.radius})")
        self.boundary = boundary
        self._strides = grid.strides
        self._h = grid.spacing
        if backend == "auto":
            backend = "numba" if fused.AVAILABLE else "numpy"
        if backend not in ("numba", "numpy") or (backend == "numba" and not fused.AVAILABLE):
            raise ValueError(f"backend: {backend!r} is not available; use 'numpy' or install numba")
        self.backend = backend
        self.dissipation = resolve_dissipation(dissipation, self.scheme.name)
        self._table_bytes = int(table_bytes)
        self._table: DynamicsTable | None = None
        if dynamics_source not in DYNAMICS_SOURCES:
            raise ValueError(f"dynamics: unknown source {dynamics_source!r}; choose one of {list(DYNAMICS_SOURCES)}")
        cell = compiled_dynamics(dynamics) if dynamics_source != "table" else None
        if dynamics_source == "compiled" and cell is None:
            raise ValueError(f"dynamics: compiled: system '{dynamics.name}' has no compiled cell function "
                             "(march_ros.cell_dynamics); use 'table' or 'auto'")
        if dynamics_source == "auto" and DynamicsTable.fits(grid, dynamics, self._table_bytes):
            cell = None  # the table is faster per Hamiltonian (docs/numerics.md); compiled where it does not fit
        #: whether the numba backend computes f, g, k from the cells' coordinates (no table)
        self.compiled_dynamics = cell is not None and self.backend == "numba"
        self._cell_number = cell[0] if cell is not None else -1
        self._grid_arrays = fused.grid_arrays(grid) if self.backend == "numba" else None
        #: compute the derivatives in float32 (:attr:`float32_capable` evaluators only; the march's
        #: ``precision: float32``), and with the table (its LF rates, at most 4 axes) the Hamiltonian too;
        #: the CFL rates stay float64
        self.single = False
        #: the state constraint of the grid's edges (:class:`~march_ros.grid_edges.GridEdgeConstraint`), applied
        #: to every evaluation when set (the solvers set it; the certificate's evaluators do not)
        self.edge_constraint = None

    def release_float32(self) -> None:
        """Drop the float32 copy of the dynamics table, if one was made (``single``)."""
        if self._table is not None:
            self._table.release_float32()

    @property
    def float32_capable(self) -> bool:
        """Whether this evaluator can compute its derivatives in float32: the compiled LF block kernel
        (WENO5 or the first-order scheme, with ``llf``)."""
        return self.backend == "numba" and fused.llf_block_kernel(self.scheme.name, self.dissipation)

    @property
    def table(self) -> DynamicsTable | None:
        """The dynamics table (made on first use), or None when it is off, too large or not needed
        (compiled dynamics)."""
        if self._table is None and self.backend == "numba" and not self.compiled_dynamics and DynamicsTable.fits(
                self.grid, self.dynamics, self._table_bytes):
            # the LF block kernel reads each cell's LF coefficients and CFL rate from the table when the
            # table fits with them as well (dynamics_table)
            rates = (fused.llf_block_kernel(self.scheme.name, self.dissipation)
                     and DynamicsTable.fits(self.grid, self.dynamics, self._table_bytes, with_llf_rates=True))
            self._table = DynamicsTable(self.grid, self.dynamics, with_llf_rates=rates)
        return self._table

    def adopt_table(self, other: "HamiltonianEvaluator") -> None:
        """Share ``other``'s dynamics table (the caller checks that grid and system are the same,
        e.g. by :func:`~march_ros.certificate.certifier_key`): a table only gains cells, and a cell's
        entries are those this evaluator would compute, so a solve that follows another on the same
        grid and system does not fill its own."""
        if (self.backend == "numba" and not self.compiled_dynamics and self._table is None
                and other.backend == "numba" and other.table is not None):
            self._table = other.table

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
    def _evaluate_chunk(self, values: np.ndarray, cells: np.ndarray,
                        threaded: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
        if self.backend == "numba":
            return self._evaluate_fused(values, cells, threaded)
        index = self.grid.unravel(cells)
        x = self.grid.coordinates(cells, index)
        pm, pp = self.derivatives(values, cells, index)
        pbar = np.array([0.5 * (a + b) for a, b in zip(pm, pp)])
        jump = np.array([0.5 * (b - a) for a, b in zip(pm, pp)])
        alpha = self.dynamics.max_speed(x)
        rate = np.zeros(cells.size)
        for d in range(self.grid.ndim):
            rate = rate + alpha[d] / self._h[d]
        if self.dissipation == "llf":
            ham = self.dynamics.hamiltonian(x, list(pbar))
            for d in range(self.grid.ndim):
                ham = ham + alpha[d] * jump[d]
            return np.array(np.broadcast_to(ham, cells.shape), dtype=float), rate  # (writable: the edge rule)
        f, g, k = dynamics_arrays(self.dynamics, x, cells.size)
        dyn = self.dynamics
        ham = upwind_hamiltonian(f, g, k, dyn.control_lo, dyn.control_hi, dyn.disturbance_lo, dyn.disturbance_hi,
                                 pbar, jump)
        return ham, rate

    def _evaluate_fused(self, values: np.ndarray, cells: np.ndarray,
                        threaded: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Compiled path: f/g/k (from the compiled cell function or the table, or computed by numpy for
        these cells), then one fused loop."""
        dyn = self.dynamics
        cell = None
        table = None if self.compiled_dynamics else self.table
        if self.compiled_dynamics:  # the parameters are read at every call, like f, g, k
            cell = (self._cell_number, np.ascontiguousarray(dyn.cell_parameters(), dtype=np.float64).reshape(-1))
            f = g = k = None
        elif table is not None:
            table.ensure(cells, lambda c: fused.fused_coordinates(c, self.grid))
            f, g, k = table.f, table.g, table.k
        else:
            f, g, k = dynamics_arrays(self.dynamics, list(fused.fused_coordinates(cells, self.grid)), cells.size)
        ulo, uhi, dlo, dhi = kernel_bounds(dyn)
        return fused.fused_hamiltonian(
            values, cells, self.grid, self.scheme.name, self.scheme.radius, self.boundary, f, g, ulo, uhi, k, dlo,
            dhi, self.dissipation, table is not None, threaded, cell, self._grid_arrays,
            None if table is None else table.llf_rates(ulo, uhi, dlo, dhi), self.single,
            table.float32_arrays(ulo, uhi, dlo, dhi) if self.single and table is not None else None)

    def evaluate(self, values: np.ndarray, cells: np.ndarray, threaded: bool | None = None) -> Evaluation:
        """Numerical Hamiltonian and CFL rate at flat ``cells`` of the flat ``values``.

        ``threaded`` (compiled path with compiled dynamics or the table, or at most ``CHUNK`` cells): run the threaded
        (True) or the serial (False) build; None: by the number of cells
        (:func:`~march_ros.fused_derivatives.threaded_build`)."""
        values = values.reshape(-1)
        cells = np.asarray(cells, dtype=np.int64).reshape(-1)
        compiled = self.backend == "numba" and self.compiled_dynamics
        if compiled:  # every chunk in the build the whole call would run (the builds differ by ulps)
            threaded = fused.threaded_build(cells.size) if threaded is None else bool(threaded)
        chunk = (COMPILED_CHUNK_THREADED if threaded else COMPILED_CHUNK) if compiled else CHUNK
        if cells.size <= chunk or (self.backend == "numba" and not compiled and self.table is not None):
            # the compiled path with the table makes no per-cell temporaries: one call, no copies
            ham, rate = self._evaluate_chunk(values, cells, threaded)
        else:
            ham = np.empty(cells.size)
            rate = np.empty(cells.size)
            for s in range(0, cells.size, chunk):
                ham[s:s + chunk], rate[s:s + chunk] = self._evaluate_chunk(values, cells[s:s + chunk], threaded)
        if self.edge_constraint is not None:
            self.edge_constraint.apply(values, cells, ham, rate)
        return Evaluation(ham, rate)

    def neighbours(self, cells: np.ndarray, mark: np.ndarray | None = None) -> np.ndarray:
        """Sorted unique cells whose stencil touches ``cells`` (the cross of radius r).

        ``mark`` is an optional reusable all-False bool scratch array of grid
        size; it is left all-False again.
        """
        return dilation.dilate(self.grid, self.scheme.radius, cells, mark)

    def neighbours_in_band(self, cells: np.ndarray, values: np.ndarray, lo: float, hi: float,
                           mark: np.ndarray | None = None, radius: int | None = None) -> np.ndarray:
        """:meth:`neighbours` of ``cells`` that lie in the band ``lo < values < hi``, in one pass
        (``radius``: of the cross, default the stencil radius)."""
        r = self.scheme.radius if radius is None else int(radius)
        return dilation.dilate_in_band(self.grid, r, cells, values, lo, hi, mark)

    def cfl_rates(self, cells: np.ndarray) -> np.ndarray:
        """``sum_i alpha_i(x) / h_i`` at flat ``cells`` (no Hamiltonians are computed)."""
        cells = np.asarray(cells, dtype=np.int64).reshape(-1)
        out = np.empty(cells.size)
        for s in range(0, cells.size, CHUNK):
            c = cells[s:s + CHUNK]
            alpha = self.dynamics.max_speed(self.grid.coordinates(c))
            out[s:s + CHUNK] = sum(np.broadcast_to(alpha[d], c.shape) / self._h[d] for d in range(self.grid.ndim))
        return out
