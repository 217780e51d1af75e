"""The monotone upwind numerical Hamiltonian: exact over the control box, consistent, monotone,
equilibrium-preserving; numpy reference = compiled kernel (also on the general path)."""
import numpy as np

from march_ros.dynamics_table import dynamics_arrays
import pytest
from scipy.optimize import linprog

from march_ros import ControlAffineDynamics, Grid, HamiltonianEvaluator, Quadcopter
from march_ros.hamiltonian import upwind_hamiltonian

QUAD_GRID = Grid([0, -8, -np.pi, -10], [10, 8, np.pi, 10], [9, 8, 10, 7], [False, False, True, False])


class Disturbed(ControlAffineDynamics):
    """3 controls on 3 axes + 2 disturbances: exercises the general (non-specialised) loops,
    including 3x3 vertex systems."""

    name = "disturbed"
    axis_names = ("a", "b", "c")
    axis_units = ("-", "-", "-")
    default_params = {}

    control_lo = np.array([-1.0, 0.0, -2.0])
    control_hi = np.array([1.0, 3.0, 0.5])
    disturbance_lo = np.array([-0.3, -0.1])
    disturbance_hi = np.array([0.3, 0.2])

    def f(self, x):
        a, b, c = x
        return [b, -np.sin(a) + 0.2 * c, 0.5 * a * b]

    def g(self, x):
        a, b, c = x
        return [[0.0, 0.5 + 0.0 * a, 0.2], [1.0 + 0.0 * a, np.cos(c), 0.0], [0.3, 0.0 * a, 1.0 + 0.1 * b]]

    def k(self, x):
        a, _, _ = x
        return [[1.0, 0.0], [0.0, 0.0], [0.5 + 0.0 * a, 1.0]]


def _random_cells(system, m, seed):
    rng = np.random.default_rng(seed)
    if isinstance(system, Quadcopter):
        x = [rng.uniform(0, 10, m), rng.uniform(-8, 8, m), rng.uniform(-np.pi, np.pi, m), rng.uniform(-10, 10, m)]
    else:
        x = [rng.uniform(-2, 2, m) for _ in range(system.state_dim)]
    n = system.state_dim
    pm, pp = rng.normal(size=(n, m)), rng.normal(size=(n, m))
    f, g, k = dynamics_arrays(system, x, m)
    return x, f, g, k, pm, pp


def _upwind(system, f, g, k, pm, pp):
    return upwind_hamiltonian(f, g, k, system.control_lo, system.control_hi, system.disturbance_lo,
                              system.disturbance_hi, 0.5 * (pp + pm), 0.5 * (pp - pm))


def test_upwind_is_the_exact_max_over_the_control_box():
    """Reference: on each sign pattern of the controlled velocities the objective is linear, so
    max over the box = max over patterns of a linear program (scipy HiGHS)."""
    q = Quadcopter()
    _, f, g, k, pm, pp = _random_cells(q, 40, 3)
    h = _upwind(q, f, g, k, pm, pp)
    bounds = list(zip(q.control_lo, q.control_hi))
    for t in range(f.shape[1]):
        best = -np.inf
        for s1 in (1, -1):          # sign of v_z' and of omega' (axes 1, 3 carry the control)
            for s3 in (1, -1):
                c = np.zeros(2)
                const = 0.0
                a_ub, b_ub = [], []
                for i, s in ((0, None), (1, s1), (2, None), (3, s3)):
                    if s is None:  # no control: v_i = f_i, upwind by its own sign
                        const += f[i, t] * (pp[i, t] if f[i, t] > 0 else pm[i, t])
                        continue
                    p = pp[i, t] if s > 0 else pm[i, t]
                    c += p * g[i, :, t]
                    const += p * f[i, t]
                    a_ub.append(-s * g[i, :, t])   # s * (f_i + g_i u) >= 0
                    b_ub.append(s * f[i, t])
                res = linprog(-c, A_ub=np.array(a_ub), b_ub=np.array(b_ub), bounds=bounds, method="highs")
                if res.status == 0:
                    best = max(best, const - res.fun)
        assert h[t] == pytest.approx(best, abs=1e-9 * (1 + abs(best)))


