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
