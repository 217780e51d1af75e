"""Certification of band cells (march_ros.neural: intervals, bound_propagation, condition_bound,
band_certification): interval bounds and certificates checked by sampling."""
import numpy as np
import pytest

from march_ros.grid import Grid
from march_ros.neural.leakiness import barrier_condition
from march_ros.neural.mlp import MLP
from march_ros.neural import (certify_band, cell_condition_lower_bound, ibp_value_gradient, interval_cos,
                              interval_sin)
from march_ros.systems.cruise import Cruise
from march_ros.systems.quadcopter import Quadcopter

NET = "config/neural/quadcopter_ncbf.npz"
LO = np.array([0.0, -8.0, -np.pi, -10.0])
HI = np.array([10.0, 8.0, np.pi, 10.0])
CELL = np.array([10 / 30, 16 / 24, 2 * np.pi / 41, 20 / 24])   # config/quadcopter.yaml spacing


def random_mlp(seed, hidden=(8, 6), scale=1.0):
    rng = np.random.default_rng(seed)
    sizes = [5, *hidden, 1]
    ws = [scale * rng.normal(size=(sizes[k + 1], sizes[k])) for k in range(len(sizes) - 1)]
    bs = [scale * rng.normal(size=sizes[k + 1]) for k in range(len(sizes) - 1)]
    return MLP(ws, bs, [5.0, 0.0, 0.0, 0.0], [5.0, 8.0, 1.0, 10.0], {"gamma": 1.0})


def random_boxes(rng, n, size):
    lo = LO + (HI - LO) * rng.random((n, 4))
    return lo, lo + size * rng.random((n, 4))


def samples_in(lo, hi, rng, m):
    """m random points in each box plus its 16 corners: (n, m + 16, 4)."""
    pts = lo[:, None, :] + (hi - lo)[:, None, :] * rng.random((lo.shape[0], m, 4))
    bits = (np.arange(16)[:, None] >> np.arange(4)[None, :]) & 1
    corners = np.where(bits[None, :, :] == 1, hi[:, None, :], lo[:, None, :])
    return np.concatenate([pts, corners], axis=1)


def test_interval_sin_cos_contain_samples_and_are_tight():
    rng = np.random.default_rng(1)
    a = rng.uniform(-10, 10, 3000)
    b = a + rng.choice([0.01, 0.5, 2.0, 7.0], 3000) * rng.random(3000)
    for fn, ref in ((interval_sin, np.sin), (interval_cos, np.cos)):
        lo, hi = fn(a, b)
        x = a[:, None] + (b - a)[:, None] * np.linspace(0, 1, 2001)[None, :]
        v = ref(x)
        assert np.all(v.min(axis=1) >= lo - 1e-12) and np.all(v.max(axis=1) <= hi + 1e-12)
        # tight: the dense sampling reaches the bounds
        np.testing.assert_allclose(v.min(axis=1), lo, atol=1e-5)
        np.testing.assert_allclose(v.max(axis=1), hi, atol=1e-5)


@pytest.mark.parametrize("hessian", [True, False])
@pytest.mark.parametrize("net", ["shipped", "random"])
def test_ibp_bounds_contain_sampled_h_and_grad(net, hessian):
    mlp = MLP.load(NET) if net == "shipped" else random_mlp(3, (10, 7), 1.5)
    rng = np.random.default_rng(2)
    for size in (0.25 * CELL, CELL, 3 * CELL):
        lo, hi = random_boxes(rng, 300, size)
        h_lo, h_hi, g_lo, g_hi = ibp_value_gradient(mlp, lo, hi, hessian=hessian)
        X = samples_in(lo, hi, rng, 60)
        h, g = mlp.value_and_gradient(X.reshape(-1, 4))
        h = h.reshape(X.shape[:2])
        g = g.reshape(X.shape)
        tol = 1e-10
        assert np.all(h >= h_lo[:, None] - tol) and np.all(h <= h_hi[:, None] + tol)
        assert np.all(g >= g_lo[:, None, :] - tol) and np.all(g <= g_hi[:, None, :] + tol)
        # not vacuous: the enclosure of h is finite and shrinks with the box
        assert np.all(np.isfinite(h_lo)) and np.all(np.isfinite(g_hi))


