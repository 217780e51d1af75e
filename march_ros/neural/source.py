"""Nominal CBF source from a trained MLP barrier (thesis section 5.2.1).

The failure set is ``L := {h < 0}`` on the grid, and the initial values are
re-initialised to the signed distance to ``L`` (positive where ``h >= 0``),
in state units with the periodic phi axis wrapped.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..grid import Grid, signed_distance
from .mlp import MLP, STATE_DIM

__all__ = ["mlp_values_on_grid", "mlp_initial_values"]


def _as_mlp(mlp_path) -> MLP:
    if isinstance(mlp_path, MLP):
        return mlp_path
    if not isinstance(mlp_path, str) or not mlp_path:
        raise ValueError(f"nominal.path: give the MLP .npz path for nominal.type mlp, got {mlp_path!r}")
    return MLP.load(mlp_path)


#: batches evaluated together on the thread pool (memory: two activation buffers per batch)
GROUP_BATCHES = 4


def mlp_values_on_grid(grid: Grid, mlp_path, batch: int = 200000) -> np.ndarray:
    """``h`` at every grid point (shape ``grid.shape``); ``mlp_path`` is a path or an MLP."""
    if grid.ndim != STATE_DIM:
        raise ValueError(f"nominal.type mlp: the grid must be 4-D (z, v_z, phi, omega), "
                         f"got {grid.ndim}-D; use the quadcopter system")
    mlp = _as_mlp(mlp_path)
    out = np.empty(grid.shape)
    flat = out.reshape(-1)
    starts = list(range(0, grid.size, batch))
    workers = min(len(starts), _cpu_count())

    def states(start: int) -> np.ndarray:
        return np.stack(grid.coordinates(np.arange(start, min(start + batch, grid.size))), axis=1)

    if workers <= 1:
        for start in starts:
            flat[start:start + batch] = mlp.value(states(start))
        return out
    # a few batches at a time (at most GROUP_BATCHES, whatever the number of CPUs: two activation
    # buffers per batch): the products in this thread, each layer's tanh on the pool
    scratch: list = []
    size = min(2 * workers, GROUP_BATCHES)
    with ThreadPoolExecutor(workers) as pool:
        for g in range(0, len(starts), size):
            group = starts[g:g + size]
            for start, h in zip(group, mlp.values_of_batches([states(s) for s in group], pool.map, scratch)):
                flat[start:start + batch] = h
    return out


def _cpu_count() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover (not Linux)
        return os.cpu_count() or 1


def mlp_initial_values(grid: Grid, mlp_path) -> np.ndarray:
    """``V_0`` = signed distance to ``L = {h < 0}`` (thesis 5.2.1), shape ``grid.shape``.

    Raises ValueError (naming ``nominal.path``) when the file is missing or when
    ``h`` has one sign on the whole grid (no boundary to measure to).
    """
    h = mlp_values_on_grid(grid, mlp_path)
    inside = h >= 0
    if inside.all() or not inside.any():
        raise ValueError(f"nominal.path: the MLP barrier is {'>= 0' if inside.all() else '< 0'} on the whole "
                         "grid, so L = {h < 0} has no boundary; check the network and grid.lo/hi")
    return signed_distance(grid, inside)
