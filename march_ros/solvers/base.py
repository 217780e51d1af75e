"""Settings and shared machinery of the three solvers (global, local, march)."""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np

from .. import dilation
from ..certificate import certified_region, failure_side_depth
from ..dynamics import ControlAffineDynamics
from ..grid import Grid
from ..grid_edges import GridEdgeConstraint
from ..hamiltonian import DISSIPATIONS, DYNAMICS_SOURCES, HamiltonianEvaluator
from ..result import IterationStats, RefineResult
from ..time_integration import RK_ORDERS, TIME_STEPS, cfl_time_step, local_time_steps

__all__ = ["SolverSettings", "Solver", "Cancelled", "BAND_BELOW_AUTO", "PRECISIONS", "GRID_EDGES"]

#: ``precision``: the march's Hamiltonians in float64, or in float32 while its sets are large (then float64)
PRECISIONS = ("float64", "float32")

#: ``grid_edges``: leaving the grid through a non-periodic edge counts as failing (the restricted controls of
#: :mod:`march_ros.grid_edges`), or the values continued past the edge are read as the scheme reads them
GRID_EDGES = ("stay_in", "continue")

#: ``band_below: auto``: the band floor is the failure-side depth the certificate needs, computed per run
BAND_BELOW_AUTO = "auto"


def precision_solver_error(solver: str) -> str:
    """The error for ``precision: float32`` with a solver other than the march."""
    return (f"precision: float32 is a setting of the march (solver.name: march); the {solver} solver computes in "
            "float64: set solver.precision: float64")


class Cancelled(Exception):
    """Raised inside a solver when its progress callback asks to stop."""


