"""Fused stencil gather + upwind derivatives, compiled with numba.

The same arithmetic as :mod:`march_ros.finite_differences` plus the gathers
of :class:`march_ros.hamiltonian.HamiltonianEvaluator`, done per cell in one
compiled loop (no ``(2r+1, M)`` temporaries, one pass over memory). The numpy
path stays as the reference; tests check the two agree to rounding.
"""
from __future__ import annotations

import numpy as np

try:  # numba is a dependency, but the core still works without it
    import numba as nb
except ImportError:  # pragma: no cover
    nb = None

__all__ = ["AVAILABLE", "fused_derivatives", "SCHEME_IDS"]

AVAILABLE = nb is not None
SCHEME_IDS = {"first": 0, "eno2": 1, "weno3": 2, "weno5": 3}
BOUNDARY_IDS = {"linear": 0, "away_from_zero": 1}

_BLOCK = 2048

if AVAILABLE:
    @nb.njit(cache=True, inline="always", fastmath=True)
    def _weno3_side(a, b, c):
        phi0 = 0.5 * (3.0 * b - a)
        phi1 = 0.5 * (b + c)
        beta0 = (b - a) ** 2
        beta1 = (c - b) ** 2
        eps = 1e-6 * max(a * a, b * b, c * c) + 1e-99
        a0 = (1.0 / 3.0) / (eps + beta0) ** 2
        a1 = (2.0 / 3.0) / (eps + beta1) ** 2
        return (a0 * phi0 + a1 * phi1) / (a0 + a1)

    @nb.njit(cache=True, inline="always", fastmath=True)
    def _weno5_side(v1, v2, v3, v4, v5):
        phi1 = v1 / 3.0 - 7.0 * v2 / 6.0 + 11.0 * v3 / 6.0
        phi2 = -v2 / 6.0 + 5.0 * v3 / 6.0 + v4 / 3.0
        phi3 = v3 / 3.0 + 5.0 * v4 / 6.0 - v5 / 6.0
        s1 = 13.0 / 12.0 * (v1 - 2 * v2 + v3) ** 2 + 0.25 * (v1 - 4 * v2 + 3 * v3) ** 2
        s2 = 13.0 / 12.0 * (v2 - 2 * v3 + v4) ** 2 + 0.25 * (v2 - v4) ** 2
        s3 = 13.0 / 12.0 * (v3 - 2 * v4 + v5) ** 2 + 0.25 * (3 * v3 - 4 * v4 + v5) ** 2
        eps = 1e-6 * max(v1 * v1, v2 * v2, v3 * v3, v4 * v4, v5 * v5) + 1e-99
        a1 = 0.1 / (s1 + eps) ** 2
        a2 = 0.6 / (s2 + eps) ** 2
        a3 = 0.3 / (s3 + eps) ** 2
        return (a1 * phi1 + a2 * phi2 + a3 * phi3) / (a1 + a2 + a3)

    @nb.njit(cache=True, inline="always", fastmath=True)
    def _gather_axis(values, c, i, n, st, periodic, radius, boundary, s):
        """Values at offsets -radius..radius along one axis around flat cell c into s.

        ``i`` is the cell's index along the axis, ``n`` the axis length and
        ``st`` its stride. Interior cells (the common case) take a branch-free
        path; near an edge the axis wraps (periodic) or is extrapolated.
        """
        if i >= radius and i < n - radius:
            for o in range(-radius, radius + 1):
                s[o + radius] = values[c + o * st]
            return
        for o in range(-radius, radius + 1):
            j = i + o
            if periodic:
                if j < 0:
                    j += n
                elif j >= n:
                    j -= n
                s[o + radius] = values[c + (j - i) * st]
            elif j < 0 or j >= n:
                if j < 0:
                    e = 0
                    inner = 1
                    k = -j
                else:
                    e = n - 1
                    inner = n - 2
                    k = j - (n - 1)
                ve = values[c + (e - i) * st]
                vi = values[c + (inner - i) * st]
                if boundary == 0:
                    s[o + radius] = ve + k * (ve - vi)
                else:
                    sg = 1.0 if ve > 0 else (-1.0 if ve < 0 else 0.0)
                    s[o + radius] = ve + k * sg * abs(ve - vi)
            else:
                s[o + radius] = values[c + o * st]

    @nb.njit(cache=True, inline="always", fastmath=True)
    def _stencil_derivatives(s, hd, scheme, r):
        """Left/right derivative from the gathered stencil ``s`` (centre at index r)."""
        if scheme == 0:
            return (s[r] - s[r - 1]) / hd, (s[r + 1] - s[r]) / hd
        elif scheme == 1:
            d2m = (s[r] - 2 * s[r - 1] + s[r - 2]) / (hd * hd)
            d20 = (s[r + 1] - 2 * s[r] + s[r - 1]) / (hd * hd)
            d2p = (s[r + 2] - 2 * s[r + 1] + s[r]) / (hd * hd)
            left = d2m if abs(d2m) <= abs(d20) else d20
            right = d20 if abs(d20) <= abs(d2p) else d2p
            return ((s[r] - s[r - 1]) / hd + 0.5 * hd * left,
                    (s[r + 1] - s[r]) / hd - 0.5 * hd * right)
        elif scheme == 2:
            dm0 = (s[r - 1] - s[r - 2]) / hd
            dm1 = (s[r] - s[r - 1]) / hd
            dm2 = (s[r + 1] - s[r]) / hd
            dp2 = (s[r + 2] - s[r + 1]) / hd
            return _weno3_side(dm0, dm1, dm2), _weno3_side(dp2, dm2, dm1)
        else:
            q0 = (s[1] - s[0]) / hd
            q1 = (s[2] - s[1]) / hd
            q2 = (s[3] - s[2]) / hd
            q3 = (s[4] - s[3]) / hd
            q4 = (s[5] - s[4]) / hd
            q5 = (s[6] - s[5]) / hd
            return _weno5_side(q0, q1, q2, q3, q4), _weno5_side(q5, q4, q3, q2, q1)

    @nb.njit(cache=True, inline="always", fastmath=True)
    def _unravel(c, shape, idx):
        """Multi-index of flat cell c (C order) into idx: one division per axis."""
        rem = c
        for d in range(shape.size - 1, -1, -1):
            q = rem // shape[d]
            idx[d] = rem - q * shape[d]
            rem = q

    def _kernel_py(values, cells, shape, strides, periodic, h, scheme, radius, boundary, pm, pp):
        ndim = shape.size
        m = cells.size
        for blk in nb.prange((m + _BLOCK - 1) // _BLOCK):
            s = np.empty(7)  # scratch per block, not per cell
            idx = np.empty(ndim, dtype=np.int64)
            for t in range(blk * _BLOCK, min(m, (blk + 1) * _BLOCK)):
                c = cells[t]
                _unravel(c, shape, idx)
                for d in range(ndim):
                    _gather_axis(values, c, idx[d], shape[d], strides[d], periodic[d], radius, boundary, s)
                    a, b = _stencil_derivatives(s, h[d], scheme, radius)
                    pm[d, t] = a
                    pp[d, t] = b

    def _hamiltonian_py(values, cells, shape, strides, periodic, h, scheme, radius, boundary,
                        f, g, ulo, uhi, k, dlo, dhi, ham, rate):
        """Fused: derivatives, H(x, p_bar) over the control/disturbance boxes, local LF, CFL rate."""
        ndim = shape.size
        nu = ulo.size
        nd = dlo.size
        m = cells.size
        for blk in nb.prange((m + _BLOCK - 1) // _BLOCK):
            s = np.empty(7)  # scratch per block, not per cell
            idx = np.empty(ndim, dtype=np.int64)
            pbar = np.empty(ndim)
            jump = np.empty(ndim)
            for t in range(blk * _BLOCK, min(m, (blk + 1) * _BLOCK)):
                c = cells[t]
                _unravel(c, shape, idx)
                for d in range(ndim):
                    _gather_axis(values, c, idx[d], shape[d], strides[d], periodic[d], radius, boundary, s)
                    a, b = _stencil_derivatives(s, h[d], scheme, radius)
                    pbar[d] = 0.5 * (a + b)
                    jump[d] = 0.5 * (b - a)
                hv = 0.0
                rt = 0.0
                for d in range(ndim):
                    hv += pbar[d] * f[d, t]
                for j in range(nu):
                    bj = 0.0
                    for d in range(ndim):
                        bj += pbar[d] * g[d, j, t]
                    hv += max(bj * ulo[j], bj * uhi[j])
                for j in range(nd):
                    cj = 0.0
                    for d in range(ndim):
                        cj += pbar[d] * k[d, j, t]
                    hv += min(cj * dlo[j], cj * dhi[j])
                for d in range(ndim):
                    centre = f[d, t]
                    radius_ = 0.0
                    for j in range(nu):
                        centre += g[d, j, t] * 0.5 * (ulo[j] + uhi[j])
                        radius_ += abs(g[d, j, t]) * 0.5 * (uhi[j] - ulo[j])
                    for j in range(nd):
                        centre += k[d, j, t] * 0.5 * (dlo[j] + dhi[j])
                        radius_ += abs(k[d, j, t]) * 0.5 * (dhi[j] - dlo[j])
                    alpha = abs(centre) + radius_
                    hv += alpha * jump[d]
                    rt += alpha / h[d]
                ham[t] = hv
                rate[t] = rt

    def _coordinates_py(cells, shape, strides, lo, h, x):
        for blk in nb.prange((cells.size + _BLOCK - 1) // _BLOCK):
            idx = np.empty(shape.size, dtype=np.int64)
            for t in range(blk * _BLOCK, min(cells.size, (blk + 1) * _BLOCK)):
                _unravel(cells[t], shape, idx)
                for d in range(shape.size):
                    x[d, t] = lo[d] + h[d] * idx[d]


if AVAILABLE:
    # one serial and one threaded build of the same loop: thread start-up costs
    # milliseconds per call, which small active sets cannot amortise
    _kernel_serial = nb.njit(cache=True, fastmath=True)(_kernel_py)
    _kernel_parallel = nb.njit(cache=True, parallel=True, fastmath=True)(_kernel_py)
    _hamiltonian_serial = nb.njit(cache=True, fastmath=True)(_hamiltonian_py)
    _hamiltonian_parallel = nb.njit(cache=True, parallel=True, fastmath=True)(_hamiltonian_py)
    _coordinates_serial = nb.njit(cache=True)(_coordinates_py)

#: below this many cells the serial build is used
PARALLEL_MIN_CELLS = 50_000


def fused_derivatives(values, cells, grid, scheme_name: str, radius: int, boundary: str):
    """``(p_minus, p_plus)`` as ``(ndim, M)`` arrays, computed by the compiled kernel."""
    m = cells.size
    pm = np.empty((grid.ndim, m))
    pp = np.empty((grid.ndim, m))
    kernel = _kernel_parallel if m >= PARALLEL_MIN_CELLS else _kernel_serial
    kernel(values, cells, np.asarray(grid.shape, dtype=np.int64), grid.strides,
            np.asarray(grid.periodic, dtype=np.bool_), grid.spacing, SCHEME_IDS[scheme_name], radius,
            BOUNDARY_IDS[boundary], pm, pp)
    return pm, pp


def _grid_args(grid):
    return (np.asarray(grid.shape, dtype=np.int64), grid.strides, np.asarray(grid.periodic, dtype=np.bool_),
            grid.spacing)


def fused_coordinates(cells, grid) -> np.ndarray:
    """State coordinates ``(ndim, M)`` of flat cells."""
    x = np.empty((grid.ndim, cells.size))
    _coordinates_serial(cells, np.asarray(grid.shape, dtype=np.int64), grid.strides, np.asarray(grid.lo), grid.spacing, x)
    return x


def fused_hamiltonian(values, cells, grid, scheme_name, radius, boundary, f, g, ulo, uhi, k, dlo, dhi):
    """Numerical LLF Hamiltonian and CFL rate at cells, from per-cell ``f (n,M)``, ``g (n,m,M)``, ``k (n,d,M)``."""
    m = cells.size
    ham = np.empty(m)
    rate = np.empty(m)
    shape, strides, periodic, h = _grid_args(grid)
    kernel = _hamiltonian_parallel if m >= PARALLEL_MIN_CELLS else _hamiltonian_serial
    kernel(values, cells, shape, strides, periodic, h, SCHEME_IDS[scheme_name], radius, BOUNDARY_IDS[boundary],
           f, g, ulo, uhi, k, dlo, dhi, ham, rate)
    return ham, rate
