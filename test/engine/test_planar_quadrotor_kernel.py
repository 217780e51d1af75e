"""The 6-D planar quadrotor's refined kernel where the x limits cannot bind equals the 4-D quadcopter's.

With ``x_min``/``x_max`` far outside the grid, the failure margin is the 4-D one (z only) on every
(x, v_x) slice, and the (z, v_z, phi, omega) dynamics are the 4-D model's term for term
(test_planar_quadrotor.py). V_0 is constant along x and v_x, so every numerical derivative along
them is exactly 0 (differences of equal values), the cell's Hamiltonian is the 4-D one of its
projection, and the march's sets (band, leaks, dilation, sweep, floor depth) are the 4-D ones
repeated on each slice. The only thing that differs is the CFL rate: the 6-D one also counts
``|x'|/dx`` and ``|v_x'|/dv_x``. Both runs therefore take the same fixed step ``max_dt``, below the
6-D CFL bound on every cell of the grid, so no iteration's step is the CFL one. Then the refined
values agree to rounding and the kernels cell for cell. Solving the 6-D problem does not read
the 4-D result: this checks the solver in 6-D (its stencils along x and v_x, the periodic phi axis
at index 4, the dilation and the certificate) against the 4-D one. Both runs read the values continued
past the grid's edges (``grid_edges: continue``): with the default ``stay_in`` the x and v_x edges of the
grid bind like limits (the last test).
"""

import numpy as np
import pytest

from march_ros.grid import Grid
from march_ros.problem import RefineProblem
from march_ros.systems.planar_quadrotor import QUADCOPTER_AXES

QUAD_SHAPE = [9, 7, 11, 7]  # a coarse 4-D quadcopter grid
XY_SHAPE = [2, 3]            # (x, v_x) slices
FAR = 1.0e4                  # x_min = -FAR, x_max = FAR: beyond the grid, cannot bind


def _problems(grid_edges="continue", **settings):
    quad = RefineProblem.from_file("config/quadcopter.yaml").with_overrides(grid_shape=QUAD_SHAPE,
                                                                            grid_edges=grid_edges, **settings)
    cfg = quad.config
    params6 = dict(cfg["system"]["params"], x_min=-FAR, x_max=FAR)
    six = {"system": {"name": "planar_quadrotor", "params": params6},
           "grid": {"lo": [-5.0, -8.0] + list(cfg["grid"]["lo"]), "hi": [5.0, 8.0] + list(cfg["grid"]["hi"]),
                    "shape": XY_SHAPE + QUAD_SHAPE},
           "nominal": {"type": "failure_margin"}, "solver": dict(cfg["solver"])}
    p6 = RefineProblem.from_dict(six)
    # one fixed step for both: below the 6-D CFL bound on every grid cell (the 4-D bound is larger)
    g6 = p6.grid
    speeds = p6.dynamics.max_speed(g6.mesh())
    rate = sum(np.max(s) / h for s, h in zip(speeds, g6.spacing))
    max_dt = 0.5 * cfg["solver"]["cfl"] / rate
    return quad.with_overrides(max_dt=max_dt), p6.with_overrides(max_dt=max_dt), max_dt


@pytest.mark.parametrize("settings", [{}, {"band_below": "auto", "time_step": "local"}],
                         ids=["quadcopter_config", "auto_floor_local_steps"])
