"""ValueFunction: multilinear interpolation of values and gradient grids against analytic functions."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from march_ros.filter.value_function import ValueFunction, gradient_grids
from march_ros.grid import Grid


def _vf(grid, fun):
    return ValueFunction(SimpleNamespace(grid=grid, values=fun(*grid.mesh())))


def test_multilinear_function_is_reproduced_exactly_with_its_gradient():
    # f = 2v - 3r + 0.5 v r is affine along each axis: interpolation and the
    # finite-difference gradient grids (central inside, one-sided at edges) are exact.
    grid = Grid([-1.0, -2.0], [3.0, 2.0], [41, 31])
    vf = _vf(grid, lambda v, r: 2 * v - 3 * r + 0.5 * v * r)
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-1, 3, 500), rng.uniform(-2, 2, 500)])
    pts[:4] = [[-1, -2], [3, 2], [3, -2], [-1, 2]]  # corners: last cell, one-sided edges
    val, grad = vf.value_and_gradient(pts)
    v, r = pts[:, 0], pts[:, 1]
    np.testing.assert_allclose(val, 2 * v - 3 * r + 0.5 * v * r, atol=1e-12)
    np.testing.assert_allclose(grad[:, 0], 2 + 0.5 * r, atol=1e-12)
    np.testing.assert_allclose(grad[:, 1], -3 + 0.5 * v, atol=1e-12)
    # single-point path agrees with the batch path
    for p, vv, gg in zip(pts[:20], val[:20], grad[:20]):
        s_val, s_grad = vf.value_and_gradient(p)
        assert s_val == pytest.approx(vv, abs=1e-12)
        np.testing.assert_allclose(s_grad, gg, atol=1e-12)
        assert vf.value(p) == pytest.approx(vv, abs=1e-12)
        np.testing.assert_allclose(vf.gradient(p), gg, atol=1e-12)


def test_four_dimensional_multilinear_exact():
    grid = Grid([0, -1, -2, 1], [1, 1, 2, 4], [5, 6, 7, 4])
    c = np.array([0.3, -1.2, 0.7, 2.0])
    fun = lambda a, b, d, e: c[0] * a + c[1] * b * d + c[2] * d * e * a + c[3] * e  # noqa: E731
    vf = _vf(grid, fun)
    rng = np.random.default_rng(1)
    pts = rng.uniform(grid.lo, grid.hi, size=(300, 4))
    val = vf.value(pts)
    np.testing.assert_allclose(val, fun(*pts.T), atol=1e-12)
    np.testing.assert_allclose(val, vf.value_and_gradient(pts)[0], rtol=0, atol=1e-14)  # value-only gather
    g = vf.gradient(pts)
    a, b, d, e = pts.T
    np.testing.assert_allclose(g[:, 0], c[0] + c[2] * d * e, atol=1e-11)
    np.testing.assert_allclose(g[:, 1], c[1] * d, atol=1e-11)
    np.testing.assert_allclose(g[:, 2], c[1] * b + c[2] * e * a, atol=1e-11)
    np.testing.assert_allclose(g[:, 3], c[2] * d * a + c[3], atol=1e-11)


def test_smooth_function_second_order_convergence():
    fun = lambda v, r: np.sin(v) * np.cos(0.7 * r)  # noqa: E731
    rng = np.random.default_rng(2)
    pts = np.column_stack([rng.uniform(-1.5, 1.5, 400), rng.uniform(-1.5, 1.5, 400)])  # interior
    errs_v, errs_g = [], []
    for n in (41, 81, 161):
        grid = Grid([-2.0, -2.0], [2.0, 2.0], [n, n])
        val, grad = _vf(grid, fun).value_and_gradient(pts)
        v, r = pts.T
        errs_v.append(np.max(np.abs(val - fun(v, r))))
        exact_g = np.column_stack([np.cos(v) * np.cos(0.7 * r), -0.7 * np.sin(v) * np.sin(0.7 * r)])
        errs_g.append(np.max(np.abs(grad - exact_g)))
    # halving h divides the error by ~4 (second order): ratios well above 3
    assert errs_v[0] / errs_v[1] > 3.2 and errs_v[1] / errs_v[2] > 3.2, errs_v
    assert errs_g[0] / errs_g[1] > 3.2 and errs_g[1] / errs_g[2] > 3.2, errs_g
    assert errs_v[-1] < 2e-4 and errs_g[-1] < 4e-4


def test_periodic_axis_wraps_values_and_gradients():
    # axis 1 periodic on [-pi, pi): hi is not a node, spacing 2 pi / n
    n = 64
    grid = Grid([0.0, -math.pi], [1.0, math.pi], [5, n], [False, True])
    vf = _vf(grid, lambda a, th: a + np.sin(th))
    h = 2 * math.pi / n
    for th in (-math.pi, -math.pi + 1e-9, math.pi - 0.5 * h, math.pi - 1e-9, 3.0, -3.1):
        for shift in (-2 * math.pi, 0.0, 2 * math.pi, 4 * math.pi):
            val, grad = vf.value_and_gradient([0.5, th + shift])
            assert val == pytest.approx(0.5 + math.sin(th), abs=2e-3), (th, shift)
            assert grad[0] == pytest.approx(1.0, abs=1e-9)
            assert grad[1] == pytest.approx(math.cos(th), abs=3e-3), (th, shift)
    # the seam cell (between the last node and the first) is interpolated, not clamped
    th = math.pi - 0.5 * h
    val = vf.value([0.0, th])
    assert val == pytest.approx(0.5 * (math.sin(math.pi - h) + math.sin(-math.pi)), abs=1e-12)
    # gradient grid at node 0 uses the wrapped neighbour (central difference across the seam)
    g = gradient_grids(grid, grid.mesh()[1] * 0 + np.sin(grid.mesh()[1]))
    assert g[1][0, 0] == pytest.approx((math.sin(-math.pi + h) - math.sin(math.pi - h)) / (2 * h), abs=1e-12)
    assert vf.contains([0.5, 100.0]) and vf.contains([0.5, -100.0])
    assert not vf.contains([1.5, 0.0])


def test_contains_and_clamp_outside_the_box():
    grid = Grid([-20.0, 20.0], [20.0, 80.0], [11, 13])
    vf = _vf(grid, lambda v, r: v + 0 * r)
    assert vf.contains([-20.0, 20.0]) and vf.contains([20.0, 80.0]) and vf.contains([0.0, 50.0])
    assert not vf.contains([20.0 + 1e-9, 50.0])
    assert not vf.contains([0.0, 19.999])
    assert not vf.contains([float("nan"), 50.0])
    assert not vf.contains([0.0, float("inf")])
    assert not vf.contains([0.0])
    assert not vf.contains([0.0, 50.0, 1.0])
    np.testing.assert_allclose(vf.clamp([25.0, 10.0]), [20.0, 20.0])
    # constant extrapolation beyond the box
    assert vf.value([25.0, 50.0]) == pytest.approx(20.0)
    with pytest.raises(ValueError, match="expected 2 state entries"):
        vf.value([1.0, 2.0, 3.0])


def test_rejects_bad_values():
    grid = Grid([0, 0], [1, 1], [3, 3])
    bad = np.zeros((3, 3))
    bad[1, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        ValueFunction(SimpleNamespace(grid=grid, values=bad))
    with pytest.raises(ValueError, match="shape"):
        ValueFunction(SimpleNamespace(grid=grid, values=np.zeros((3, 4))))


def test_refined_cruise_grid_sign_matches_exact_kernel():
    """On the real refined cruise grid, V >= 0 at kernel nodes and the gradient points inward."""
    from march_ros.problem import RefineProblem
    from march_ros.systems import cruise_exact_kernel

    problem = RefineProblem.from_file("config/cruise.yaml")
    vg = problem.value_grid(problem.solve())
    vf = ValueFunction(vg)
    v, r = vg.grid.mesh()
    exact = cruise_exact_kernel(problem.dynamics, v, r)
    nodes = np.column_stack([v.ravel(), r.ravel()])
    val = vf.value(nodes)
    np.testing.assert_allclose(val, vg.values.ravel(), atol=1e-12)   # interpolation hits the nodes
    assert np.array_equal(val >= 0, exact.ravel())
    # closing in fast near r = 40: V decreases with v (dV/dv < 0) and increases with r
    g = vf.gradient([5.0, 46.0])
    assert g[0] < 0 and g[1] > 0
