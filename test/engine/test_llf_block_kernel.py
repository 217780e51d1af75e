"""The LF block kernel (``_llf_blocks_py``, WENO5 or the first-order scheme with local LF) gives the
serial generic kernel's (``_hamiltonian_py``) Hamiltonians and rates bit for bit, in both its builds,
with the LF coefficients and CFL rates computed in the kernel, or read from a table
(``fill_llf_rates``) on grids of more than ``LLF_ACROSS_MAX_DIM`` axes, at edge and interior cells,
periodic axes, both boundary extrapolations, sorted and unsorted cells. Read from a table on at most
that many axes, its Hamiltonian loop runs across cells (``_llf_block_across``): the same sums in its
own order, equal to rounding on any dynamics, the same bits in both builds, and the generic
kernel's bits on the shipped systems' tables. (The generic kernel's threaded build is not the
reference: under fastmath its rounding can differ from the serial build's.)"""
import numpy as np
import pytest

import march_ros.fused_derivatives as fused
from march_ros.grid import Grid

pytestmark = pytest.mark.skipif(not fused.AVAILABLE, reason="numba not installed")

SCHEMES = ["weno5", "first"]


def _generic(values, cells, grid, scheme, boundary, f, g, k, ulo, uhi, dlo, dhi, dyn):
    shape, strides, periodic, h, _ = fused.grid_arrays(grid)
    ham, rate = np.empty(cells.size), np.empty(cells.size)
    fused._hamiltonian_serial(values, cells, shape, strides, periodic, h, fused.SCHEME_IDS[scheme],
                              fused.LLF_BLOCK_SCHEMES[scheme], fused.BOUNDARY_IDS[boundary], f, g, ulo, uhi, k,
                              dlo, dhi, ham, rate, fused.DISSIPATION_IDS["llf"], dyn)
    return ham, rate


def _blocks(values, cells, grid, scheme, boundary, f, g, k, ulo, uhi, dlo, dhi, dyn, threaded, rates=None):
    shape, strides, periodic, h, _ = fused.grid_arrays(grid)
    ham, rate = np.empty(cells.size), np.empty(cells.size)
    alpha_t, rate_t = rates if rates is not None else (np.empty((grid.ndim, 0)), np.empty(0))
    kern = fused._llf_blocks_parallel if threaded else fused._llf_blocks_serial
    kern(values, cells, shape, strides, periodic, h, fused.BOUNDARY_IDS[boundary], fused.LLF_BLOCK_SCHEMES[scheme],
         f, g, ulo, uhi, k, dlo, dhi, ham, rate, dyn, alpha_t, rate_t, rates is not None, False)
    return ham, rate


def _table_rates(cells, grid, f, g, k, ulo, uhi, dlo, dhi):
    """Table columns of ``cells`` written by fill_llf_rates; the others hold NaN, which must not be read."""
    alpha_t = np.full((grid.ndim, grid.size), np.nan)
    rate_t = np.full(grid.size, np.nan)
    fused.fill_llf_rates(cells, f, g, k, ulo, uhi, dlo, dhi, grid.spacing, alpha_t, rate_t)
    return alpha_t, rate_t


@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("threaded", [False, True])
@pytest.mark.parametrize("boundary", ["linear", "away_from_zero"])
def test_llf_block_kernel_equals_generic_bitwise(scheme, threaded, boundary):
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
        h0, r0 = _generic(values, cells, grid, scheme, boundary, f, g, k, ulo, uhi, dlo, dhi, cells)
        assert np.isfinite(h0).all()
        h1, r1 = _blocks(values, cells, grid, scheme, boundary, f, g, k, ulo, uhi, dlo, dhi, cells, threaded)
        assert np.array_equal(h0, h1)
        assert np.array_equal(r0, r1)
        rates = _table_rates(cells, grid, f, g, k, ulo, uhi, dlo, dhi)
        h2, r2 = _blocks(values, cells, grid, scheme, boundary, f, g, k, ulo, uhi, dlo, dhi, cells, threaded, rates)
        # with the table's coefficients a 4-D grid runs the loop across cells (its own order of the
        # same sums: equal to rounding) and gives the same bits in both builds
        assert np.allclose(h2, h0, rtol=1e-14, atol=1e-14 * np.abs(h0).max())
        assert np.array_equal(r0, r2)
        h3, r3 = _blocks(values, cells, grid, scheme, boundary, f, g, k, ulo, uhi, dlo, dhi, cells, not threaded,
                         rates)
        assert np.array_equal(h2, h3) and np.array_equal(r2, r3)