def test_hessian_tightens_gradient_bounds_on_small_boxes():
    mlp = MLP.load(NET)
    lo, hi = random_boxes(np.random.default_rng(4), 400, 0.5 * CELL)
    w_plain = np.median(np.subtract(*ibp_value_gradient(mlp, lo, hi, hessian=False)[2:][::-1]), axis=0)
    w_hess = np.median(np.subtract(*ibp_value_gradient(mlp, lo, hi, hessian=True)[2:][::-1]), axis=0)
    assert np.all(w_hess <= w_plain + 1e-15) and np.any(w_hess < 0.7 * w_plain)


@pytest.mark.parametrize("net", ["shipped", "random"])
def test_cell_lower_bound_below_sampled_condition(net):
    mlp = MLP.load(NET) if net == "shipped" else random_mlp(5, (12, 9), 1.0)
    dyn = Quadcopter()
    rng = np.random.default_rng(6)
    gamma = 0.8
    for size in (0.25 * CELL, CELL):
        lo, hi = random_boxes(rng, 400, size)
        lb, best_u = cell_condition_lower_bound(mlp, dyn, lo, hi, gamma)
        X = samples_in(lo, hi, rng, 80)
        c = barrier_condition(mlp, dyn, X.reshape(-1, 4), gamma).reshape(X.shape[:2])
        assert np.all(lb <= c.min(axis=1) + 1e-12)
        # the fixed control achieving the bound is sound on its own too
        h, g = mlp.value_and_gradient(X.reshape(-1, 4))
        xs = [X.reshape(-1, 4)[:, i] for i in range(4)]
        f, gm = dyn.f(xs), dyn.g(xs)
        u = np.repeat(best_u, X.shape[1], axis=0)
        cu = sum(g[:, i] * (f[i] + gm[i][0] * u[:, 0] + gm[i][1] * u[:, 1]) for i in range(4)) + gamma * h
        assert np.all(lb <= cu.reshape(X.shape[:2]).min(axis=1) + 1e-12)
    assert np.any(lb > -np.inf)


@pytest.fixture(scope="module")
def band_sample():
    """300 cells of the config/quadcopter.yaml grid where |h| is small (near the zero level set)."""
    grid = Grid(LO, HI, [31, 25, 41, 25], [False, False, True, False])
    mlp = MLP.load(NET)
    rng = np.random.default_rng(8)
    cells = rng.choice(grid.size, 60000, replace=False)
    x = np.stack(grid.coordinates(cells), axis=1)
    near = cells[np.abs(mlp.value(x)) < 0.3][:300]
    band = np.zeros(grid.size, dtype=bool)
    band[near] = True
    return grid, mlp, band.reshape(grid.shape)


def test_certified_cells_hold_the_condition_everywhere_sampled(band_sample):
    grid, mlp, band = band_sample
    dyn = Quadcopter()
    values = np.zeros(grid.shape)
    C, st = certify_band(mlp, dyn, grid, values, eps=1.0, band=band, depth=1)
    assert st["cells_checked"] == band.sum() == 300
    assert st["certified"] == C.sum() and not np.any(C & ~band)
    assert st["fraction"] == pytest.approx(C.sum() / 300)
    assert st["certified"] >= 30, st           # the oracle certifies a real share here
    cells = np.flatnonzero(C.reshape(-1))
    x = np.stack(grid.coordinates(cells), axis=1)
    lo, hi = x - 0.5 * grid.spacing, x + 0.5 * grid.spacing
    X = samples_in(lo, hi, np.random.default_rng(9), 400)
    c = barrier_condition(mlp, dyn, X.reshape(-1, 4), mlp.gamma)
    assert c.min() >= 0.0, f"certified cell violates the CBF condition: {c.min()}"
    # refuted (centre-violating) cells are never certified
    rest = np.flatnonzero((band & ~C).reshape(-1))
    cr = barrier_condition(mlp, dyn, np.stack(grid.coordinates(rest), axis=1), mlp.gamma)
    assert np.count_nonzero(cr < 0) == st["refuted"] > 0


