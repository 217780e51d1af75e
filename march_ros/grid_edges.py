"""The state constraint of the grid's non-periodic edges, as the solvers apply it.

Past a non-periodic edge the stencils read ghost values continued from the edge cell and its
neighbour: they say nothing about the states beyond the edge. A kernel cell on the edge is safe by
the grid only where one control both keeps the state in the grid and keeps V from falling, and that
is what the certificate checks there (:func:`march_ros.certificate.edge_unverified`). The solvers
evaluate such a cell with the controls restricted to those that stay in: its local Lax-Friedrichs
Hamiltonian less what the control term ``max_u p_bar . g u`` loses under the restriction
(:func:`march_ros.certificate.restricted_control_loss`). Leaving the grid so counts as failing, and
the kernel they compute is that of the constraint set within the grid box.

The cells on an edge that were in the kernel of the initial values (``V_0 >= 0``) and can leave under
some control or disturbance get the restriction: in full while ``V >= 0`` (where the certificate checks
it), fading out linearly over ``-fade < V < 0`` (``fade``: the failure-side depth the certificate
needs at the initial values), and none below. Below zero the Hamiltonian stays at most the scheme's,
which the certificate checks there, so the solvers' stop implies both checks. A rule that switched
off at zero would turn rounding into different Hamiltonians: mirror cells of the 9^6 planar
quadrotor ended 5e-4 apart in the kernel; the fade keeps the rule continuous in V and spares the
cells deep on the failure side (58 % of the edge cells the quadcopter's march evaluates have
``V < -0.5``). The edges' dynamics are computed once, for the kernel of the initial values (the
solvers only lower values, so the kernel only shrinks).

Where no control stays in (a cell forced out, or a corner of several edges that no candidate control
of the box decides), the Hamiltonian is at most
``-(rate (V + tol) + 2 tol)`` with the cell's CFL rate: the cell is lowered until it leaves the kernel,
which the certificate requires. The bound is continuous in V and positive once V is below
``-tol (1 + 2 / rate)``, so the scheme's Hamiltonian takes over just below zero (lowering such a cell
to the band floor would steepen the boundary, and the floor would follow it down).
"""
from __future__ import annotations

import numpy as np

from .certificate import _edge_analysis, control_coefficients, restricted_control_loss
from .dynamics import ControlAffineDynamics
from .grid import Grid

__all__ = ["GridEdgeConstraint"]


class GridEdgeConstraint:
    """Restrict the controls at the kernel's cells on non-periodic edges to those that keep the state in
    the grid (module docstring). ``values``: the initial values (their kernel bounds every later one).

    ``derivatives(values, cells)`` gives the left and right derivatives ``(p_minus, p_plus)`` of the
    evaluator whose Hamiltonians are corrected (:meth:`HamiltonianEvaluator.derivatives`)."""

    def __init__(self, grid: Grid, dynamics: ControlAffineDynamics, values: np.ndarray, derivatives, tol: float,
                 fade: float):
        self.grid = grid
        self.tol = float(tol)
        #: the restriction fades out linearly over ``-fade < V < 0`` (full at ``V >= 0``, none below)
        self.fade = float(fade)
        self._derivatives = derivatives
        e = _edge_analysis(grid, dynamics, np.asarray(values).reshape(grid.shape))
        self._edges = e
        #: the edge cells of the initial kernel that can leave the grid (sorted flat indices)
        self.cells = e["cells"][e["leaves"]] if e["n"] else np.zeros(0, dtype=np.int64)
        self._rows = np.flatnonzero(e["leaves"]) if e["n"] else np.zeros(0, dtype=np.int64)
        #: cells whose Hamiltonian was restricted, over the constraint's life
        self.restricted = 0
        # a byte per grid cell: 1 at the cells above (one gather finds them among the evaluated cells)
        self._mask = np.zeros(grid.size, dtype=np.bool_)
        self._mask[self.cells] = True

    def __bool__(self) -> bool:
        return self.cells.size > 0

    def apply(self, values: np.ndarray, cells: np.ndarray, hamiltonian: np.ndarray, cfl_rate: np.ndarray) -> None:
        """Lower ``hamiltonian`` (at flat ``cells`` of flat ``values``) in place at the initial kernel's edge
        cells that can leave the grid, to the Hamiltonian with the controls that stay in."""
        if self.cells.size == 0 or cells.size == 0:
            return
        pos = np.flatnonzero(self._mask[cells])
        v = values[cells[pos]]
        near = v > -self.fade  # (NaN: not restricted; the solvers refuse it)
        pos, v = pos[near], v[near]
        if pos.size == 0:
            return
        at = np.searchsorted(self.cells, cells[pos])
        rows = self._rows[at]
        e = self._edges
        b = control_coefficients(e, rows, self._derivatives(values, cells[pos]))
        loss = restricted_control_loss(e, rows, b, exact=False)
        weight = np.clip(1.0 + v / self.fade, 0.0, 1.0)
        h = hamiltonian[pos].copy()
        fin = np.isfinite(loss)
        h[fin] -= weight[fin] * loss[fin]
        out = np.flatnonzero(~fin)
        if out.size:  # no control stays in: lower the cell until it leaves the kernel (module docstring)
            h[out] = np.minimum(h[out], -(cfl_rate[pos[out]] * (v[out] + self.tol) + 2 * self.tol))
        hamiltonian[pos] = h
        self.restricted += int(pos.size)
