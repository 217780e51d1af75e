"""Solvers on the cruise problem against its exact kernel; march = global; certificate."""
import numpy as np
import pytest

from march_ros import (BoundaryMarch, Cruise, GlobalReachability, Grid, LocalReachability, SolverSettings,
                       certify, cruise_exact_kernel)
from march_ros.cli import kernel_iou


@pytest.fixture(scope="module")
def cruise75():
    sysm = Cruise()
    g = Grid([-20, 20], [20, 80], [75, 75])
    v, r = g.mesh()
    st = SolverSettings(scheme="weno5", rk_order=3, eps=10.5, band_below=3.0, tol=1e-3)
    l = sysm.failure_margin([v, r])
    res = {name: cls(g, sysm, st).run(l) for name, cls in
           (("march", BoundaryMarch), ("global", GlobalReachability), ("local", LocalReachability))}
    return sysm, g, st, cruise_exact_kernel(sysm, v, r), res


def test_march_kernel_matches_exact(cruise75):
    _, _, _, exact, res = cruise75
    assert res["march"].stop_reason == "no_leaks"
    assert kernel_iou(res["march"].kernel, exact) >= 0.98


def test_global_kernel_matches_exact(cruise75):
    _, _, _, exact, res = cruise75
    assert res["global"].stop_reason == "converged"
    assert kernel_iou(res["global"].kernel, exact) >= 0.98


def test_march_equals_global_with_fewer_hamiltonians(cruise75):
    _, _, _, _, res = cruise75
    assert kernel_iou(res["march"].kernel, res["global"].kernel) >= 0.99
    assert res["global"].hamiltonians >= 5 * res["march"].hamiltonians
    assert kernel_iou(res["local"].kernel, res["global"].kernel) >= 0.99


def test_march_only_touches_cells_above_the_band_floor(cruise75):
    sysm, g, st, _, res = cruise75
    v0 = sysm.failure_margin(g.mesh())
    changed = res["march"].values != v0
    floor = res["march"].settings["band_floor"]
    assert floor >= st.below
    assert not np.any(changed & ~(v0 > -floor)), "the march changed a cell below the band floor"
    # Hamiltonians per iteration never exceed the cells above the floor
    assert max(s.active_cells for s in res["march"].iterations) <= int((v0 > -floor).sum())


def test_certificate_passes_and_finds_planted_leak(cruise75):
    sysm, g, st, _, res = cruise75
    v = res["march"].values.copy()
    c = certify(g, sysm, v, "weno5", st.eps, st.tol, below=st.below)
    assert c.leaky_cells == 0 and c.band_cells > 0
    # plant a leak: raise a patch outside the kernel (v = 15 m/s closing at r = 45 m) to positive values
    i = np.argmin(np.abs(g.axes[0] - 15.0))
    j = np.argmin(np.abs(g.axes[1] - 45.0))
    v[i - 1:i + 2, j - 1:j + 2] = 0.5
    c2 = certify(g, sysm, v, "weno5", st.eps, st.tol, below=st.below)
    assert c2.leaky_cells > 0


def test_march_first_order_also_matches_exact():
    sysm = Cruise()
    g = Grid([-20, 20], [20, 80], [75, 75])
    v, r = g.mesh()
    st = SolverSettings(scheme="first", rk_order=1, eps=10.5, band_below=3.0, tol=1e-3)
    res = BoundaryMarch(g, sysm, st).run(sysm.failure_margin([v, r]))
    assert kernel_iou(res.kernel, cruise_exact_kernel(sysm, v, r)) >= 0.97


def test_empty_kernel_is_reported():
    # almost no braking force and a thin strip: only v = 0 is viable (v^2 <= 2 (u_max/m) (r - r_min)),
    # and with an even number of v points no grid cell has v = 0, so the kernel on the grid is empty
    sysm = Cruise(u_max=1.0, r_min=49.0, r_max=51.0)
    g = Grid([-20, 20], [20, 80], [40, 41])
    v, r = g.mesh()
    assert not cruise_exact_kernel(sysm, v, r).any()
    res = BoundaryMarch(g, sysm, SolverSettings(scheme="first", rk_order=1, eps=3.0, tol=1e-3)).run(
        sysm.failure_margin([v, r]))
    assert res.stop_reason == "empty_kernel" and res.kernel_cells == 0


