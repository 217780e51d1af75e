"""A kernel cell on a non-periodic grid edge where every control leaves the grid fails the certificate.

The Hamiltonians there read ghost values past the edge (the ``boundary`` continuation), which say
nothing about the states beyond it: a flat grid over a box inside the safe set had no leaky cell
and passed, while the cruise loop on it left the box and crashed. The counts below are derived by
hand from each system's outward speed at the edges.
"""
import copy

import numpy as np
import pytest

from march_ros.certificate import IncrementalCertifier, certify, constraint_margin, edge_exits
from march_ros.dynamics import ControlAffineDynamics
from march_ros.grid import Grid
from march_ros.problem import RefineProblem
from user_systems import ConstantDrift, CornerDrift, DisturbedIntegrator

pytestmark = pytest.mark.filterwarnings("ignore:The default value of raise_error")


def _cruise():
    return RefineProblem.from_file("config/cruise.yaml")


def test_a_flat_grid_inside_the_safe_set_is_not_certified():
    """V = 0.1 on r in [40.5, 59.5] (inside 40 <= r <= 60): no leaky cell, no kernel cell in the
    failure set, but r' = v leaves through r = 40.5 wherever v < 0 and through r = 59.5 wherever v > 0,
    whatever the braking force."""
    p = _cruise()
    g = Grid([-20.0, 40.5], [20.0, 59.5], [31, 31])
    v = np.full(g.shape, 0.1)
    c = certify(g, p.dynamics, v, "weno5", 1.0, 1e-3, constraint=constraint_margin(g, p.dynamics))
    speeds = g.axes[0]
    below, above = int(np.sum(speeds < 0)), int(np.sum(speeds > 0))
    assert (below, above) == (15, 15)
    assert c.leaky_cells == 0 and c.unsafe_kernel_cells == 0
    assert not c.passed
    assert c.forced_exit_edges == [["r", "lo", below], ["r", "hi", above]]
    assert c.forced_exit_cells == below + above
    assert c.edge_kernel_cells == 2 * 31 + 2 * 29  # the box's rim
    (reason,) = c.reasons()
    assert "leaves the grid" in reason and "widen grid.lo/grid.hi along r" in reason
    # the incremental certifier counts alike, field for field
    inc = IncrementalCertifier(g, p.dynamics, "weno5", "linear", "auto")
    assert inc.certify(v, 1.0, 1e-3, constraint=constraint_margin(g, p.dynamics)) == c


def test_the_filter_refuses_the_flat_grid_and_keeps_its_grid():
    from march_ros.filter.safety_filter import FilterConfig, SafetyFilter

    p = _cruise()
    good = p.value_grid(p.solve())
    sf = SafetyFilter(FilterConfig(), good)
    flat = copy.deepcopy(good)
    flat.grid = Grid([-20.0, 40.5], [20.0, 59.5], [31, 31])
    flat.values = np.full(flat.grid.shape, 0.1)
    flat.meta = dict(good.meta, problem_hash="flat")
    with pytest.raises(ValueError, match="leaves the grid"):
        sf.set_grid(flat)
    assert sf.problem_hash == good.meta["problem_hash"]


def test_the_shipped_cruise_kernel_stays_off_the_edges():
    r = _cruise().solve()
    assert r.certificate.passed
    assert r.certificate.edge_kernel_cells == 0 and r.certificate.forced_exit_cells == 0


def test_a_corner_that_only_both_edges_together_force_out():
    """x' = 1 + u, y' = -1 + u, |u| <= 2: at (x hi, y lo) staying in needs u <= -1 and u >= 1; each
    edge alone, and the three other corners, have such a control."""
    g = Grid([0.0, 0.0], [1.0, 1.0], [5, 5])
    dyn = CornerDrift()
    edge, leaves, forced, detail = edge_exits(g, dyn, np.ones(g.shape))
    assert (edge, leaves, forced) == (16, 16, 1)
    assert detail == [("corners", "", 1)]
    c = certify(g, dyn, np.ones(g.shape), "first", 1.0, 1e-3)
    assert c.forced_exit_cells == 1 and c.forced_exit_edges == [["corners", "", 1]]
    reasons = c.reasons()  # (and the first-order upwind scheme does not decide the cells that can leave)
    assert any("1 at corners" in r for r in reasons)
    # only the kernel counts: without that corner cell nothing is forced out
    v = np.ones(g.shape)
    v[-1, 0] = -1.0
    assert edge_exits(g, dyn, v)[2] == 0


