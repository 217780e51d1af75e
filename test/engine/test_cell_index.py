"""march_ros.cell_index: the stepped multi-index equals numpy's unravel_index."""
import numpy as np
import pytest

from march_ros.cell_index import next_index, unravel


@pytest.mark.parametrize("shape", [(7,), (5, 3), (4, 6, 2, 5), (3, 1, 4)])
def test_next_index_steps_to_the_multi_index(shape):
    """next_index from the previous cell's multi-index gives np.unravel_index for sorted sets with
    steps shorter and longer than the last axis, for unsorted cells and from no previous cell."""
    rng = np.random.default_rng(len(shape))
    size = int(np.prod(shape))
    shape_a = np.asarray(shape, dtype=np.int64)
    for cells in (np.arange(size), np.unique(rng.integers(0, size, size=size // 2 + 1)), rng.permutation(size)):
        idx = np.full(len(shape), -99, dtype=np.int64)
        prev = -2
        for c in cells:
            next_index(int(c), prev, shape_a, idx)
            prev = int(c)
            assert tuple(idx) == np.unravel_index(int(c), shape)
            unravel(int(c), shape_a, idx)
            assert tuple(idx) == np.unravel_index(int(c), shape)
