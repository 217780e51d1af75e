"""Algorithm 1 step 2: certify the band cells of an MLP candidate by branch and bound over boxes.

A cell is the box of half a grid spacing around its grid point. A cell is
certified when the lower bound of the CBF condition over its box
(``condition_bound.cell_condition_lower_bound``) is >= 0. A cell whose bound is
negative is bisected on every axis (16 sub-boxes) and certified when all of
them are, up to ``depth`` levels; a box whose centre violates the condition is
refuted at once (it can never be certified, and that is a true leak at a
sampled point). The certified mask is the set C that
``RefineProblem.solve(certified=C)`` removes from Q_0.

C certifies the CBF condition of the network ``h`` on each cell. The march
works on ``V_0`` = signed distance to ``{h < 0}`` (thesis 5.2.1), whose zero
level set matches ``h``'s only to grid resolution; that is the thesis's
shortcut, not something this certification proves about ``V_0``.
"""
from __future__ import annotations

import time

import numpy as np

from ..grid import Grid
from . import condition_bound_numba
from .condition_bound import cell_condition_lower_bound, resolve_backend
from .leakiness import barrier_condition
from .mlp import MLP, STATE_DIM
from .source import mlp_initial_values

__all__ = ["certify_band", "certify_for_problem"]


def _cell_boxes(grid: Grid, cells: np.ndarray, splits: int):
    """The boxes (lo, hi) of ``cells`` (flat indices), each cut into ``splits**d`` sub-boxes."""
    idx = grid.unravel(cells)
    x = np.stack(grid.coordinates(cells, idx), axis=1)
    h = grid.spacing
    if splits == 1:
        return x - 0.5 * h, x + 0.5 * h
    return _split_boxes(x - 0.5 * h, x + 0.5 * h, splits)


def _split_boxes(lo, hi, splits: int = 2):
    """Each box (N, d) cut into ``splits**d`` equal sub-boxes: (N * splits**d, d), box-major."""
    d = lo.shape[1]
    k = np.arange(splits)
    offs = np.stack(np.meshgrid(*[k] * d, indexing="ij"), axis=-1).reshape(-1, d)
    sub = (hi - lo) / splits
    slo = lo[:, None, :] + offs[None, :, :] * sub[:, None, :]
    shi = np.where(offs[None, :, :] == splits - 1, hi[:, None, :], slo + sub[:, None, :])
    return slo.reshape(-1, d), shi.reshape(-1, d)


class _BranchAndBound:
    """Branch and bound over boxes: bound, refute at the centre, bisect, recurse."""

    def __init__(self, mlp, dynamics, gamma, batch, backend):
        self.mlp, self.dynamics, self.gamma, self.batch = mlp, dynamics, gamma, batch
        self.backend = resolve_backend(backend)
        self.packed = None
        if self.backend == "numba":
            self.packed = condition_bound_numba.pack(mlp)
        self.condition = barrier_condition
        self.boxes = 0
        self.refuted_roots = 0

    def bound(self, lo, hi):
        out = np.empty(lo.shape[0])
        for s in range(0, lo.shape[0], self.batch):
            out[s:s + self.batch] = cell_condition_lower_bound(
                self.mlp, self.dynamics, lo[s:s + self.batch], hi[s:s + self.batch], self.gamma,
                backend=self.backend, _packed=self.packed)[0]
        self.boxes += lo.shape[0]
        return out

    def check(self, lo, hi, depth: int, group: int = 1, root: bool = False):
        """Per box: certified? Boxes come in sibling groups of ``group``; a group with a
        refuted member (violating centre) is dead, and none of its boxes is refined."""
        ok = self.bound(lo, hi) >= 0.0
        if depth <= 0:
            return ok
        idx = np.flatnonzero(~ok)
        if idx.size == 0:
            return ok
        centre = self.condition(self.mlp, self.dynamics, 0.5 * (lo[idx] + hi[idx]), self.gamma)
        refuted = np.zeros(ok.size, dtype=bool)
        refuted[idx[centre < 0]] = True       # a violating centre: the box can never be certified
        if root:
            self.refuted_roots += int(refuted.sum())
        dead = np.repeat(refuted.reshape(-1, group).any(axis=1), group) if group > 1 else refuted
        idx = np.flatnonzero(~ok & ~dead)
        if idx.size:
            clo, chi = _split_boxes(lo[idx], hi[idx], 2)
            sub = self.check(clo, chi, depth - 1, group=2 ** STATE_DIM)
            ok[idx] = sub.reshape(idx.size, -1).all(axis=1)
        return ok


