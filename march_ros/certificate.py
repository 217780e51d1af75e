"""Independent certificate of a value grid: recompute Hamiltonians on the whole band."""
from __future__ import annotations

import numpy as np

from .dilation import near_kernel_mask
from .dynamics import ControlAffineDynamics
from .grid import Grid
from .hamiltonian import HamiltonianEvaluator
from .result import Certificate

__all__ = ["certify"]


def certify(grid: Grid, dynamics: ControlAffineDynamics, values: np.ndarray, scheme: str = "weno5",
            eps: float = 1.0, tol: float = 1e-3, boundary: str = "linear",
            exclude: np.ndarray | None = None, below: float | None = None,
            dissipation: str = "auto", outside_cells: int | None = None) -> Certificate:
    """Count band cells (``-below < V < eps``, below defaults to eps) whose Hamiltonian is below ``-tol``.

    ``outside_cells`` limits the failure side of the band to cells within that many cells of a
    kernel cell, as the solvers' setting of that name does; None: no limit.

    It shares no state with the solver that made ``values``: the band is found
    afresh and every band cell is evaluated. ``exclude`` (e.g. oracle-certified
    cells) are not counted.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.shape != grid.shape:
        raise ValueError(f"values: shape {v.shape} does not match grid shape {grid.shape}")
    band = (v < eps) & (v > -(eps if below is None else below))
    reach = None if outside_cells is None else int(outside_cells)
    if reach is not None:
        band &= near_kernel_mask(grid, reach, v).reshape(v.shape)
    excluded = 0
    if exclude is not None:
        ex = np.asarray(exclude, dtype=bool) & band
        excluded = int(ex.sum())
        band &= ~ex
    cells = np.flatnonzero(band.reshape(-1))
    ev = HamiltonianEvaluator(grid, dynamics, scheme, boundary, dissipation=dissipation)
    ham = ev.evaluate(np.ascontiguousarray(v).reshape(-1), cells).hamiltonian if cells.size else np.zeros(0)
    return Certificate(band_cells=int(cells.size), leaky_cells=int(np.count_nonzero(ham < -tol)),
                       min_hamiltonian=float(ham.min()) if ham.size else 0.0, tol=float(tol),
                       eps=float(eps), scheme=scheme, excluded_cells=excluded,
                       below=float(eps if below is None else below), outside_cells=reach)
