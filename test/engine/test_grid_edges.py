"""The solvers keep the state in the grid at its non-periodic edges, and the certificate fails a kernel
cell on an edge that only a control leaving the grid holds (docs/algorithm.md "Grid edges").

The kernels below are derived by hand; the restricted control term is checked against one linear
programme per cell.
"""
import numpy as np
import pytest

from march_ros.certificate import _edge_analysis, certify, constraint_margin, restricted_control_loss
from march_ros.dynamics import ControlAffineDynamics
from march_ros.grid import Grid
from march_ros.grid_edges import GridEdgeConstraint
from march_ros.problem import RefineProblem
from march_ros.solvers import BoundaryMarch, GlobalReachability, SolverSettings, make_solver
from user_systems import ConstantDrift, CornerDrift

pytestmark = pytest.mark.filterwarnings("ignore:The default value of raise_error")


class Slide(ControlAffineDynamics):
    """``x' = u``, ``y' = -1/2 - u``, ``|u| <= 1``; failure below ``y = 1/4``. Within the grid [0, 1]^2,
    ``y(T) - y(0) = -T/2 - (x(T) - x(0)) <= 1 - T/2``: every state fails by ``T = 2``, the kernel is empty.
    On the grid ``V = y - 1/2`` has no leaky cell: ``u = -1`` holds ``y`` (``y' = 1/2``) and leaves through
    ``x = 0``; every control that stays in there (``u >= 0``) lets ``y`` fall."""

    name = "slide"
    axis_names = ("x", "y")
    control_names = ("u",)
    control_lo = np.array([-1.0])
    control_hi = np.array([1.0])

    def f(self, x):
        return [0.0 * x[0], -0.5 + 0.0 * x[0]]

    def g(self, x):
        return [[1.0], [-1.0]]

    def failure_margin(self, x):
        return x[1] - 0.25


def _slide():
    g = Grid([0.0, 0.0], [1.0, 1.0], [21, 21])
    dyn = Slide()
    return g, dyn, g.mesh()[1] - 0.5


def test_a_kernel_held_only_by_leaving_the_grid_is_not_certified():
    g, dyn, v = _slide()
    c = certify(g, dyn, v, "weno5", 1.0, 1e-3, below=1.0, constraint=constraint_margin(g, dyn))
    assert c.leaky_cells == 0 and c.forced_exit_cells == 0  # the scheme's own Hamiltonian passes everywhere
    kernel_x0 = int(np.count_nonzero(v[0] >= 0))  # the kernel's cells on the edge x = 0: y >= 1/2, 11 of them
    assert kernel_x0 == 11
    assert c.edge_unverified_cells >= kernel_x0
    assert not c.passed
    assert any("hold only by a control that leaves the grid" in r for r in c.reasons())


@pytest.mark.parametrize("solver", [BoundaryMarch, GlobalReachability])
def test_the_solvers_find_the_slides_empty_kernel(solver):
    g, dyn, v = _slide()
    r = solver(g, dyn, SolverSettings(scheme="weno5", eps=1.0, max_iterations=5000)).run(v)
    assert r.kernel_cells == 0


def test_a_drift_that_leaves_the_box_empties_the_kernel():
    """``CornerDrift``: ``(x - y)' = 2`` whatever the control, so every state of the box [0, 1]^2 leaves it
    within half a time unit; with no failure set inside, only the edges empty the kernel."""
    g = Grid([0.0, 0.0], [1.0, 1.0], [21, 21])
    r = BoundaryMarch(g, CornerDrift(), SolverSettings(scheme="weno5", eps=2.0, max_iterations=20000)).run(
        np.ones(g.shape))
    assert r.kernel_cells == 0


def test_upwind_edges_that_can_leave_are_not_decided():
    """The restricted control term is that of the local LF Hamiltonian: with ``upwind`` a kernel on an
    edge it can leave by is not certified, and the reason names the fix."""
    g, dyn, v = _slide()
    c = certify(g, dyn, v, "first", 1.0, 1e-3, below=1.0, dissipation="upwind")
    assert c.edge_unverified_cells == -1 and c.edge_exit_cells > 0
    assert not c.passed
    assert any("not decided (dissipation upwind: set solver.dissipation: llf)" in r for r in c.reasons())


@pytest.mark.slow  # (the march takes about 15 s)
def test_away_from_zero_edges_that_can_leave_are_not_decided():
    """``boundary: away_from_zero`` bends the ghost values into a kink at the edge that the LF dissipation
    reads as a valley, which can hold V up at the edge (a march whose restriction switched off below
    zero kept about half the slide's grid with no leaky and no unverified cell). A kernel on an edge it
    can leave by is not certified with that boundary; the solvers' restriction still empties the slide."""
    g, dyn, v = _slide()
    settings = dict(scheme="weno5", eps=1.0, max_iterations=5000, boundary="away_from_zero")
    assert BoundaryMarch(g, dyn, SolverSettings(**settings)).run(v).kernel_cells == 0
    r = BoundaryMarch(g, dyn, SolverSettings(**settings, grid_edges="continue")).run(v)
    assert r.kernel_cells > 0  # the true kernel is empty
    c = certify(g, dyn, r.values, "weno5", 1.0, 1e-3, boundary="away_from_zero", below=r.settings["band_floor"],
                constraint=constraint_margin(g, dyn))
    assert c.leaky_cells == 0 and c.edge_unverified_cells == -1
    assert not c.passed
    assert any("boundary away_from_zero: set solver.boundary: linear" in reason for reason in c.reasons())