def certify_band(mlp: MLP, dynamics, grid: Grid, values: np.ndarray, eps: float,
                 gamma: float | None = None, band: np.ndarray | None = None,
                 batch: int = 4000, splits: int = 1, depth: int = 1, backend: str = "auto"):
    """Algorithm 1 step 2: the oracle-certified mask C over the band ``|V_0| < eps``.

    Args:
        mlp: the barrier network ``h``.
        dynamics: the quadcopter (``march_ros.systems.quadcopter.Quadcopter``).
        grid: the 4-D grid ``values`` lives on.
        values: ``V_0`` on the grid (e.g. :func:`march_ros.neural.source.mlp_initial_values`).
        eps: band half-width; cells with ``|V_0| < eps`` are checked.
        gamma: the CBF rate; default the network's training gamma (metadata).
        band: optional boolean mask of the cells to check instead of ``|V_0| < eps``.
        batch: boxes per vectorised batch (memory ~ 0.1 MB per box for a 2 x 32 net).
        splits: cut every cell into ``splits**4`` sub-boxes before bounding (>= 1).
        depth: adaptive refinement: a box whose bound is negative but whose centre
            satisfies the condition is bisected on every axis (16 children), up to
            ``depth`` times; it is certified when all its children are. A box with a
            violating child centre is given up at once.
        backend: ``auto`` (numba when installed), ``numba`` or ``numpy`` (see
            :func:`cell_condition_lower_bound`); both compute the same bounds.

    Returns ``(certified, stats)``: a boolean mask of ``grid.shape`` (True only on
    checked cells whose every (sub-)box bound is >= 0) and a dict with
    ``cells_checked``, ``certified``, ``fraction``, ``refuted`` (cells whose
    centre violates the condition: certainly not certifiable), ``boxes_bounded``,
    ``seconds``, ``gamma``, ``eps``, ``splits``, ``depth``.
    """
    t0 = time.perf_counter()
    if grid.ndim != STATE_DIM:
        raise ValueError(f"oracle: grid must be 4-D (z, v_z, phi, omega), got {grid.ndim}-D")
    values = np.asarray(values, dtype=np.float64)
    if values.shape != grid.shape:
        raise ValueError(f"oracle: values shape {values.shape} != grid shape {grid.shape}")
    if gamma is None:
        gamma = mlp.gamma
        if gamma is None:
            raise ValueError("oracle: gamma not given and the network's metadata has none; pass gamma=")
    gamma = float(gamma)
    if not np.isfinite(gamma) or gamma < 0:
        raise ValueError(f"oracle: gamma must be a finite number >= 0, got {gamma}")
    if not (isinstance(splits, (int, np.integer)) and splits >= 1):
        raise ValueError(f"oracle: splits must be an integer >= 1, got {splits!r}")
    if not (isinstance(depth, (int, np.integer)) and depth >= 0):
        raise ValueError(f"oracle: depth must be an integer >= 0, got {depth!r}")
    if not (isinstance(batch, (int, np.integer)) and batch >= 1):
        raise ValueError(f"oracle: batch must be an integer >= 1, got {batch!r}")
    if band is None:
        eps = float(eps)
        if not eps > 0:
            raise ValueError(f"oracle: eps must be > 0, got {eps}")
        band = np.abs(values) < eps
    else:
        band = np.asarray(band, dtype=bool)
        if band.shape != grid.shape:
            raise ValueError(f"oracle: band mask shape {band.shape} != grid shape {grid.shape}")
    cells = np.flatnonzero(band.reshape(-1))
    ok = np.zeros(cells.size, dtype=bool)
    checker = _BranchAndBound(mlp, dynamics, gamma, int(batch), backend)
    per = max(1, 50000 // (splits ** STATE_DIM))
    for s in range(0, cells.size, per):
        chunk = cells[s:s + per]
        lo, hi = _cell_boxes(grid, chunk, splits)
        sub = checker.check(lo, hi, int(depth), group=splits ** STATE_DIM, root=splits == 1)
        ok[s:s + per] = sub.reshape(chunk.size, -1).all(axis=1)
    certified = np.zeros(grid.size, dtype=bool)
    certified[cells[ok]] = True
    n = int(cells.size)
    stats = {"cells_checked": n, "certified": int(ok.sum()),
             "fraction": float(ok.sum() / n) if n else 0.0,
             "refuted": int(checker.refuted_roots) if splits == 1 else None,
             "boxes_bounded": int(checker.boxes),
             "seconds": time.perf_counter() - t0, "gamma": gamma,
             "eps": None if eps is None else float(eps), "splits": int(splits), "depth": int(depth),
             "backend": checker.backend}
    return certified.reshape(grid.shape), stats


def certify_for_problem(problem, mlp_path: str, values: np.ndarray | None = None, depth: int = 1,
                        backend: str = "auto", gamma: float | None = None):
    """Oracle mask C for a ``RefineProblem`` on exactly the march's Q_0 band.

    ``values`` default: :func:`march_ros.neural.source.mlp_initial_values` on the
    problem's grid. The band is ``problem.settings.in_band`` (``-band_below < V_0 <
    eps``), so ``problem.solve(certified=C)`` removes every certified cell from Q_0.
    Returns ``(C, stats)`` as :func:`certify_band`.
    """
    grid = problem.grid
    v0 = mlp_initial_values(grid, mlp_path) if values is None else np.asarray(values, dtype=np.float64)
    if v0.shape != grid.shape:
        raise ValueError(f"oracle: values shape {v0.shape} != grid shape {grid.shape}")
    band = problem.settings.in_band(v0.reshape(-1)).reshape(grid.shape)
    mlp = mlp_path if isinstance(mlp_path, MLP) else MLP.load(mlp_path)
    return certify_band(mlp, problem.dynamics, grid, v0, problem.settings.eps, gamma=gamma, band=band,
                        depth=depth, backend=backend)
