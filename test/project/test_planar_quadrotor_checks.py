"""bench/planar_quadrotor_checks.py: the kernel shells it samples witnesses from, against a brute-force cross."""
import importlib.util
import itertools
import os

import numpy as np

_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "bench", "planar_quadrotor_checks.py")
_spec = importlib.util.spec_from_file_location("planar_quadrotor_checks", _PATH)
pqc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(pqc)


def _inner_brute(kernel, periodic):
    """A node is inner when it and every axis neighbour are in the kernel; past a bounded edge the node
    itself stands in for the missing neighbour, a periodic axis wraps."""
    inner = np.zeros_like(kernel)
    for idx in itertools.product(*[range(n) for n in kernel.shape]):
        ok = kernel[idx]
        for d, n in enumerate(kernel.shape):
            for s in (-1, 1):
                j = list(idx)
                j[d] = (j[d] + s) % n if periodic[d] else min(max(j[d] + s, 0), n - 1)
                ok = ok and kernel[tuple(j)]
        inner[idx] = ok
    return inner


def test_shells_match_the_brute_force_cross_with_bounded_and_periodic_axes():
    rng = np.random.default_rng(0)
    for periodic in ((False, False, True), (True, False, False), (False, False, False)):
        kernel = rng.random((5, 6, 7)) < 0.7
        boundary, inner = pqc._shells(kernel, periodic)
        expected = _inner_brute(kernel, periodic)
        np.testing.assert_array_equal(inner, expected)
        np.testing.assert_array_equal(boundary, kernel & ~expected)
        assert inner.any() and boundary.any()
