"""Derivative schemes: design order of convergence, and gathers against a brute-force reference."""
import numpy as np
import pytest

from march_ros import Cruise, Grid, HamiltonianEvaluator, Quadcopter, get_scheme

ORDERS = {"first": 1, "eno2": 2, "weno3": 3, "weno5": 5}


def _errors(scheme, ns):
    errs = []
    for n in ns:
        g = Grid([0.0, 0.0], [1.0, 1.0], [n, 5])
        x, _ = g.mesh()
        v = np.exp(x)  # smooth, no critical points
        ev = HamiltonianEvaluator(g, Cruise(), scheme, backend="numpy")
        inner = np.flatnonzero(((x > 0.25) & (x < 0.75)).reshape(-1))
        pm, pp = ev.derivatives(v.reshape(-1), inner)
        exact = np.exp(x.reshape(-1)[inner])
        errs.append(max(np.abs(pm[0] - exact).max(), np.abs(pp[0] - exact).max()))
    return np.array(errs)


@pytest.mark.parametrize("scheme", list(ORDERS))
def test_convergence_order(scheme):
    ns = [21, 41, 81]
    e = _errors(scheme, ns)
    rates = np.log2(e[:-1] / e[1:])
    assert rates.min() > ORDERS[scheme] - 0.35, (scheme, e, rates)


def _reference_derivatives(v, axis, h, scheme, periodic):
    """Whole-array reference: pad by wrap or linear extrapolation, then slice."""
    r = get_scheme(scheme).radius
    a = np.moveaxis(v, axis, 0)
    if periodic:
        p = np.concatenate([a[-r:], a, a[:r]])
    else:
        lo = [a[0] + k * (a[0] - a[1]) for k in range(r, 0, -1)]
        hi = [a[-1] + k * (a[-1] - a[-2]) for k in range(1, r + 1)]
        p = np.concatenate([np.stack(lo), a, np.stack(hi)])
    n = a.shape[0]
    stencil = np.stack([p[o:o + n] for o in range(2 * r + 1)]).reshape(2 * r + 1, -1)
    pm, pp = get_scheme(scheme).derivatives(stencil, h)
    return np.moveaxis(pm.reshape(a.shape), 0, axis), np.moveaxis(pp.reshape(a.shape), 0, axis)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
@pytest.mark.parametrize("scheme", list(ORDERS))
def test_gathers_match_whole_array_reference(scheme, backend):
    g = Grid([0, -8, -np.pi, -10], [10, 8, np.pi, 10], [9, 8, 10, 7], [False, False, True, False])
    rng = np.random.default_rng(0)
    v = rng.normal(size=g.shape)
    ev = HamiltonianEvaluator(g, Quadcopter(), scheme, backend=backend)
    cells = rng.choice(g.size, 300, replace=False)
    pm, pp = ev.derivatives(v.reshape(-1), cells)
    for d in range(4):
        rm, rp = _reference_derivatives(v, d, g.spacing[d], scheme, g.periodic[d])
        np.testing.assert_allclose(pm[d], rm.reshape(-1)[cells], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(pp[d], rp.reshape(-1)[cells], rtol=1e-12, atol=1e-12)


def test_periodic_wrap_is_exact_for_periodic_function():
    g = Grid([0.0, -1.0], [2 * np.pi, 1.0], [64, 5], [True, False])
    x, _ = g.mesh()
    v = np.sin(x)
    ev = HamiltonianEvaluator(g, Cruise(), "weno5", backend="numba")
    edge = np.flatnonzero(((g.unravel(np.arange(g.size))[0] < 3) | (g.unravel(np.arange(g.size))[0] > 60)))
    pm, pp = ev.derivatives(v.reshape(-1), edge)
    exact = np.cos(x.reshape(-1)[edge])
    assert np.abs(pm[0] - exact).max() < 1e-6 and np.abs(pp[0] - exact).max() < 1e-6


def test_hamiltonian_matches_brute_force_over_controls():
    """H = max_u p.(f+gu) checked by enumerating a fine control grid."""
    q = Quadcopter()
    rng = np.random.default_rng(1)
    x = [rng.uniform(0, 10, 50), rng.uniform(-8, 8, 50), rng.uniform(-np.pi, np.pi, 50), rng.uniform(-10, 10, 50)]
    p = [rng.normal(size=50) for _ in range(4)]
    h = q.hamiltonian(x, p)
    us = np.linspace(0, q.params["T_max"], 41)
    best = np.full(50, -np.inf)
    for t1 in us:
        for t2 in us:
            xd = [x[1], (t1 + t2) * np.cos(x[2]) / 2.5 - 0.1 * x[1] - 9.81, x[3],
                  (t2 - t1) - 0.02255 * x[3]]
            best = np.maximum(best, sum(pi * xi for pi, xi in zip(p, xd)))
    np.testing.assert_allclose(h, best, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("scheme", list(ORDERS))
def test_fused_hamiltonian_matches_numpy_reference(scheme):
    g = Grid([0, -8, -np.pi, -10], [10, 8, np.pi, 10], [9, 8, 10, 7], [False, False, True, False])
    v = np.random.default_rng(2).normal(size=g.shape).reshape(-1)
    cells = np.arange(g.size)
    a = HamiltonianEvaluator(g, Quadcopter(), scheme, backend="numpy").evaluate(v, cells)
    b = HamiltonianEvaluator(g, Quadcopter(), scheme, backend="numba").evaluate(v, cells)
    np.testing.assert_allclose(b.hamiltonian, a.hamiltonian, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(b.cfl_rate, a.cfl_rate, rtol=1e-12)