@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("threaded", [False, True])
def test_llf_block_kernel_per_cell_dynamics_no_disturbance_short_axis(scheme, threaded):
    """The other call shapes: per-cell dynamics arrays (column t for cells[t], as with compiled
    dynamics), no disturbance, and an axis shorter than the stencil (both edges inside one stencil,
    periodic and not)."""
    for periodic in ([False, True, False], [False, False, False]):
        grid = Grid([0, -1, -2], [1, 1, 2], [13, 5, 9] if scheme == "weno5" else [13, 2, 9], periodic=periodic)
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
        h0, r0 = _generic(values, cells, grid, scheme, "linear", f, g, k, ulo, uhi, dlo, dhi, dyn)
        h1, r1 = _blocks(values, cells, grid, scheme, "linear", f, g, k, ulo, uhi, dlo, dhi, dyn, threaded)
        assert np.isfinite(h0).all()
        assert np.array_equal(h0, h1) and np.array_equal(r0, r1)



def _shipped_table(config, shape):
    from march_ros.hamiltonian import HamiltonianEvaluator
    from march_ros.problem import RefineProblem

    p = RefineProblem.from_file(config).with_overrides(grid_shape=shape)
    e = HamiltonianEvaluator(p.grid, p.dynamics, "weno5", dissipation="llf")
    return p, e


@pytest.mark.parametrize("config, shape", [("config/cruise.yaml", [75, 75]), ("config/unicycle.yaml", [21, 21, 16]),
                                           ("config/quadcopter.yaml", [15, 13, 21, 13])])
@pytest.mark.parametrize("scheme", SCHEMES)
def test_llf_block_kernel_across_cells_gives_the_generic_bits_on_shipped_systems(config, shape, scheme):
    """On the shipped systems' dynamics tables (with their LF coefficients) the loop across cells gives
    the generic kernel's Hamiltonians bit for bit, so the march's values and counts in docs/ do not
    depend on which of the two ran; checked on the whole grid and on a band, with rough values."""
    import os

    from march_ros.dynamics_table import kernel_bounds

    p, e = _shipped_table(os.path.join(os.path.dirname(__file__), "..", "..", config), shape)
    assert p.grid.ndim <= fused.LLF_ACROSS_MAX_DIM
    grid = p.grid
    v = p.initial_values().reshape(-1) + 0.05 * np.sin(0.37 * np.arange(grid.size))
    every = np.arange(grid.size, dtype=np.int64)
    e.evaluate(v, every)  # fills the table with its rates
    t = e.table
    ulo, uhi, dlo, dhi = kernel_bounds(p.dynamics)
    assert t.llf_rates(ulo, uhi, dlo, dhi) is not None
    for cells in (every, np.flatnonzero(np.abs(v) < 0.5 * np.abs(v).max()).astype(np.int64)):
        h0, r0 = _generic(v, cells, grid, scheme, "linear", t.f, t.g, t.k, ulo, uhi, dlo, dhi, cells)
        for threaded in (False, True):
            h1, r1 = _blocks(v, cells, grid, scheme, "linear", t.f, t.g, t.k, ulo, uhi, dlo, dhi, cells, threaded,
                             (t.alpha, t.rate))
            assert np.array_equal(h0, h1) and np.array_equal(r0, r1)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_llf_block_kernel_with_table_rates_on_more_axes_is_the_generic_kernel_bitwise(scheme):
    """Past ``LLF_ACROSS_MAX_DIM`` axes the table's coefficients are read cell by cell, in the generic
    kernel's code: its bits on dense random dynamics with controls and disturbances."""
    grid = Grid([-1.0] * 6, [1.0] * 6, [6, 5, 5, 4, 4, 7], periodic=[False, False, True, False, False, False])
    assert grid.ndim > fused.LLF_ACROSS_MAX_DIM
    rng = np.random.default_rng(11)
    n = grid.size
    x = grid.coordinates(np.arange(n))
    values = 0.7 * x[0] + 0.3 * rng.normal(size=n)
    f = rng.normal(size=(6, n))
    g = rng.normal(size=(6, 2, n))
    k = rng.normal(size=(6, 1, n))
    ulo, uhi = np.array([-1.0, 0.0]), np.array([1.0, 2.5])
    dlo, dhi = np.array([-0.1]), np.array([0.2])
    cells = np.arange(n, dtype=np.int64)
    h0, r0 = _generic(values, cells, grid, scheme, "linear", f, g, k, ulo, uhi, dlo, dhi, cells)
    rates = _table_rates(cells, grid, f, g, k, ulo, uhi, dlo, dhi)
    for threaded in (False, True):
        h1, r1 = _blocks(values, cells, grid, scheme, "linear", f, g, k, ulo, uhi, dlo, dhi, cells, threaded, rates)
        assert np.array_equal(h0, h1) and np.array_equal(r0, r1)
