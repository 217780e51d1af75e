"""Comparisons of a computed kernel with a reference kernel, shared by the engine and node tests."""
from __future__ import annotations

import numpy as np
from scipy import ndimage

__all__ = ["beyond_one_cell"]


def beyond_one_cell(kernel: np.ndarray, exact: np.ndarray, periodic) -> int:
    """Kernel points more than one cell (in any axis, wrapping periodic ones) from the exact kernel."""
    grown = exact.copy()
    for d in range(exact.ndim):
        step = np.zeros_like(grown)
        for shift in (-1, 1):
            if periodic[d]:
                step |= np.roll(grown, shift, axis=d)
            else:
                step |= ndimage.shift(grown.astype(np.uint8), [shift if a == d else 0 for a in range(exact.ndim)],
                                      order=0, cval=0).astype(bool)
        grown |= step
    return int(np.count_nonzero(kernel & ~grown))