def test_edge_cells_excluded_from_the_check_are_not_decided():
    g, dyn, v = _slide()
    exclude = np.zeros(g.shape, dtype=bool)
    exclude[0, -1] = True  # a kernel cell on the edge x = 0
    c = certify(g, dyn, v, "weno5", 1.0, 1e-3, below=1.0, exclude=exclude)
    assert c.edge_unverified_cells == -1 and not c.passed
    assert any("some are excluded from the check" in reason for reason in c.reasons())


@pytest.mark.parametrize("solver", [BoundaryMarch, GlobalReachability])
def test_the_numpy_backend_keeps_the_state_in_the_grid_too(solver, monkeypatch):
    """The numpy reference backend (no numba): the same rule (its LF Hamiltonians are written in place)."""
    import march_ros.fused_derivatives as fused

    monkeypatch.setattr(fused, "AVAILABLE", False)
    g, dyn, v = _slide()
    s = solver(g, dyn, SolverSettings(scheme="weno5", eps=1.0, max_iterations=5000))
    assert s.evaluator.backend == "numpy"
    assert s.run(v).kernel_cells == 0


def test_the_restricted_control_term_matches_a_linear_programme_per_cell():
    """Random constant dynamics on a 3x3x3 box (edges, and corners of two and three edges), random ``b``:
    the exact loss is ``max_box b.u - max_{box, stays in} b.u`` from one ``linprog`` per cell; the march's
    (not exact) loss is never smaller, and is ``inf`` exactly where it cannot find a control that stays in."""
    from scipy.optimize import linprog

    rng = np.random.default_rng(1)
    g = Grid([0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [3, 3, 3])
    binding = 0
    for _ in range(40):
        dyn = ConstantDrift()
        dyn.F, dyn.G = rng.normal(size=3) * 0.5, rng.normal(size=(3, 2))
        e = _edge_analysis(g, dyn, np.ones(g.shape))
        rows = np.flatnonzero(e["leaves"])
        b = rng.normal(size=(rows.size, 2))
        exact = restricted_control_loss(e, rows, b, exact=True, hamiltonian=np.full(rows.size, -np.inf), tol=0.0)
        bound = restricted_control_loss(e, rows, b, exact=False)
        for t, row in enumerate(rows):
            idx = np.unravel_index(int(e["cells"][row]), g.shape)
            cons = [(sign * dyn.G[d], -sign * dyn.F[d]) for d in range(3) for sign, k in ((-1, 0), (1, 2))
                    if idx[d] == k]
            res = linprog(-b[t], A_ub=np.array([c[0] for c in cons]), b_ub=np.array([c[1] for c in cons]),
                          bounds=[(-1.0, 1.0)] * 2, method="highs")
            full = float(np.sum(np.abs(b[t])))
            if res.status != 0:
                assert exact[t] == np.inf and bound[t] == np.inf
                continue
            truth = full + res.fun
            assert exact[t] == pytest.approx(truth, abs=1e-9)
            assert bound[t] >= truth - 1e-9
            binding += truth > 1e-6
    assert binding > 100  # the restriction binds at many of the cells drawn


def test_the_march_leaves_no_unverified_edge_cell_on_the_quadcopter():
    """The quadcopter's kernel reaches its v_z and omega edges; the certificate (exact at corners) finds
    none held only by leaving, and the march restricted the controls at edge cells on its way."""
    p = RefineProblem.from_file("config/quadcopter.yaml").with_overrides(grid_shape=[11, 9, 15, 9])
    solver = make_solver("march", p.grid, p.dynamics, p.settings)
    r = solver.run(p.initial_values())
    c = p.certify(r.values, r.settings["band_floor"])
    assert c.edge_kernel_cells > 0 and c.edge_exit_cells > 0
    assert c.edge_unverified_cells == 0 and c.passed
    constraint = solver.evaluator.edge_constraint
    assert isinstance(constraint, GridEdgeConstraint) and constraint.restricted > 0


def test_the_filters_receiver_refuses_a_grid_held_at_its_edges_by_leaving(monkeypatch):
    """A march without the edge restriction (patched out here) leaves kernel cells on the coarse
    quadcopter's v_z/omega edges that only a control leaving the grid holds: the certificate and the filter's
    grid receiver refuse that grid, naming the reason."""
    from march_ros.nodes.grid_receiver import recertify

    p = RefineProblem.from_file("config/quadcopter.yaml").with_overrides(grid_shape=[11, 9, 15, 9])
    monkeypatch.setattr(GridEdgeConstraint, "apply", lambda self, *args: None)
    r = p.solve()
    assert r.certificate.leaky_cells == 0 and r.certificate.edge_unverified_cells > 0
    assert not r.certificate.passed
    verdict = recertify(p.value_grid(r))
    assert not verdict["passed"]
    assert any("hold only by a control that leaves the grid" in reason for reason in verdict["reasons"])
