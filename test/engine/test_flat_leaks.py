"""zero_level_steepness against a brute-force loop over each cell's axis neighbours."""
from __future__ import annotations

import numpy as np
import pytest

from march_ros.flat_leaks import zero_level_steepness
from march_ros.grid import Grid


def _brute(grid: Grid, v: np.ndarray, cell: int) -> float:
    idx = np.unravel_index(cell, grid.shape)
    top, across = 0.0, False
    for d in range(grid.ndim):
        for step in (-1, 1):
            j = list(idx)
            j[d] += step
            if not 0 <= j[d] < grid.shape[d]:
                if not grid.periodic[d]:
                    continue
                j[d] %= grid.shape[d]
            w = v[tuple(j)]
            top = max(top, abs(v[idx] - w))
            across |= (v[idx] >= 0) != (w >= 0)
    return top if across else -1.0


@pytest.mark.parametrize("shape, periodic", [((7,), (False,)), ((6, 5), (False, True)), ((4, 5, 3), (True, False, True))])
def test_steepness_matches_the_brute_force_loop(shape, periodic):
    rng = np.random.default_rng(7)
    hi = [2 * np.pi if p else 1.0 for p in periodic]
    grid = Grid([0.0] * len(shape), hi, list(shape), list(periodic))
    for _ in range(5):
        v = rng.normal(size=shape)
        v[rng.random(shape) < 0.1] = 0.0  # zero counts as the kernel side
        cells = np.arange(grid.size)
        got = zero_level_steepness(grid, v.reshape(-1), cells)
        want = [_brute(grid, v, c) for c in cells]
        np.testing.assert_array_equal(got, want)


def test_a_cell_away_from_zero_has_no_steepness():
    grid = Grid([0.0], [1.0], [5])
    v = np.array([-2.0, -1.0, 1.0, 3.0, 4.0])
    np.testing.assert_array_equal(zero_level_steepness(grid, v, np.arange(5)), [-1.0, 2.0, 2.0, -1.0, -1.0])