@pytest.mark.parametrize("u_max, v_edges, total", [(1.0, False, 8), (0.1, True, 4 + 4 + 9 + 9 - 2)])
def test_the_worst_disturbance_pushes_out(u_max, v_edges, total):
    """x' = v, v' = u + d with |d| <= 0.2 on x in [-1, 1], v in [-1, 1] (9 x 9), V = 1 everywhere:
    through x = -1 where v < 0 and x = 1 where v > 0 (4 cells each); through v = -1 and v = 1 only
    when the control cannot beat the disturbance (u_max 0.1 < 0.2): all 9 cells of each, two of them
    the corners (x = -1, v = -1) and (x = 1, v = 1) already counted."""
    g = Grid([-1.0, -1.0], [1.0, 1.0], [9, 9])
    dyn = DisturbedIntegrator(u_max=u_max)
    _, _, forced, detail = edge_exits(g, dyn, np.ones(g.shape))
    expect = [("x", "lo", 4), ("x", "hi", 4)] + ([("v", "lo", 9), ("v", "hi", 9)] if v_edges else [])
    assert detail == expect
    assert forced == total


def test_periodic_axes_have_no_edge():
    g = Grid([0.0, 0.0], [1.0, 2 * np.pi], [5, 8], [False, True])
    dyn = CornerDrift()
    edge, _, forced, detail = edge_exits(g, dyn, np.ones(g.shape))
    assert edge == 2 * 8  # the x edges only
    assert forced == 0  # x' = 1 + u can be 0 on both x edges; the y edges wrap


def test_forced_out_cells_match_a_linear_program_per_cell():
    """Random constant dynamics on a 3x3x3 box (every cell but the centre on an edge, 8 corners on three):
    the count equals one ``linprog`` feasibility problem per edge cell, whatever the witnesses found."""
    from scipy.optimize import linprog

    rng = np.random.default_rng(0)
    g = Grid([0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [3, 3, 3])
    seen = set()
    for _ in range(60):
        dyn = ConstantDrift()
        dyn.F, dyn.G = rng.normal(size=3), rng.normal(size=(3, 2))
        truth = 0
        for c in range(g.size):
            idx = np.unravel_index(c, g.shape)
            rows = [(sign * dyn.G[d], -sign * dyn.F[d]) for d in range(3) for sign, k in ((-1, 0), (1, 2))
                    if idx[d] == k]
            if rows:
                res = linprog(np.zeros(2), A_ub=np.array([r[0] for r in rows]), b_ub=np.array([r[1] for r in rows]),
                              bounds=[(-1.0, 1.0)] * 2, method="highs")
                truth += res.status != 0
        forced = edge_exits(g, dyn, np.ones(g.shape))[2]
        assert forced == truth
        seen.add(truth)
    assert len(seen) > 3  # the draws cover several outcomes


class _Autonomous(ControlAffineDynamics):
    """``x' = -1 + d/2``, ``y' = -1 + d/2``, ``|d| <= 1``, no control."""

    name = "autonomous drift"
    axis_names = ("x", "y")
    control_names = ()
    control_lo = np.zeros(0)
    control_hi = np.zeros(0)
    disturbance_lo = np.array([-1.0])
    disturbance_hi = np.array([1.0])

    def f(self, x):
        return [-1.0 + 0.0 * x[0], -1.0 + 0.0 * x[0]]

    def g(self, x):
        return [[], []]

    def k(self, x):
        return [[0.5], [0.5]]


def test_a_system_without_controls_is_decided_edge_by_edge():
    """No control: through x = lo and y = lo the drift leaves (outward speed 1 + 1/2 at worst), through the
    hi edges never (-1 + 1/2); the (hi, hi) corner needs no linear program (it crashed one with no variables)."""
    g = Grid([0.0, 0.0], [1.0, 1.0], [3, 3])
    edge, leaves, forced, detail = edge_exits(g, _Autonomous(), np.ones(g.shape))
    assert (edge, leaves, forced) == (8, 5, 5)
    assert detail == [("x", "lo", 3), ("y", "lo", 3)]