@pytest.mark.parametrize("system", [Quadcopter(), Disturbed()], ids=["quadcopter", "disturbed"])
def test_upwind_is_consistent(system):
    """p- = p+ = p gives the Hamiltonian max_u min_d p.(f + g u + k d)."""
    x, f, g, k, pm, _ = _random_cells(system, 300, 4)
    np.testing.assert_allclose(_upwind(system, f, g, k, pm, pm), system.hamiltonian(x, list(pm)),
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("system", [Quadcopter(), Disturbed()], ids=["quadcopter", "disturbed"])
def test_upwind_is_monotone(system):
    """Nondecreasing in every p+_i, nonincreasing in every p-_i (what makes the scheme converge)."""
    _, f, g, k, pm, pp = _random_cells(system, 300, 5)
    h = _upwind(system, f, g, k, pm, pp)
    rng = np.random.default_rng(6)
    for i in range(system.state_dim):
        step = np.zeros_like(pm)
        step[i] = rng.uniform(0, 2, pm.shape[1])
        assert np.all(_upwind(system, f, g, k, pm, pp + step) >= h - 1e-12)
        assert np.all(_upwind(system, f, g, k, pm + step, pp) <= h + 1e-12)


def test_hover_cells_never_leak():
    """Where a control holds the state still (v_z = 0, omega = 0, |phi| < acos(2/3)), H_num >= 0
    for any values: the upwind scheme does not erode equilibria (local Lax-Friedrichs does)."""
    g = Grid([0, -8, -np.pi, -10], [10, 8, np.pi, 10], [11, 9, 21, 9], [False, False, True, False])
    z, vz, phi, om = g.mesh()
    hover = ((vz == 0) & (om == 0) & (np.cos(phi) > 2 / 3 + 0.01)).reshape(-1)
    cells = np.flatnonzero(hover)
    assert cells.size > 0
    rng = np.random.default_rng(7)
    for backend in ("numpy", "numba"):
        ev = HamiltonianEvaluator(g, Quadcopter(), "weno5", backend=backend, dissipation="upwind")
        for _ in range(3):
            v = rng.normal(size=g.size)
            assert ev.evaluate(v, cells).hamiltonian.min() >= -1e-12
    llf = HamiltonianEvaluator(g, Quadcopter(), "first", backend="numpy", dissipation="llf")
    assert llf.evaluate(rng.normal(size=g.size), cells).hamiltonian.min() < -1.0


@pytest.mark.parametrize("scheme", ["first", "weno5"])
def test_general_path_matches_numpy_reference(scheme):
    """3 controls and a disturbance take the general compiled loop; it agrees with numpy."""
    g = Grid([-2, -2, -2], [2, 2, 2], [7, 6, 8])
    v = np.random.default_rng(8).normal(size=g.shape).reshape(-1)
    cells = np.arange(g.size)
    a = HamiltonianEvaluator(g, Disturbed(), scheme, backend="numpy", dissipation="upwind").evaluate(v, cells)
    b = HamiltonianEvaluator(g, Disturbed(), scheme, backend="numba", dissipation="upwind").evaluate(v, cells)
    np.testing.assert_allclose(b.hamiltonian, a.hamiltonian, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(b.cfl_rate, a.cfl_rate, rtol=1e-12)


@pytest.mark.parametrize("scheme", ["first", "eno2", "weno5"])
def test_one_control_path_matches_numpy_reference(scheme):
    """Cruise (one control) takes the specialised compiled path; it agrees with numpy."""
    from march_ros import Cruise

    g = Grid([-20, 20], [20, 80], [23, 19])
    v = np.random.default_rng(9).normal(size=g.shape).reshape(-1)
    cells = np.arange(g.size)
    a = HamiltonianEvaluator(g, Cruise(), scheme, backend="numpy", dissipation="upwind").evaluate(v, cells)
    b = HamiltonianEvaluator(g, Cruise(), scheme, backend="numba", dissipation="upwind").evaluate(v, cells)
    np.testing.assert_allclose(b.hamiltonian, a.hamiltonian, rtol=1e-12, atol=1e-10)


@pytest.mark.parametrize("dissipation", ["upwind", "llf"])
@pytest.mark.parametrize("scheme", ["first", "eno2", "weno3", "weno5"])
def test_both_dissipations_match_numpy_reference(scheme, dissipation):
    v = np.random.default_rng(10).normal(size=QUAD_GRID.shape).reshape(-1)
    cells = np.arange(QUAD_GRID.size)
    a = HamiltonianEvaluator(QUAD_GRID, Quadcopter(), scheme, backend="numpy", dissipation=dissipation)
    b = HamiltonianEvaluator(QUAD_GRID, Quadcopter(), scheme, backend="numba", dissipation=dissipation)
    ea, eb = a.evaluate(v, cells), b.evaluate(v, cells)
    np.testing.assert_allclose(eb.hamiltonian, ea.hamiltonian, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(eb.cfl_rate, ea.cfl_rate, rtol=1e-12)


def test_auto_dissipation_is_upwind_for_first_order_only():
    assert HamiltonianEvaluator(QUAD_GRID, Quadcopter(), "first").dissipation == "upwind"
    for scheme in ("eno2", "weno3", "weno5"):
        assert HamiltonianEvaluator(QUAD_GRID, Quadcopter(), scheme).dissipation == "llf"
    assert HamiltonianEvaluator(QUAD_GRID, Quadcopter(), "weno5", dissipation="upwind").dissipation == "upwind"