@dataclass
class SolverSettings:
    """Numerical settings shared by all solvers.

    Attributes:
        scheme: derivative scheme (first, eno2, weno3, weno5).
        rk_order: TVD Runge-Kutta order (1, 2, 3).
        cfl: Courant number of the time step.
        eps: the march's starting band ``-below < V < eps`` (Q_0, state-value units). A
            performance setting only: cells above it are evaluated when their stencil
            changes, and once at the end (the sweep), so any ``eps > 0`` gives a sound result.
        tol: Hamiltonian tolerance: a cell leaks when ``H_num < -tol``; global
            and local stop when no cell near the zero level moves faster than tol.
        boundary: ``linear`` or ``away_from_zero`` extrapolation past grid edges.
        dissipation: numerical Hamiltonian: ``upwind`` (monotone, each axis differenced upwind of
            the velocity the optimal control and disturbance produce), ``llf`` (local
            Lax-Friedrichs, ``H(x, p_bar) + sum_i alpha_i (p+_i - p-_i)/2``, as hj_reachability;
            it erodes the first-order quadcopter kernel to nothing) or ``auto`` (default: upwind
            for ``first``, llf for the higher-order schemes).
        max_iterations: hard cap on iterations / time steps.
        max_dt: optional cap on the time step.
        time_step: ``uniform`` (one CFL step per iteration, from the active
            cells' own bound) or ``local`` (each cell its own CFL step: a
            steady-state iteration with the same fixed point, fewer iterations).
        band_below: depth of the band on the failure side, ``-band_below < V``;
            None (default) is Algorithm 1 as written, ``|V| < eps``: how far outside
            the zero level values keep being resolved (cells that fall below stay
            frozen). Each run deepens it to at least max(stencil radius, 3) times the
            boundary's slope (:func:`march_ros.certificate.failure_side_depth`): a
            shallower floor flattens the boundary and lets leaks pass unseen.
            ``"auto"``: that depth alone, from the initial values, deepened as the
            boundary steepens (the shallowest floor the certificate accepts; the
            band stays a few cells deep on the failure side however fine the grid).
            The certificate holds as for any floor; the filter, which also reads the
            failure side, fails more often on such grids (docs/algorithm.md "The band").
        halo: march only: radius of ``dilate(Q_k^-)`` while marching. None
            (default): the scheme's stencil radius, exactly the cells whose
            Hamiltonian can change (Algorithm 1). A smaller halo (e.g. 1)
            re-checks fewer cells per iteration; when it finds no leaks, the
            band cells whose stencil changed since they were last evaluated are
            evaluated (a check) and the march goes on from any leaky ones; it
            stops at a check without leaks, i.e. on the same condition.
        outside_cells: width of the band on the failure side in cells (the narrow-band tube of
            level-set methods): a cell with ``V < 0`` belongs to the band only while a kernel cell
            (``V >= 0``) lies within this many cells of it along an axis. A cell the tube leaves
            (the kernel shrank away from it) is lowered to the band floor ``-below`` and frozen
            there, so values outside the tube are never above what the full band would leave
            (freezing them where they were let the cruise kernel grow past the exact one on fine
            grids). A width trades work for accuracy (docs/benchmarks.md "The tube"); None (default): no
            tube, only ``band_below``. All three solvers and the certificate use the same band.
        value_cap: start from ``min(V_0, value_cap)`` (> 0; None, the default: no cap). The viability
            kernel of ``min(l, c)`` is that of ``l`` (``inf_t min(l(x(t)), c) = min(V(x), c)``), and
            a flat plateau has ``H_num = 0`` (never leaky), so the solvers only resolve values below
            the cap: cells far inside the kernel do not have to converge to their own steady state
            before the certificate (unchanged: the whole superlevel set) passes. A performance
            setting; the filter sees a zero gradient above the cap (docs/numerics.md).
        dynamics: where the compiled kernel gets each cell's ``f``, ``g``, ``k``: ``auto`` (default:
            the grid-sized dynamics table when it fits in 1 GiB, else the system's compiled cell
            function when it has one), ``compiled`` or ``table``
            (:data:`~march_ros.hamiltonian.DYNAMICS_SOURCES`). The same Hamiltonians to the bit on the
            built-in systems (to rounding otherwise, :class:`~march_ros.hamiltonian.HamiltonianEvaluator`); the
            table takes ``grid.size * n * (1 + m + d)`` floats more memory and is faster per
            Hamiltonian (docs/numerics.md).
        precision: march only: ``float64`` (default) or ``float32``: the march's iterations compute the
            derivatives in float32 (WENO5 or first order with ``llf``), and with a dynamics table
            filled whole on at most 4 axes the Hamiltonian too (the values, CFL rates, time steps and
            bookkeeping stay float64), while their active sets hold at least ``FLOAT32_MIN_CELLS``
            cells and until the march would stop (nothing leaky, nothing left to sweep); then every
            cell of the certified region is evaluated again in float64 and the march goes on in
            float64 to its stop, so the stop condition is float64's, like the certificate's. A
            performance setting: less time per Hamiltonian, a kernel a few cells different
            (docs/numerics.md "Precision").
        grid_edges: ``stay_in`` (default): at a kernel cell on a non-periodic edge of the grid that
            some control or disturbance can leave by, the Hamiltonian takes only the controls that
            keep the state in the grid (:mod:`march_ros.grid_edges`; local LF only), so leaving the
            grid counts as failing, as the certificate checks it. ``continue``: the scheme's
            Hamiltonian there, reading the values continued past the edge; a result that needs a
            control leaving the grid is then not certified (docs/algorithm.md "Grid edges").
    """

    scheme: str = "weno5"
    rk_order: int = 3
    cfl: float = 0.75
    eps: float = 1.0
    tol: float = 1e-3
    boundary: str = "linear"
    dissipation: str = "auto"
    max_iterations: int = 100000
    max_dt: float | None = None
    band_below: float | str | None = None
    time_step: str = "uniform"
    halo: int | None = None
    outside_cells: int | None = None
    value_cap: float | None = None
    dynamics: str = "auto"
    precision: str = "float64"
    grid_edges: str = "stay_in"

    @property
    def below(self) -> float:
        """Depth of the band under zero asked for (``eps`` unless ``band_below`` is set; 0 for
        ``auto``, whose floor is the failure-side depth each run computes, see :meth:`Solver.start`)."""
        if self.band_below == BAND_BELOW_AUTO:
            return 0.0
        return float(self.eps if self.band_below is None else self.band_below)

    def in_band(self, v: np.ndarray) -> np.ndarray:
        """Mask of the starting band ``-below < v < eps`` (the march's Q_0, before any deepening; with
        ``band_below: auto``, whose depth each run computes, ``0 <= v < eps``)."""
        below = self.below
        return (v < self.eps) & ((v > -below) if below > 0 else (v >= 0))

    def validate(self) -> None:
        from ..finite_differences import get_scheme

        get_scheme(self.scheme)
        if self.time_step not in TIME_STEPS:
            raise ValueError(f"time_step: must be one of {list(TIME_STEPS)}, got {self.time_step!r}")
        if self.rk_order not in RK_ORDERS:
            raise ValueError(f"rk_order: must be one of {list(RK_ORDERS)}, got {self.rk_order!r}")
        if isinstance(self.cfl, bool) or not (isinstance(self.cfl, (int, float)) and 0 < self.cfl <= 1):
            raise ValueError(f"cfl: must be in (0, 1], got {self.cfl!r}")
        if isinstance(self.eps, bool) or not (isinstance(self.eps, (int, float)) and np.isfinite(self.eps)
                                              and self.eps > 0):
            raise ValueError(f"eps: the band half-width must be a number > 0, got {self.eps!r}")
        bb = self.band_below
        if bb is not None and bb != BAND_BELOW_AUTO and not (isinstance(bb, (int, float)) and not isinstance(bb, bool)
                                                             and np.isfinite(bb) and bb > 0):
            raise ValueError(f"band_below: must be a number > 0, '{BAND_BELOW_AUTO}' (the failure-side depth the "
                             f"certificate needs) or null (= eps), got {bb!r}")
        if isinstance(self.tol, bool) or not (isinstance(self.tol, (int, float)) and 0 <= self.tol < float("inf")):
            raise ValueError(f"tol: must be a finite number >= 0, got {self.tol!r}")
        if self.dynamics not in DYNAMICS_SOURCES:
            raise ValueError(f"dynamics: must be one of {list(DYNAMICS_SOURCES)}, got {self.dynamics!r}")
        if self.dissipation not in DISSIPATIONS:
            raise ValueError(f"dissipation: must be one of {list(DISSIPATIONS)}, got {self.dissipation!r}")
        mi = self.max_iterations
        if isinstance(mi, bool) or not (isinstance(mi, (int, np.integer)) or (isinstance(mi, float) and mi.is_integer())) \
                or mi < 1:
            raise ValueError(f"max_iterations: must be a whole number >= 1, got {mi!r}")
        md = self.max_dt
        if md is not None and (isinstance(md, bool) or not (isinstance(md, (int, float)) and np.isfinite(md) and md > 0)):
            raise ValueError(f"max_dt: must be a number > 0 (s, the longest time step) or null for the CFL step "
                             f"alone, got {md!r}")
        oc = self.outside_cells
        if oc is not None and not (isinstance(oc, int) and not isinstance(oc, bool) and oc >= 1):
            raise ValueError(f"outside_cells: must be an integer >= 1 (cells from the kernel) or null for no tube, "
                             f"got {oc!r}")
        cap = self.value_cap
        if cap is not None and not (isinstance(cap, (int, float)) and not isinstance(cap, bool)
                                    and np.isfinite(cap) and cap > 0):
            raise ValueError(f"value_cap: must be a number > 0 (values above it start at it) or null for no cap, "
                             f"got {cap!r}")
        if self.grid_edges not in GRID_EDGES:
            raise ValueError(f"grid_edges: must be one of {list(GRID_EDGES)}, got {self.grid_edges!r}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision: must be one of {list(PRECISIONS)}, got {self.precision!r}")
        if self.halo is not None and not (isinstance(self.halo, int) and not isinstance(self.halo, bool)
                                          and self.halo >= 1):
            raise ValueError(f"halo: must be an integer >= 1 (cells) or null for the stencil radius, "
                             f"got {self.halo!r}")
        if self.precision == "float32":
            from ..fused_derivatives import AVAILABLE, llf_block_kernel
            from ..hamiltonian import resolve_dissipation

            dissipation = resolve_dissipation(self.dissipation, self.scheme)
            if not llf_block_kernel(self.scheme, dissipation):
                raise ValueError(f"precision: float32 needs scheme weno5 or first with dissipation llf (got scheme "
                                 f"{self.scheme}, dissipation {dissipation}): set solver.dissipation: llf with "
                                 "scheme weno5 or first, or solver.precision: float64")
            if not AVAILABLE:
                raise ValueError("precision: float32 needs numba (the compiled kernels): install numba, or set "
                                 "solver.precision: float64")

    def to_dict(self) -> dict:
        return asdict(self)