def test_equilibrium_cell_survives():
    # the same strip on a grid with v = 0: the one exact kernel cell (v = 0, r = 50, held by u = 0)
    # is kept; local Lax-Friedrichs dissipation erodes it (its alpha is u_max/m even where u = 0)
    sysm = Cruise(u_max=1.0, r_min=49.0, r_max=51.0)
    g = Grid([-20, 20], [20, 80], [41, 41])
    v, r = g.mesh()
    exact = cruise_exact_kernel(sysm, v, r)
    assert exact.sum() == 1
    kernels = {}
    for diss in ("upwind", "llf"):
        st = SolverSettings(scheme="first", rk_order=1, eps=3.0, tol=1e-3, dissipation=diss)
        kernels[diss] = BoundaryMarch(g, sysm, st).run(sysm.failure_margin([v, r])).kernel
    assert np.array_equal(kernels["upwind"], exact)
    assert not kernels["llf"].any()


def test_certified_cells_leave_q0():
    sysm = Cruise()
    g = Grid([-20, 20], [20, 80], [41, 41])
    v, r = g.mesh()
    l = sysm.failure_margin([v, r])
    st = SolverSettings(scheme="first", rk_order=1, eps=10.5, band_below=3.0, tol=1e-3)
    c = (v < -15)  # say an oracle certified these
    res = BoundaryMarch(g, sysm, st).run(l, certified=c)
    full = BoundaryMarch(g, sysm, st).run(l)
    floor = res.settings["band_floor"]  # band_below, deepened to the failure-side depth the certificate needs
    assert floor == full.settings["band_floor"] >= 3.0
    band = (l > -floor) & (l < st.eps)
    assert res.iterations[0].active_cells == full.iterations[0].active_cells - int((c & band).sum())


def test_local_time_steps_keep_the_cruise_kernel():
    """time_step=local (each cell its own CFL step): same exact kernel, fewer Hamiltonians."""
    sysm = Cruise()
    g = Grid([-20, 20], [20, 80], [75, 75])
    v, r = g.mesh()
    l = sysm.failure_margin([v, r])
    exact = cruise_exact_kernel(sysm, v, r)
    uniform = SolverSettings(scheme="weno5", rk_order=3, eps=10.5, band_below=2.0, tol=1e-3)
    local = SolverSettings(scheme="weno5", rk_order=3, eps=10.5, band_below=2.0, tol=1e-3, time_step="local")
    mu, ml = BoundaryMarch(g, sysm, uniform).run(l), BoundaryMarch(g, sysm, local).run(l)
    gl = GlobalReachability(g, sysm, local).run(l)
    for res in (ml, gl):
        assert kernel_iou(res.kernel, exact) >= 0.99
        assert certify(g, sysm, res.values, "weno5", eps=10.5, tol=1e-3, below=2.0).leaky_cells == 0
    assert ml.hamiltonians < 0.75 * mu.hamiltonians
    assert gl.hamiltonians >= 9 * ml.hamiltonians  # 9.6x measured (same settings for both)


def test_time_step_setting_is_validated():
    with pytest.raises(ValueError, match="time_step"):
        SolverSettings(time_step="adaptive").validate()


def test_small_halo_stops_on_the_same_condition(cruise75):
    """halo=1: fewer Hamiltonians, the same kernel, certificate 0. The stats mark the checks: Q_0,
    then each time the radius-1 march finds no leaks, the band cells whose stencil changed since
    they were last evaluated; the march stops at a check without leaky cells."""
    sysm, g, st, exact, res = cruise75
    from dataclasses import replace

    l = sysm.failure_margin(g.mesh())
    small = BoundaryMarch(g, sysm, replace(st, halo=1)).run(l)
    assert small.stop_reason == "no_leaks"
    assert np.array_equal(small.kernel, res["march"].kernel) and kernel_iou(small.kernel, exact) >= 0.98
    assert certify(g, sysm, small.values, "weno5", st.eps, st.tol, below=st.below).leaky_cells == 0
    assert small.hamiltonians < res["march"].hamiltonians  # 165,695 vs 178,444 measured
    checks = [s for s in small.iterations if s.check]
    band0 = int(st.in_band(l).sum())
    assert small.iterations[0].check and small.iterations[0].active_cells == band0  # Q_0: the whole band
    assert small.iterations[-1].check and small.iterations[-1].leaky_cells == 0  # stopped at a clean check
    # a check in between found leaks the radius-1 halo had missed (20 of 1563 measured) and the
    # march went on from them; checks are smaller than the band (they skip the verified cells)
    middle = checks[1:-1]
    assert middle and all(0 < c.active_cells < band0 for c in middle) and any(c.leaky_cells > 0 for c in middle)
    # with the full radius every iteration is a check
    assert all(s.check for s in res["march"].iterations)


