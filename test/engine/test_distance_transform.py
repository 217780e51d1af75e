"""The separable distance transform against a brute-force minimum over all features, and against scipy."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import ndimage

from march_ros import distance_transform
from march_ros.distance_transform import squared_distance_to


def _brute_force(features, spacing):
    """min over every feature q of ((p_0-q_0) h_0)^2 + ((p_1-q_1) h_1)^2 + ..., added in axis order."""
    shape = features.shape
    out = np.full(shape, np.inf)
    for p in itertools.product(*(range(n) for n in shape)):
        for q in np.argwhere(features):
            s = 0.0
            for d in range(len(shape)):
                a = (p[d] - q[d]) * spacing[d]
                s = s + a * a
            out[p] = min(out[p], s)
    return out


CASES = [((9,), (0.3,)), ((7, 6), (0.5, 1.7)), ((5, 6, 4), (1.0, 0.1, 2.3)), ((4, 5, 3, 4), (0.2, 0.7, 1.1, 3.0))]


@pytest.mark.parametrize("shape,spacing", CASES)
def test_equals_the_brute_force_minimum_bit_for_bit(shape, spacing):
    rng = np.random.default_rng(len(shape))
    for density in (0.03, 0.2, 0.7):
        features = rng.random(shape) < density
        features.flat[rng.integers(features.size)] = True
        assert np.array_equal(squared_distance_to(features, spacing), _brute_force(features, spacing))


def test_no_feature_is_infinite_and_all_features_are_zero():
    assert np.all(np.isinf(squared_distance_to(np.zeros((4, 5), bool), (1.0, 2.0))))
    assert np.all(squared_distance_to(np.ones((4, 5), bool), (1.0, 2.0)) == 0.0)


def test_a_single_feature_gives_the_anisotropic_distance():
    f = np.zeros((11, 7, 5), bool)
    f[3, 2, 4] = True
    h = (0.25, 1.5, 0.1)
    i, j, k = np.indices(f.shape)
    expected = ((i - 3) * h[0]) ** 2 + ((j - 2) * h[1]) ** 2 + ((k - 4) * h[2]) ** 2
    np.testing.assert_allclose(squared_distance_to(f, h), expected, rtol=1e-15, atol=0)


def test_matches_scipy_on_random_masks():
    rng = np.random.default_rng(7)
    for shape, spacing in CASES + [((31, 25, 41), (0.13, 0.4, 0.07)), ((12, 9, 14, 8), (0.5, 0.25, 0.3, 1.0))]:
        for density in (0.01, 0.3, 0.9):
            features = rng.random(shape) < density
            features.flat[0] = True
            ours = np.sqrt(squared_distance_to(features, spacing))
            ref = ndimage.distance_transform_edt(~features, sampling=spacing)
            np.testing.assert_allclose(ours, ref, rtol=1e-15, atol=0)


def test_threaded_and_serial_passes_agree(monkeypatch):
    rng = np.random.default_rng(3)
    features = rng.random((23, 19, 17, 13)) < 0.05  # 96,577 cells: the threaded passes by default
    spacing = (0.3, 0.11, 0.7, 0.05)
    threaded = squared_distance_to(features, spacing)
    monkeypatch.setattr(distance_transform, "PARALLEL_MIN_CELLS", 10 ** 9)
    assert np.array_equal(threaded, squared_distance_to(features, spacing))


@pytest.mark.parametrize("spacing", [(0.0, 1.0), (np.nan, 1.0), (-1.0, 1.0)])
def test_bad_spacing_names_the_argument(spacing):
    with pytest.raises(ValueError, match="spacing"):
        squared_distance_to(np.ones((3, 3), bool), spacing)