Progress = Callable[[IterationStats], bool | None]


class Solver:
    """Base of the solvers: owns the grid, dynamics, evaluator and bookkeeping.

    ``progress(stats)`` is called after every iteration; returning False
    cancels the run (raises :class:`Cancelled`).
    """

    name = "solver"

    def __init__(self, grid: Grid, dynamics: ControlAffineDynamics, settings: SolverSettings | None = None,
                 progress: Progress | None = None, show_progress: bool = False):
        self.settings = settings or SolverSettings()
        self.settings.validate()
        self.grid = grid
        self.dynamics = dynamics
        self.evaluator = HamiltonianEvaluator(grid, dynamics, self.settings.scheme, self.settings.boundary,
                                              dissipation=self.settings.dissipation,
                                              dynamics_source=self.settings.dynamics)
        if self.settings.precision == "float32" and self.name != "march":
            raise ValueError(precision_solver_error(self.name))
        self.progress = progress
        self.show_progress = show_progress
        self.reach = self.settings.outside_cells
        self.below = self.settings.below  # the band floor in use (see start())

    def start(self, values: np.ndarray) -> np.ndarray:
        """Check the initial values (capped at ``value_cap`` when set); set the band floor ``-below``
        of this run: ``band_below`` (or ``eps``), but never shallower than
        :func:`~march_ros.certificate.failure_side_depth` of the initial values (a thinner failure
        side lets kernels hold non-viable cells)."""
        v = self.check_values(values)
        if self.settings.value_cap is not None:
            np.minimum(v, float(self.settings.value_cap), out=v)
        depth = failure_side_depth(self.grid, v, self.evaluator.radius)
        self.below = max(self.settings.below, depth)
        self.evaluator.edge_constraint = None
        if self.settings.grid_edges == "stay_in" and self.evaluator.dissipation == "llf":  # (march_ros.grid_edges)
            constraint = GridEdgeConstraint(self.grid, self.dynamics, v, self.evaluator.derivatives, self.settings.tol,
                                            fade=depth if depth > 0 else max(self.below, self.settings.tol))
            self.evaluator.edge_constraint = constraint if constraint else None
        return v.reshape(-1)

    def deepen(self, values: np.ndarray) -> float | None:
        """Lower the band floor to :func:`~march_ros.certificate.failure_side_depth` of ``values``
        when that is deeper (the boundary steepened while solving); return the old depth, or None
        when the floor stays."""
        need = failure_side_depth(self.grid, values.reshape(self.grid.shape), self.evaluator.radius)
        if need <= self.below * (1 + 1e-9):
            return None
        old, self.below = self.below, need
        return old

    def band_mask(self, values: np.ndarray) -> np.ndarray:
        """Flat mask of the band of flat ``values``: ``-below < V < eps``, and with
        ``outside_cells`` only the failure-side cells within that many cells of the kernel."""
        band = (values < self.settings.eps) & (values > -self.below)
        if self.reach is not None:
            band &= self.kernel_tube(values)
        return band

    def region_mask(self, values: np.ndarray, tube: np.ndarray | None = None) -> np.ndarray:
        """Flat mask of the cells a certified result must hold non-leaky: ``V > -below`` (the whole
        superlevel set and the failure side down to the band floor; with ``outside_cells`` that
        side only within the tube). No upper limit: ``eps`` is never part of it.

        ``tube``: :meth:`kernel_tube` of these values' kernel, when the caller has it (the same mask)."""
        shaped = values.reshape(self.grid.shape)
        return certified_region(self.grid, shaped, self.below, self.reach, tube).reshape(-1)

    def kernel_tube(self, values: np.ndarray) -> np.ndarray | None:
        """Flat mask of the cells within ``outside_cells`` of a kernel cell of ``values`` (None when
        ``outside_cells`` is unset): it depends on the kernel alone, so a caller keeps it while the
        kernel stays."""
        if self.reach is None:
            return None
        return dilation.near_kernel_mask(self.grid, self.reach, values)

    def in_reach(self, cells: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Those of ``cells`` within ``outside_cells`` of a kernel cell (all of them when unset)."""
        if self.reach is None or cells.size == 0:
            return cells
        return dilation.near_kernel(self.grid, self.reach, cells, values)

    def band_neighbours(self, cells: np.ndarray, values: np.ndarray, hi: float, mark: np.ndarray,
                        radius: int | None = None) -> np.ndarray:
        """The stencil-cross neighbours of ``cells`` (``radius``: default the stencil radius) in the
        band ``-below < V < hi`` and, with ``outside_cells``, within the tube."""
        near = self.evaluator.neighbours_in_band(cells, values, -self.below, hi, mark, radius=radius)
        return self.in_reach(near, values)

    def leave_tube(self, values: np.ndarray, left: np.ndarray, lowered: np.ndarray, mark: np.ndarray) -> np.ndarray:
        """After the cells ``left`` left the kernel: lower the failure-side band cells that no kernel
        cell is within ``outside_cells`` of any more to the band floor ``-below`` (out of the band,
        frozen); return ``lowered`` (sorted) with them added, so that their neighbours are
        re-evaluated. Cost in the cells within reach of ``left``."""
        if self.reach is None or left.size == 0:
            return lowered
        cand = dilation.dilate_in_band(self.grid, self.reach, left, values, -self.below, 0.0, mark)
        if cand.size == 0:
            return lowered
        far = np.ones(cand.size, dtype=bool)
        far[np.searchsorted(cand, dilation.near_kernel(self.grid, self.reach, cand, values))] = False
        out = cand[far]  # (near_kernel keeps cand's order, so the search finds each of its cells)
        if out.size == 0:
            return lowered
        values[out] = -self.below
        merged = np.concatenate([lowered, out])
        merged.sort()  # both sorted, may overlap (a cell lowered this iteration that left the tube)
        return merged[np.concatenate([[True], merged[1:] != merged[:-1]])]

    def check_values(self, values: np.ndarray) -> np.ndarray:
        """Validate initial values; return a float64 C-contiguous copy."""
        v = np.asarray(values)
        if v.shape != self.grid.shape:
            raise ValueError(f"values: shape {v.shape} does not match the grid shape {self.grid.shape}; "
                             "resample the values or fix grid.shape")
        if not np.issubdtype(v.dtype, np.number):
            raise ValueError(f"values: must be numeric, got dtype {v.dtype}")
        bad = ~np.isfinite(v)
        if bad.any():
            first = np.unravel_index(int(np.flatnonzero(bad.reshape(-1))[0]), v.shape)
            raise ValueError(f"values: {int(bad.sum())} NaN/Inf entries (first at index {tuple(map(int, first))}); "
                             "the initial values must be finite everywhere")
        return np.array(v, dtype=np.float64, order="C", copy=True)

    def require_finite(self, hamiltonian: np.ndarray, cells: np.ndarray, what: str = "Hamiltonians") -> None:
        """Raise ValueError when a Hamiltonian (or CFL rate) is NaN/Inf (never read as "not leaky"),
        naming the first such cell's state."""
        bad = ~np.isfinite(hamiltonian)
        if bad.any():
            cell = int(cells[int(np.flatnonzero(bad)[0])])
            x = [float(c[0]) for c in self.grid.coordinates(np.array([cell]))]
            raise ValueError(f"{self.name}: {int(bad.sum())} non-finite {what} (first at cell {cell}, "
                             f"state {x}); check the system's f/g/k and the values near that state")

    def check_mask(self, mask: np.ndarray, name: str) -> np.ndarray:
        """A boolean cell mask of the grid's shape, flattened; ValueError names ``name``."""
        m = np.asarray(mask, dtype=bool)
        if m.shape != self.grid.shape:
            raise ValueError(f"{name}: mask shape {m.shape} != grid shape {self.grid.shape}")
        return m.reshape(-1)

    def rate(self, values: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """``min(0, H_num)`` at cells: the viability time derivative (ValueError on NaN/Inf)."""
        ham = self.evaluator.evaluate(values, cells).hamiltonian
        self.require_finite(ham, cells)
        return np.minimum(ham, 0.0)

    def time_steps(self, cfl_rate: np.ndarray, updated: np.ndarray | None = None):
        """The step(s) for the ``updated`` cells (a mask over ``cfl_rate``; None: all of them).

        ``cfl_rate`` is the CFL rate of every evaluated cell. ``uniform``: one
        number from the bound over all evaluated cells; ``local``: one step per
        updated cell, from its own rate.
        """
        s = self.settings
        if s.time_step == "local":
            return local_time_steps(s.cfl, cfl_rate if updated is None else cfl_rate[updated], s.max_dt)
        return cfl_time_step(s.cfl, float(np.max(cfl_rate)) if np.size(cfl_rate) else 0.0, s.max_dt)

    def _report(self, stats: IterationStats, bar) -> None:
        if bar is not None:
            bar.update(1)
            bar.set_postfix(active=stats.active_cells, leaky=stats.leaky_cells, kernel=stats.kernel_cells)
        if self.progress is not None and self.progress(stats) is False:
            raise Cancelled(f"{self.name}: cancelled at iteration {stats.iteration}")

    def _bar(self):
        if not self.show_progress:
            return None
        from tqdm import tqdm

        return tqdm(desc=self.name, unit="it", leave=False, mininterval=0.5)

    def _finish(self, values, stop_reason, stats, t0, bar) -> RefineResult:
        if bar is not None:
            bar.close()
        return RefineResult(grid=self.grid, values=values.reshape(self.grid.shape), solver=self.name,
                            scheme=self.settings.scheme, stop_reason=stop_reason, iterations=stats,
                            wall_time=time.perf_counter() - t0,
                            settings=dict(self.settings.to_dict(), band_floor=float(self.below)))

    @staticmethod
    def now() -> float:
        return time.perf_counter()
