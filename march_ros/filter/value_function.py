"""Fast point queries of a refined value function: value, gradient, containment.

:class:`ValueFunction` wraps a :class:`~march_ros.value_grid.ValueGrid` and
answers ``value(x)``, ``gradient(x)`` and ``value_and_gradient(x)`` at a state
by **multilinear interpolation** of precomputed node data.

Gradient choice: the gradient is the multilinear interpolant of per-axis
finite-difference gradient grids computed once at construction (second-order
central differences inside, first-order one-sided differences at the edges of
non-periodic axes, central differences wrapped across periodic axes). This is
continuous in ``x`` (the derivative of the multilinear value interpolant would
be piecewise constant and jump at every cell face, which makes a CBF-QP
chatter) and is exact for functions that are affine along each axis; for
smooth functions its error is O(h^2) inside and O(h) at the edges.

All node data (value plus ``n`` gradient components) is stored channel-last in
one ``(prod(shape), n + 1)`` array so that a query is a single gather of the
``2**n`` cell corners and one small matrix product: a few microseconds per
query for n = 2 and roughly 10-20 us for n = 4, with no interpolator objects
built per call. Batches of states ``(k, n)`` use the same code path.

Outside the box of a non-periodic axis the query point is clamped to the box
(constant extrapolation); use :meth:`ValueFunction.contains` to detect that.
No ROS imports here.
"""
from __future__ import annotations

import itertools
import math

import numpy as np

from ..grid import Grid
from ..value_grid import ValueGrid

__all__ = ["ValueFunction", "gradient_grids"]


def gradient_grids(grid: Grid, values: np.ndarray) -> list[np.ndarray]:
    """Per-axis finite-difference gradient of node values (see module docstring)."""
    values = np.asarray(values, dtype=np.float64)
    h = grid.spacing
    out = []
    for d in range(grid.ndim):
        if grid.periodic[d]:
            g = (np.roll(values, -1, axis=d) - np.roll(values, 1, axis=d)) / (2.0 * h[d])
        else:
            g = np.gradient(values, h[d], axis=d, edge_order=1)
        out.append(g)
    return out


