"""The threaded numba builds compute the same as the serial ones, and really are separate builds.

numba's on-disk cache is keyed by the function's qualified name; two builds of one
Python function (serial and ``parallel=True``) used to load each other's code.
"""
import numpy as np
import pytest

import march_ros.fused_derivatives as fused
from march_ros.grid import Grid

pytestmark = pytest.mark.skipif(not fused.AVAILABLE, reason="numba not installed")


def test_threaded_and_serial_builds_are_distinct_functions():
    assert fused._kernel_parallel.py_func.__qualname__ != fused._kernel_serial.py_func.__qualname__
    assert fused._hamiltonian_parallel.py_func.__qualname__ != fused._hamiltonian_serial.py_func.__qualname__


def test_threaded_derivatives_equal_serial():
    grid = Grid([0, -1, -np.pi, -2], [1, 1, np.pi, 2], [31, 13, 21, 13], periodic=[False, False, True, False])
    rng = np.random.default_rng(0)
    values = rng.normal(size=grid.size)
    cells = np.sort(rng.choice(grid.size, size=60_000, replace=False)).astype(np.int64)
    args = (values, cells, np.asarray(grid.shape, dtype=np.int64), grid.strides,
            np.asarray(grid.periodic, dtype=np.bool_), grid.spacing, fused.SCHEME_IDS["weno5"], 3, 0)
    out = [(np.empty((4, cells.size)), np.empty((4, cells.size))) for _ in range(2)]
    fused._kernel_serial(*args, *out[0])
    fused._kernel_parallel(*args, *out[1])
    # fastmath lets the two builds round differently (measured: < 1e-13 absolute)
    np.testing.assert_allclose(out[0][0], out[1][0], rtol=1e-10, atol=1e-11)
    np.testing.assert_allclose(out[0][1], out[1][1], rtol=1e-10, atol=1e-11)


@pytest.mark.parametrize("radius", [1, 3])
def test_threaded_stale_test_and_fold_equal_serial(radius):
    """The march's stale test and epoch fold: the threaded builds give the same cells and flag bytes as
    the serial ones, with crosses that overlap each other, edges and the periodic wrap."""
    import march_ros.dilation as dil

    grid = Grid([0, -1, -np.pi, -2], [1, 1, np.pi, 2], [17, 9, 21, 7], periodic=[False, False, True, False])
    rng = np.random.default_rng(1)
    args = (np.asarray(grid.shape, dtype=np.int64), grid.strides, np.asarray(grid.periodic, dtype=np.bool_))
    for size in (200, 8_000):  # sparse and dense enough that most crosses overlap
        cells = np.sort(rng.choice(grid.size, size=size, replace=False)).astype(np.int64)
        start = rng.integers(0, 256, size=grid.size).astype(np.uint8) & np.uint8(dil.EVALUATED | dil.STALE)
        last_eval = rng.integers(0, 6, size=grid.size).astype(np.uint8)
        last_low = (rng.integers(0, 6, size=grid.size) * (rng.random(grid.size) < 0.05)).astype(np.uint8)
        masks = [np.empty(cells.size, dtype=np.bool_) for _ in range(2)]
        dil._stale_mask(cells, *args, radius, start, dil.EVALUATED, dil.STALE, last_eval, last_low, masks[0])
        dil._stale_mask_threaded(cells, *args, radius, start, dil.EVALUATED, dil.STALE, last_eval, last_low, masks[1])
        np.testing.assert_array_equal(masks[0], masks[1])
        assert 0 < np.count_nonzero(masks[0]) < cells.size
        serial, threaded = start.copy(), start.copy()
        dil._fold_epoch(cells, *args, radius, serial, dil.STALE, last_eval, last_low)
        dil._fold_epoch_threaded(cells, *args, radius, threaded, dil.STALE, last_eval, last_low)
        np.testing.assert_array_equal(serial, threaded)
        assert np.count_nonzero(serial & dil.STALE) > np.count_nonzero(start & dil.STALE)
