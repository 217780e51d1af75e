"""What a refinement returns: values, kernel, per-iteration stats, certificate."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from .grid import Grid

__all__ = ["IterationStats", "Certificate", "RefineResult", "TOL_RATE_FRACTION"]

#: a certificate's ``tol`` must be at most this part of :func:`march_ros.certificate.rate_scale`. Marches (WENO5) that ended
#: certified by the tolerance alone held cells more than one cell outside the exact kernel from 0.063 of
#: the scale up: the periodic system and the other cruise at 0.063 (12 and 26 cells), the double
#: integrator at 0.096 (90), and in units 100 and 10,000 times smaller with ``tol: 1e-3`` at 0.5 and 5
#: (999 and 1,216); none at 0.026 or below. The shipped problems are at 0.00003 (quadcopter) to 0.0021
#: (unicycle) of theirs
TOL_RATE_FRACTION = 0.01


@dataclass
class IterationStats:
    """One solver iteration (march iteration or global/local time step).

    ``check`` (march): this iteration's active set was a whole check, after which
    "no leaky cell" means no band cell leaks: Q_0, a dilation by the full stencil
    radius, or (``halo`` smaller than the radius) the cells whose stencil changed
    since the previous check. ``precision``: of this iteration's derivatives (``float32`` only in
    the first phase of a march with ``precision: float32``)."""

    iteration: int
    active_cells: int
    leaky_cells: int
    hamiltonians: int
    kernel_cells: int
    dt: float
    wall_time: float
    check: bool = False
    precision: str = "float64"


@dataclass
class Certificate:
    """Independent check of a value grid: Hamiltonians recomputed on the certified region.

    ``band_cells`` is the number of cells checked: the whole superlevel set ``V >= 0`` and the
    failure side ``-below < V < 0`` (with ``outside_cells``, only within that many cells of the
    kernel). ``leaky_cells`` counts those whose numerical Hamiltonian is below ``-tol`` or not
    finite, split into ``leaky_in_band`` (``V < eps``) and ``leaky_above_band``; it passes when
    there are none, every value is finite and the failure side is at least ``depth_needed`` deep
    (:func:`march_ros.certificate.failure_side_depth`), no kernel cell lies in the failure set
    (``unsafe_kernel_cells``) and none on a non-periodic edge of the grid where every admissible
    control leaves the grid (``forced_exit_cells`` of the ``edge_kernel_cells`` on such edges;
    ``edge_exit_cells`` of them can leave under some control or disturbance:
    :func:`march_ros.certificate.edge_exits`), nor one where no control both keeps the state in the grid
    and keeps V from falling (``edge_unverified_cells``, for the local LF Hamiltonian; -1 = not decided,
    which fails too when some kernel cell on an edge can leave the grid; ``edge_undecided`` says why:
    dissipation other than llf, boundary other than linear, or such cells excluded): past an edge the result would rest
    on the values the scheme continues there, which the grid cannot check (docs/algorithm.md "Grid
    edges"); :meth:`reasons` says why not.
    """

    band_cells: int
    leaky_cells: int
    min_hamiltonian: float
    tol: float
    eps: float
    scheme: str
    excluded_cells: int = 0
    below: float = 0.0
    outside_cells: int | None = None
    leaky_in_band: int = 0
    leaky_above_band: int = 0
    nonfinite_cells: int = 0
    kernel_cells: int = 0
    depth_needed: float = 0.0
    unsafe_kernel_cells: int = 0
    constraint_checked: bool = False
    edge_kernel_cells: int = 0
    edge_exit_cells: int = 0
    forced_exit_cells: int = 0
    forced_exit_edges: list = field(default_factory=list)
    edge_unverified_cells: int = -1
    edge_undecided: str = ""
    rate_scale: float = 0.0
    flat_leaky_cells: int = 0

    @property
    def passed(self) -> bool:
        return not self.reasons()

    def reasons(self) -> list[str]:
        """Why the grid is not certified (empty when it is)."""
        out = []
        if self.leaky_cells:
            out.append(f"{self.leaky_cells} leaky cells ({self.leaky_in_band} in the band V < {self.eps:g}, "
                       f"{self.leaky_above_band} above it; smallest H_num {self.min_hamiltonian:.4g} < -tol {self.tol:g})")
        if self.unsafe_kernel_cells:
            out.append(f"{self.unsafe_kernel_cells} kernel cells lie in the failure set (l < 0)")
        if self.kernel_cells == 0 and self.nonfinite_cells == 0:
            out.append("the kernel is empty: no state is certified safe")
        if self.forced_exit_cells:
            where = ", ".join(f"{n} through {axis} {side}" if side else f"{n} at {axis}"
                              for axis, side, n in self.forced_exit_edges)
            axes = ", ".join(dict.fromkeys(axis for axis, side, _ in self.forced_exit_edges if side)) or "the axes"
            out.append(f"{self.forced_exit_cells} kernel cells lie on the grid's edge where every admissible control "
                       f"leaves the grid ({where}): the grid cannot show that they stay safe; widen grid.lo/grid.hi "
                       f"along {axes} so that the kernel does not reach that edge")
        if self.edge_unverified_cells > 0:
            out.append(f"{self.edge_unverified_cells} kernel cells on the grid's edge hold only by a control that "
                       f"leaves the grid: no control both keeps the state in the grid and keeps V from falling; "
                       f"refine with this release's solvers (they keep the state in the grid at its edges) or "
                       f"widen grid.lo/grid.hi where the kernel reaches the edge")
        if self.edge_unverified_cells < 0 and self.edge_exit_cells > self.forced_exit_cells:
            out.append(f"{self.edge_exit_cells - self.forced_exit_cells} kernel cells on the grid's edge can leave "
                       f"it, and whether a control that stays in keeps V from falling is not decided "
                       f"({self.edge_undecided or 'not computed'}), or widen grid.lo/grid.hi so that the kernel "
                       f"does not reach the edge")
        if self.nonfinite_cells:
            out.append(f"{self.nonfinite_cells} NaN/Inf values or Hamiltonians")
        if self.rate_scale > 0 and self.tol > TOL_RATE_FRACTION * self.rate_scale:
            out.append(f"tol {self.tol:g} is {self.tol / self.rate_scale:.3g} of the rate at which V changes at its "
                       f"zero level ({self.rate_scale:.4g}: the median CFL rate there times the boundary's slope "
                       f"per cell), so leaks slower than tol are not seen; use solver.tol and certificate.tol "
                       f"<= {TOL_RATE_FRACTION * self.rate_scale:.3g} ({TOL_RATE_FRACTION:g} of it), or give V "
                       f"in the units of l")
        if self.flat_leaky_cells:
            out.append(f"{self.flat_leaky_cells} cells at the zero level leak faster than {TOL_RATE_FRACTION:g} of "
                       f"their own rate (the CFL rate times the cell's largest change of V to a neighbour), though "
                       f"not by tol: V is flat along that part of its zero level, where a small Hamiltonian moves "
                       f"the boundary fast; give a candidate that is not flattened along its zero level (e.g. in "
                       f"the units of l), or a smaller solver.tol")
        if self.below < self.depth_needed * (1 - 1e-9):
            out.append(f"the failure side is resolved {self.below:g} deep, less than the stencil reaches at the "
                       f"boundary's slope ({self.depth_needed:.4g}); use band_below >= {self.depth_needed:.4g}")
        return out


@dataclass
class RefineResult:
    """Output of a solver run."""

    grid: Grid
    values: np.ndarray
    solver: str
    scheme: str
    stop_reason: str
    iterations: list = field(default_factory=list)
    wall_time: float = 0.0
    certificate: Certificate | None = None
    settings: dict = field(default_factory=dict)

    @property
    def kernel(self) -> np.ndarray:
        """Boolean mask of the zero superlevel set (the viability kernel)."""
        return self.values >= 0

    @property
    def kernel_cells(self) -> int:
        return int(np.count_nonzero(self.values >= 0))

    @property
    def hamiltonians(self) -> int:
        """Hamiltonians evaluated by the solver (cells x RK stages), certificate excluded."""
        return int(sum(s.hamiltonians for s in self.iterations))

    @property
    def succeeded(self) -> bool:
        return self.stop_reason in ("converged", "no_leaks")

    def summary(self) -> dict:
        """Plain-data summary for ``--json`` and logs."""
        out = {"solver": self.solver, "scheme": self.scheme, "stop_reason": self.stop_reason,
               "grid": list(self.grid.shape), "cells": self.grid.size,
               "kernel_cells": self.kernel_cells, "hamiltonians": self.hamiltonians,
               "iterations": len(self.iterations), "wall_time": round(self.wall_time, 4)}
        if self.certificate is not None:
            out["certificate"] = asdict(self.certificate)
            out["leaky_cells"] = self.certificate.leaky_cells
        return out
