"""N-dimensional rectilinear grids and signed distances on them.

A :class:`Grid` is a box ``[lo, hi]`` sampled by ``shape`` points per axis. A
non-periodic axis holds its end points (``lo`` and ``hi`` are grid points); a
periodic axis covers ``[lo, hi)`` and wraps around. Cells are addressed either
by multi-index or by flat index in C order (last axis fastest), which is how
the evaluation core gathers stencils.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .distance_transform import squared_distance_to

__all__ = ["Grid", "signed_distance"]


@dataclass(frozen=True)
class Grid:
    """A rectilinear grid over the box ``lo`` .. ``hi``.

    Args:
        lo: lower corner, one value per axis.
        hi: upper corner; must exceed ``lo`` on every axis.
        shape: number of grid points per axis (at least 2, 5 for periodic axes).
        periodic: per-axis flag; a periodic axis covers ``[lo, hi)``.
    """

    lo: tuple
    hi: tuple
    shape: tuple
    periodic: tuple

    def __init__(self, lo: Sequence[float], hi: Sequence[float], shape: Sequence[int],
                 periodic: Sequence[bool] | None = None):
        lo_t = tuple(float(v) for v in np.atleast_1d(lo))
        hi_t = tuple(float(v) for v in np.atleast_1d(hi))
        shape_t = tuple(int(n) for n in np.atleast_1d(shape))
        n = len(shape_t)
        per_t = tuple(bool(p) for p in (periodic if periodic is not None else [False] * n))
        if not (len(lo_t) == len(hi_t) == n == len(per_t)):
            raise ValueError(
                f"grid: lo ({len(lo_t)}), hi ({len(hi_t)}), shape ({n}) and periodic ({len(per_t)}) "
                "must have one entry per state axis")
        for d in range(n):
            if not (np.isfinite(lo_t[d]) and np.isfinite(hi_t[d])):
                raise ValueError(f"grid: lo[{d}]/hi[{d}] must be finite numbers")
            if not lo_t[d] < hi_t[d]:
                raise ValueError(
                    f"grid: lo[{d}]={lo_t[d]} must be < hi[{d}]={hi_t[d]}; swap or fix the bounds")
            if shape_t[d] < 2:
                raise ValueError(f"grid: shape[{d}]={shape_t[d]} must be >= 2 points")
        object.__setattr__(self, "lo", lo_t)
        object.__setattr__(self, "hi", hi_t)
        object.__setattr__(self, "shape", shape_t)
        object.__setattr__(self, "periodic", per_t)

    # ---- basic geometry -------------------------------------------------
    @property
    def ndim(self) -> int:
        """Number of state axes."""
        return len(self.shape)

    @property
    def size(self) -> int:
        """Number of grid cells."""
        return int(np.prod(self.shape))

    @property
    def spacing(self) -> np.ndarray:
        """Distance between neighbouring grid points along each axis."""
        lo, hi, n = np.array(self.lo), np.array(self.hi), np.array(self.shape)
        per = np.array(self.periodic)
        return np.where(per, (hi - lo) / n, (hi - lo) / (n - 1))

    @property
    def strides(self) -> np.ndarray:
        """Flat-index stride of each axis (C order), in cells."""
        s = np.ones(self.ndim, dtype=np.int64)
        for d in range(self.ndim - 2, -1, -1):
            s[d] = s[d + 1] * self.shape[d + 1]
        return s

    @property
    def axes(self) -> list[np.ndarray]:
        """Coordinates of the grid points along each axis."""
        h = self.spacing
        return [self.lo[d] + h[d] * np.arange(self.shape[d]) for d in range(self.ndim)]

    def mesh(self) -> list[np.ndarray]:
        """Coordinate arrays of every cell (``indexing='ij'``), one per axis."""
        return np.meshgrid(*self.axes, indexing="ij")

    # ---- flat index helpers --------------------------------------------
    def unravel(self, cells: np.ndarray) -> list[np.ndarray]:
        """Multi-index of each flat cell index (one int array per axis)."""
        return list(np.unravel_index(np.asarray(cells, dtype=np.int64), self.shape))

    def coordinates(self, cells: np.ndarray, index: list[np.ndarray] | None = None) -> list[np.ndarray]:
        """State coordinates of flat cell indices, one array per axis."""
        idx = self.unravel(cells) if index is None else index
        h = self.spacing
        return [self.lo[d] + h[d] * idx[d] for d in range(self.ndim)]

    def contains(self, x: np.ndarray) -> bool:
        """Whether state ``x`` lies in the grid box (periodic axes always do)."""
        x = np.asarray(x, dtype=float)
        for d in range(self.ndim):
            if self.periodic[d]:
                continue
            if not (self.lo[d] <= x[d] <= self.hi[d]):
                return False
        return True

    def to_dict(self) -> dict:
        """Plain-data description (for hashing, JSON and files)."""
        return {"lo": list(self.lo), "hi": list(self.hi), "shape": list(self.shape),
                "periodic": list(self.periodic)}


def signed_distance(grid: Grid, inside: np.ndarray) -> np.ndarray:
    """Signed distance, in state units, to the boundary of a cell mask.

    Positive on cells where ``inside`` is True, negative elsewhere. The
    boundary is taken half-way between a True cell and its False neighbour,
    so a cell next to the boundary gets +-(h/2) along that axis. Periodic axes
    wrap. Raises ValueError when the mask is all True or all False (there is
    no boundary to measure to).
    """
    inside = np.asarray(inside, dtype=bool)
    if inside.shape != grid.shape:
        raise ValueError(f"signed_distance: mask shape {inside.shape} != grid shape {grid.shape}")
    if inside.all() or not inside.any():
        raise ValueError("signed_distance: the mask has no boundary (all cells on one side)")
    h = grid.spacing
    # a periodic axis is unrolled by n // 2 + 1 cells on each side: the nearest cell of the other side is at
    # most half a period away along it, so every cell of the middle copy sees it (and the padded array's
    # ends are no boundary to the transform)
    pad = [(min(n, n // 2 + 1),) * 2 if p else (0, 0) for n, p in zip(grid.shape, grid.periodic)]
    m = np.pad(inside, pad, mode="wrap") if any(grid.periodic) else inside
    d_in = squared_distance_to(~m, h)
    d_out = squared_distance_to(m, h)
    np.sqrt(d_in, out=d_in)  # in place: no second grid-sized array per transform
    np.sqrt(d_out, out=d_out)
    if any(grid.periodic):
        sl = tuple(slice(a, a + n) for (a, _), n in zip(pad, grid.shape))
        d_in, d_out = d_in[sl], d_out[sl]
    # the transform measures to the nearest cell centre of the other side; move the zero level half a
    # cell towards it.
    half = 0.5 * float(np.min(h))
    return np.where(inside, d_in - half, -(d_out - half))
