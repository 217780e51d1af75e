"""The WENO5 + local LF kernel (``_hamiltonian_weno5_llf_py``) gives the serial generic kernel's
(``_hamiltonian_py``) Hamiltonians and rates bit for bit, in both its builds, with the LF
coefficients and CFL rates computed in the kernel or read from a table (``fill_llf_rates``), at edge and interior
cells, periodic axes, both boundary extrapolations, sorted and unsorted cells. (The generic kernel's
threaded build is not the reference: under fastmath its rounding can differ from the serial build's.)"""
import numpy as np
import pytest

import march_ros.fused_derivatives as fused
from march_ros.grid import Grid

pytestmark = pytest.mark.skipif(not fused.AVAILABLE, reason="numba not installed")


def _both(values, cells, grid, boundary, f, g, k, ulo, uhi, dlo, dhi, threaded):
    shape, strides, periodic, h, _ = fused.grid_arrays(grid)
    out = []
    for special in (False, True):
        ham = np.empty(cells.size)
        rate = np.empty(cells.size)
        b = fused.BOUNDARY_IDS[boundary]
        if special:
            kern = fused._weno5_llf_parallel if threaded else fused._weno5_llf_serial
            kern(values, cells, shape, strides, periodic, h, b, f, g, ulo, uhi, k, dlo, dhi, ham, rate, cells,
                 np.empty((4, 0)), np.empty(0), False)
        else:
            kern = fused._hamiltonian_serial
            kern(values, cells, shape, strides, periodic, h, 3, 3, b, f, g, ulo, uhi, k, dlo, dhi, ham, rate, 1,
                 cells)
        out.append((ham, rate))
    return out


@pytest.mark.parametrize("threaded", [False, True])
@pytest.mark.parametrize("boundary", ["linear", "away_from_zero"])
def test_weno5_llf_kernel_equals_generic_bitwise(threaded, boundary):
    grid = Grid([0, -1, -np.pi, -2], [1, 1, np.pi, 2], [17, 11, 21, 9], periodic=[False, False, True, False])
    rng = np.random.default_rng(0)
    x = grid.coordinates(np.arange(grid.size))
    values = np.minimum(x[0] - 0.2, 0.8 - x[0]) + 0.3 * rng.normal(size=grid.size)
    n = grid.size
    f = rng.normal(size=(4, n))
    g = rng.normal(size=(4, 2, n)) * (rng.random((4, 2, n)) < 0.6)
    k = rng.normal(size=(4, 1, n))
    ulo, uhi = np.array([-1.0, 0.0]), np.array([1.0, 2.5])
    dlo, dhi = np.array([-0.1]), np.array([0.2])
    for cells in (np.arange(n, dtype=np.int64), rng.permutation(n)[: n // 2].astype(np.int64),
                  np.sort(rng.choice(n, n // 3, replace=False)).astype(np.int64)):
        (h0, r0), (h1, r1) = _both(values, cells, grid, boundary, f, g, k, ulo, uhi, dlo, dhi, threaded)
        assert np.array_equal(h0, h1)
        assert np.array_equal(r0, r1)
        h2, r2 = _with_table_rates(values, cells, grid, boundary, f, g, k, ulo, uhi, dlo, dhi, threaded)
        assert np.array_equal(h0, h2)
        assert np.array_equal(r0, r2)


def _with_table_rates(values, cells, grid, boundary, f, g, k, ulo, uhi, dlo, dhi, threaded):
    """The kernel reading each cell's LF coefficients and CFL rate from table columns written by
    fill_llf_rates (only the columns of ``cells``: the others hold NaN, which must not be read)."""
    shape, strides, periodic, h, _ = fused.grid_arrays(grid)
    alpha_t = np.full((grid.ndim, grid.size), np.nan)
    rate_t = np.full(grid.size, np.nan)
    fused.fill_llf_rates(cells, f, g, k, ulo, uhi, dlo, dhi, h, alpha_t, rate_t)
    ham, rate = np.empty(cells.size), np.empty(cells.size)
    kern = fused._weno5_llf_parallel if threaded else fused._weno5_llf_serial
    kern(values, cells, shape, strides, periodic, h, fused.BOUNDARY_IDS[boundary], f, g, ulo, uhi, k, dlo, dhi,
         ham, rate, cells, alpha_t, rate_t, True)
    return ham, rate


@pytest.mark.parametrize("threaded", [False, True])
def test_weno5_llf_kernel_per_cell_dynamics_no_disturbance_short_axis(threaded):
    """The other call shapes: per-cell dynamics arrays (column t for cells[t], as with compiled
    dynamics), no disturbance, and an axis shorter than the 7-point stencil (both edges inside one
    stencil, periodic and not)."""
    for periodic in ([False, True, False], [False, False, False]):
        grid = Grid([0, -1, -2], [1, 1, 2], [13, 5, 9], periodic=periodic)
        shape, strides, per, h, _ = fused.grid_arrays(grid)
        rng = np.random.default_rng(3)
        n = grid.size
        values = rng.normal(size=n)
        cells = rng.permutation(n)[: 2 * n // 3].astype(np.int64)
        m = cells.size
        f = rng.normal(size=(3, m))
        g = rng.normal(size=(3, 1, m))
        k = np.zeros((3, 0, m))
        ulo, uhi = np.array([-0.5]), np.array([2.0])
        dlo = dhi = np.zeros(0)
        dyn = np.arange(m, dtype=np.int64)
        out = []
        for special in (False, True):
            ham, rate = np.empty(m), np.empty(m)
            if special:
                kern = fused._weno5_llf_parallel if threaded else fused._weno5_llf_serial
                kern(values, cells, shape, strides, per, h, 0, f, g, ulo, uhi, k, dlo, dhi, ham, rate, dyn,
                     np.empty((3, 0)), np.empty(0), False)
            else:
                fused._hamiltonian_serial(values, cells, shape, strides, per, h, 3, 3, 0, f, g, ulo, uhi, k, dlo,
                                          dhi, ham, rate, 1, dyn)
            out.append((ham, rate))
        assert np.isfinite(out[0][0]).all()
        assert np.array_equal(out[0][0], out[1][0]) and np.array_equal(out[0][1], out[1][1])