def test_every_xv_slice_of_the_6d_kernel_is_the_4d_kernel(settings):
    """With config/quadcopter.yaml's solver settings, and with the band floor ``auto`` (the failure-side
    depth, from the same jumps across zero on every slice) and per-cell steps (each capped at the fixed
    step)."""
    p4, p6, max_dt = _problems(**settings)
    r4, r6 = p4.solve(), p6.solve()
    assert r4.stop_reason == r6.stop_reason == "no_leaks"
    assert r4.certificate.leaky_cells == 0 and r4.certificate.forced_exit_cells == 0
    # every iteration took the fixed step, in both runs
    assert all(it.dt == max_dt for it in r4.iterations + r6.iterations if it.dt > 0)
    k4 = r4.values >= 0
    # the 6-D kernel fills the x axis (its limits lie beyond the grid): x' = v_x leaves the grid through
    # x = -5 on the slice v_x = -8 and through x = 5 on v_x = 8 whatever the control, so the certificate
    # cannot vouch for those cells (no leaky cell)
    c6 = r6.certificate
    assert c6.leaky_cells == 0 and not c6.passed
    assert any("where every admissible control leaves the grid" in r for r in c6.reasons()), c6.reasons()
    assert c6.forced_exit_edges == [["x", "lo", int(k4.sum())], ["x", "hi", int(k4.sum())]]
    assert c6.forced_exit_cells == 2 * int(k4.sum()) and c6.edge_kernel_cells == r6.kernel_cells
    if not settings:
        assert 850 <= k4.sum() <= 1100  # measured 960 of 4851 cells (916 iterations)
    else:
        assert r6.settings["band_below"] == "auto" and r6.settings["band_floor"] == r4.settings["band_floor"]
        assert 900 <= k4.sum() <= 1100  # measured 1012 of 4851 cells (846 iterations, floor 3.75)
    k6 = r6.values >= 0
    assert k6.shape == tuple(XY_SHAPE + QUAD_SHAPE)
    for i in range(XY_SHAPE[0]):
        for j in range(XY_SHAPE[1]):
            assert np.array_equal(k6[i, j], k4), (i, j, int((k6[i, j] != k4).sum()))
            np.testing.assert_allclose(r6.values[i, j], r4.values, rtol=0, atol=1e-9)
    assert r6.kernel_cells == XY_SHAPE[0] * XY_SHAPE[1] * r4.kernel_cells
    # the same march: iterations, and Hamiltonians slice for slice
    assert len(r6.iterations) == len(r4.iterations)
    assert r6.hamiltonians == XY_SHAPE[0] * XY_SHAPE[1] * r4.hamiltonians


def test_the_axes_of_the_6d_grid_are_the_4d_ones():
    p4, p6, _ = _problems()
    sub = Grid([p6.grid.lo[d] for d in QUADCOPTER_AXES], [p6.grid.hi[d] for d in QUADCOPTER_AXES],
               [p6.grid.shape[d] for d in QUADCOPTER_AXES], [p6.grid.periodic[d] for d in QUADCOPTER_AXES])
    assert sub == p4.grid


def test_with_the_grid_edges_binding_every_xv_slice_lies_in_the_4d_kernel():
    """With ``grid_edges: stay_in`` (the default) leaving the grid counts as failing. On the (x, v_x) grid
    {-5, 5} x {-8, 0, 8} the slices (x = -5, v_x = -8) and (x = 5, v_x = 8) are forced out (x' = v_x leaves
    whatever the control): empty. The other slices add constraints to the 4-D problem, so their exact
    kernels lie inside the 4-D one; the grids' kernels do to a cell (measured: 387 of the 4-D kernel's 958
    cells at v_x = 0, one of them outside it, 200 at v_x = 8 from x = -5 and v_x = -8 from x = 5), and
    both results are certified."""
    p4, p6, _ = _problems(grid_edges="stay_in")
    r4, r6 = p4.solve(), p6.solve()
    assert r4.certificate.passed and r6.certificate.passed, (r4.certificate.reasons(), r6.certificate.reasons())
    k4, k6 = r4.values >= 0, r6.values >= 0
    assert not k6[0, 0].any() and not k6[1, 2].any()
    near = k4.copy()  # the 4-D kernel and its axis neighbours (phi, axis 2, wraps)
    for ax in range(k4.ndim):
        for s in (-1, 1):
            shifted = np.roll(k4, s, axis=ax)
            if not p4.grid.periodic[ax]:
                edge = [slice(None)] * k4.ndim
                edge[ax] = 0 if s == 1 else -1
                shifted[tuple(edge)] = False
            near |= shifted
    for i in range(XY_SHAPE[0]):
        for j in range(XY_SHAPE[1]):
            assert not np.any(k6[i, j] & ~near), (i, j)
            assert np.count_nonzero(k6[i, j] & ~k4) <= 0.01 * k4.sum(), (i, j)
    assert k6[0, 1].sum() > 0.3 * k4.sum() and k6[1, 1].sum() > 0.3 * k4.sum()  # hovering (v_x = 0) still works