def test_small_halo_check_is_exact_on_a_planted_leak():
    """Lower a patch inside a converged (certified) grid and march from there with halo=1: the march
    must not stop before the certificate passes again (a check that skipped a cell whose stencil
    changed would stop early and leave leaky cells)."""
    sysm = Cruise()
    g = Grid([-20, 20], [20, 80], [41, 41])
    v, r = g.mesh()
    st = SolverSettings(scheme="weno5", rk_order=1, eps=10.5, band_below=3.0, tol=1e-3, halo=1)
    done = BoundaryMarch(g, sysm, st).run(sysm.failure_margin([v, r]))
    assert certify(g, sysm, done.values, "weno5", 10.5, 1e-3, below=3.0).leaky_cells == 0
    start = done.values.copy()
    i, j = np.argmin(np.abs(g.axes[0] - 0.0)), np.argmin(np.abs(g.axes[1] - 50.0))
    start[i - 1:i + 2, j - 1:j + 2] -= 4.0  # a dent: its neighbours now leak into it
    assert certify(g, sysm, start, "weno5", 10.5, 1e-3, below=3.0).leaky_cells > 0
    again = BoundaryMarch(g, sysm, st).run(start)
    assert again.stop_reason == "no_leaks"
    assert certify(g, sysm, again.values, "weno5", 10.5, 1e-3, below=3.0).leaky_cells == 0


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "1"])
def test_halo_setting_is_validated(bad):
    with pytest.raises(ValueError, match="halo"):
        SolverSettings(halo=bad).validate()


def test_march_work_does_not_grow_with_the_grid():
    """The cruise problem on the same cells with r stretched from [20, 80] to [20, 500] m (8x the cells):
    the march evaluates exactly the same Hamiltonians in the same iterations and ends at the same values
    on the common cells; global's work grows with the grid."""
    import copy

    from march_ros.problem import RefineProblem, load_config

    def solve(factor, solver):
        cfg = copy.deepcopy(load_config("config/cruise.yaml"))
        cfg["grid"] = {"lo": [-20.0, 20.0], "hi": [20.0, 20.0 + 60.0 * factor], "shape": [75, 80 * factor + 1]}
        cfg["solver"]["name"] = solver
        return RefineProblem(cfg).solve()

    small, big = solve(1, "march"), solve(8, "march")
    assert big.grid.size == 75 * 641 and small.grid.size == 75 * 81
    assert big.hamiltonians == small.hamiltonians and len(big.iterations) == len(small.iterations)
    assert [s.active_cells for s in big.iterations] == [s.active_cells for s in small.iterations]
    np.testing.assert_array_equal(big.values[:, :81], small.values)
    assert big.kernel_cells == small.kernel_cells and big.certificate.leaky_cells == 0
    g_small, g_big = solve(1, "global"), solve(8, "global")
    assert g_big.kernel_cells == g_small.kernel_cells == small.kernel_cells
    assert g_big.hamiltonians >= 7 * g_small.hamiltonians


def test_band_below_auto_resolves_the_failure_side_only_as_deep_as_the_certificate_needs():
    """``band_below: auto``: the floor is the failure-side depth (stencil radius x the boundary's slope)
    of the values, not a fixed depth: on cruise 201x201 (WENO5, RK3, no tube) the run's floor is that
    depth of its own result, shallower than a 3 m floor, with the same kernel against the exact one and
    fewer Hamiltonians (measured: floor 0.90 m, 1,824,661 H and 4847 cells against 2,367,943 H and
    4839 cells with 3 m; IoU with the exact kernel 0.99876 both)."""
    from march_ros.certificate import failure_side_depth

    sysm = Cruise()
    g = Grid([-20, 20], [20, 80], [201, 201])
    v, r = g.mesh()
    l = sysm.failure_margin([v, r])
    exact = cruise_exact_kernel(sysm, v, r)
    runs = {}
    for below in ("auto", 3.0):
        st = SolverSettings(scheme="weno5", rk_order=3, eps=10.5, band_below=below, tol=1e-3, time_step="local",
                            halo=1)
        runs[below] = BoundaryMarch(g, sysm, st).run(l)
        assert runs[below].stop_reason == "no_leaks"
        cert = certify(g, sysm, runs[below].values, "weno5", 10.5, 1e-3, below=runs[below].settings["band_floor"])
        assert cert.passed, cert.reasons()
        assert kernel_iou(runs[below].kernel, exact) >= 0.998
    auto = runs["auto"]
    floor = auto.settings["band_floor"]
    assert auto.settings["band_below"] == "auto"
    assert floor >= failure_side_depth(g, auto.values, 3) * (1 - 1e-9) and 0.5 < floor < 3.0
    assert auto.hamiltonians < runs[3.0].hamiltonians