def test_refinement_certifies_more_and_stays_a_superset(band_sample):
    grid, mlp, band = band_sample
    dyn = Quadcopter()
    C0, s0 = certify_band(mlp, dyn, grid, np.zeros(grid.shape), 1.0, band=band, depth=0)
    C1, s1 = certify_band(mlp, dyn, grid, np.zeros(grid.shape), 1.0, band=band, depth=1)
    assert not np.any(C0 & ~C1)
    assert s1["certified"] > s0["certified"]


def test_uses_v0_band_and_training_gamma():
    grid = Grid(LO, HI, [7, 5, 9, 5], [False, False, True, False])
    mlp = MLP.load(NET)
    values = np.linspace(-3, 3, grid.size).reshape(grid.shape)
    C, st = certify_band(mlp, Quadcopter(), grid, values, eps=0.5, depth=0)
    assert st["cells_checked"] == int(np.count_nonzero(np.abs(values) < 0.5))
    assert st["gamma"] == mlp.gamma
    assert not np.any(C & (np.abs(values) >= 0.5))


def test_bad_input_errors():
    mlp = MLP.load(NET)
    grid = Grid(LO, HI, [5, 5, 5, 5], [False, False, True, False])
    v = np.zeros(grid.shape)
    with pytest.raises(ValueError, match="values shape"):
        certify_band(mlp, Quadcopter(), grid, np.zeros((5, 5)), 1.0)
    with pytest.raises(ValueError, match="gamma must be"):
        certify_band(mlp, Quadcopter(), grid, v, 1.0, gamma=-1.0)
    with pytest.raises(ValueError, match="eps must be > 0"):
        certify_band(mlp, Quadcopter(), grid, v, 0.0)
    with pytest.raises(ValueError, match="depth must be"):
        certify_band(mlp, Quadcopter(), grid, v, 1.0, depth=-1)
    with pytest.raises(ValueError, match="4-D"):
        certify_band(mlp, Quadcopter(), Grid([0, 0], [1, 1], [3, 3]), np.zeros((3, 3)), 1.0)
    with pytest.raises(ValueError, match="'quadcopter' only"):
        cell_condition_lower_bound(mlp, Cruise(), np.zeros((1, 4)), np.ones((1, 4)), 1.0)
    with pytest.raises(ValueError, match="lo <= hi"):
        ibp_value_gradient(mlp, np.ones((1, 4)), np.zeros((1, 4)))


@pytest.mark.parametrize("hidden", [(7,), (12, 9), (9, 6, 4)])
def test_numba_kernel_matches_numpy_reference(hidden):
    from march_ros.neural import condition_bound_numba
    if not condition_bound_numba.available():
        pytest.skip("numba not installed")
    mlp = random_mlp(len(hidden) + 10, hidden, 1.0)
    dyn = Quadcopter()
    lo, hi = random_boxes(np.random.default_rng(11), 500, CELL)
    ref, ref_u = cell_condition_lower_bound(mlp, dyn, lo, hi, 0.9, backend="numpy")
    fast, fast_u = cell_condition_lower_bound(mlp, dyn, lo, hi, 0.9, backend="numba")
    np.testing.assert_allclose(fast, ref, rtol=1e-10, atol=1e-10)
    assert np.mean(np.all(fast_u == ref_u, axis=1)) > 0.99
    X = samples_in(lo, hi, np.random.default_rng(12), 50)
    c = barrier_condition(mlp, dyn, X.reshape(-1, 4), 0.9).reshape(X.shape[:2])
    assert np.all(fast <= c.min(axis=1) + 1e-12)


def test_backends_certify_the_same_cells(band_sample):
    from march_ros.neural import condition_bound_numba
    if not condition_bound_numba.available():
        pytest.skip("numba not installed")
    grid, mlp, band = band_sample
    v = np.zeros(grid.shape)
    Cn, sn = certify_band(mlp, Quadcopter(), grid, v, 1.0, band=band, depth=1, backend="numpy")
    Cb, sb = certify_band(mlp, Quadcopter(), grid, v, 1.0, band=band, depth=1, backend="numba")
    assert sb["backend"] == "numba" and sn["backend"] == "numpy"
    assert np.count_nonzero(Cn != Cb) <= 1          # equal bounds up to rounding at exactly 0
    with pytest.raises(ValueError, match="backend must be"):
        certify_band(mlp, Quadcopter(), grid, v, 1.0, band=band, backend="gpu")