class ValueFunction:
    """Multilinear interpolation of a value grid and of its gradient grids.

    Args:
        value_grid: a :class:`ValueGrid` (or anything with ``grid`` and ``values``).

    Raises:
        ValueError: if the values are not finite or do not match the grid shape.
    """

    def __init__(self, value_grid: ValueGrid):
        grid: Grid = value_grid.grid
        values = np.asarray(value_grid.values, dtype=np.float64)
        if values.shape != tuple(grid.shape):
            raise ValueError(f"values: shape {values.shape} does not match grid shape {grid.shape}")
        if not np.all(np.isfinite(values)):
            raise ValueError("values: contain NaN/Inf; refine again or fix the grid source")
        self.value_grid = value_grid
        self.grid = grid
        n = grid.ndim
        self.ndim = n
        self._lo = np.array(grid.lo, dtype=np.float64)
        self._hi = np.array(grid.hi, dtype=np.float64)
        self._inv_h = 1.0 / grid.spacing
        self._shape = np.array(grid.shape, dtype=np.int64)
        self._periodic = np.array(grid.periodic, dtype=bool)
        self._any_periodic = bool(self._periodic.any())
        self._span = self._hi - self._lo
        # highest valid lower-corner index per axis: N-2 (non-periodic), N-1 (periodic, wraps)
        self._i0_max = np.where(self._periodic, self._shape - 1, self._shape - 2)
        self._t_max = np.where(self._periodic, self._shape.astype(float), self._shape - 1.0)
        self._strides = np.array(grid.strides, dtype=np.int64)
        # corner bit patterns (2^n, n)
        self._bits = np.array(list(itertools.product((0, 1), repeat=n)), dtype=np.int64)
        self._bitsb = self._bits.astype(bool)
        self._offsets = self._bits @ self._strides  # corner flat offsets without wrapping
        self._lo_l, self._inv_h_l = self._lo.tolist(), self._inv_h.tolist()
        self._t_max_l, self._i0_max_l = self._t_max.tolist(), self._i0_max.tolist()
        self._strides_l = self._strides.tolist()
        self._hi_l, self._per_l = self._hi.tolist(), self._periodic.tolist()
        self._nbits = ~self._bitsb
        grads = gradient_grids(grid, values)
        self._data = np.ascontiguousarray(
            np.stack([values] + grads, axis=-1).reshape(-1, n + 1))

    # ---- queries ---------------------------------------------------------
    def _corners(self, x: np.ndarray):
        """Flat corner indices (k, 2^n) and weights (k, 2^n) for states x (k, n)."""
        t = (x - self._lo) * self._inv_h
        if self._any_periodic:
            t = np.where(self._periodic, np.mod(t, self._shape), t)
        t = np.clip(t, 0.0, self._t_max)
        i0 = np.minimum(t.astype(np.int64), self._i0_max)
        w = t - i0
        i1 = i0 + 1
        if self._any_periodic:
            i1 = np.where(self._periodic, i1 % self._shape, i1)
        # (k, 2^n, n): choose i0 or i1 per corner bit
        idx = np.where(self._bitsb, i1[:, None, :], i0[:, None, :]) @ self._strides
        wt = np.where(self._bitsb, w[:, None, :], 1.0 - w[:, None, :]).prod(axis=-1)
        return idx, wt

    def _point(self, x: np.ndarray) -> np.ndarray:
        """(n+1,) = value and gradient at one state (fast path: Python scalars, one gather)."""
        if self._any_periodic:
            t = (x - self._lo) * self._inv_h
            t = np.where(self._periodic, np.mod(t, self._shape), t)
            t = np.clip(t, 0.0, self._t_max)
            i0 = np.minimum(t.astype(np.int64), self._i0_max)
            w = t - i0
            i1 = np.where(self._periodic, (i0 + 1) % self._shape, i0 + 1)
            idx = np.where(self._bitsb, i1, i0) @ self._strides
            wt = np.where(self._bitsb, w, 1.0 - w).prod(axis=1)
            return wt @ self._data[idx]
        base = 0
        wt = [1.0]
        for xd, lo, ih, tmax, imax, st in zip(x.tolist(), self._lo_l, self._inv_h_l, self._t_max_l,
                                               self._i0_max_l, self._strides_l):
            t = (xd - lo) * ih
            t = 0.0 if t < 0.0 else (tmax if t > tmax else t)
            i = int(t)
            if i > imax:
                i = imax
            w = t - i
            base += i * st
            wt = [a * b for a in wt for b in (1.0 - w, w)]
        return np.dot(wt, self._data[self._offsets + base])

    def value_and_gradient(self, x) -> tuple:
        """``(V(x), gradV(x))``: float and (n,) for one state; (k,) and (k, n) for a batch (k, n)."""
        xa = np.asarray(x, dtype=np.float64)
        single = xa.ndim == 1
        if xa.shape[-1] != self.ndim or xa.ndim > 2:
            raise ValueError(f"x: expected {self.ndim} state entries (or a (k, {self.ndim}) batch), "
                             f"got shape {xa.shape}")
        if single:
            out = self._point(xa)
            return float(out[0]), out[1:]
        idx, wt = self._corners(xa)
        # (k, 2^n) x (k, 2^n, n+1) -> (k, n+1)
        out = np.einsum("kc,kcj->kj", wt, self._data[idx])
        return out[:, 0], out[:, 1:]

    def value(self, x):
        """Interpolated value at one state (float) or a batch (k,)."""
        xa = np.asarray(x, dtype=np.float64)
        if xa.ndim == 2 and xa.shape[1] == self.ndim:  # batch: gather the value channel only
            idx, wt = self._corners(xa)
            return np.einsum("kc,kc->k", wt, self._data[idx, 0])
        return self.value_and_gradient(x)[0]

    def gradient(self, x):
        """Interpolated gradient at one state (n,) or a batch (k, n)."""
        return self.value_and_gradient(x)[1]

    def contains(self, x) -> bool:
        """True if ``x`` has ``ndim`` finite entries inside the grid box (periodic axes always)."""
        xa = np.asarray(x, dtype=np.float64).reshape(-1)
        if xa.size != self.ndim:
            return False
        for xd, lo, hi, per in zip(xa.tolist(), self._lo_l, self._hi_l, self._per_l):
            if not math.isfinite(xd):
                return False
            if not per and not lo <= xd <= hi:
                return False
        return True

    def contains_batch(self, x) -> np.ndarray:
        """:meth:`contains` for a batch of states (k, n): (k,) booleans."""
        xa = np.asarray(x, dtype=np.float64)
        inside = np.isfinite(xa) & (self._periodic | ((xa >= self._lo) & (xa <= self._hi)))
        return inside.all(axis=1)

    def clamp(self, x) -> np.ndarray:
        """Nearest point of the grid box (periodic coordinates wrapped into [lo, hi))."""
        xa = np.asarray(x, dtype=np.float64).reshape(-1)
        out = np.clip(xa, self._lo, self._hi)
        if self._any_periodic:
            out = np.where(self._periodic, self._lo + np.mod(xa - self._lo, self._span), out)
        return out
