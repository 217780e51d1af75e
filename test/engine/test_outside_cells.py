"""The failure side of the band as a tube (``outside_cells``): march, global, local, certificate, CLI.

Cruise with the shipped settings (WENO5, RK3, local steps, halo 1, eps 10.5, band_below 3).
Measured on 75x75: the march evaluates 139,455 Hamiltonians with a 9-cell tube vs 165,695 without,
global 1,535,625 vs 1,653,750; every kernel is the exact one (667 cells). Freezing the cells the
tube leaves where they were (instead of lowering them to the band floor) let the 401x401 kernel
hold 22 cells outside the exact kernel with a 6-cell tube; the test on 401x401 below fails then.
"""
import json
from dataclasses import replace

import numpy as np
import pytest

from march_ros import (BoundaryMarch, Cruise, GlobalReachability, Grid, LocalReachability, SolverSettings,
                       certify, cruise_exact_kernel)
from march_ros.cli import main
from march_ros.dilation import near_kernel_mask

BASE = SolverSettings(scheme="weno5", rk_order=3, eps=10.5, band_below=3.0, tol=1e-3, time_step="local", halo=1)


def cruise_grid(n: int) -> Grid:
    return Grid([-20, 20], [20, 80], [n, n])


@pytest.fixture(scope="module")
def runs():
    sysm = Cruise()
    g = cruise_grid(75)
    l = sysm.failure_margin(g.mesh())
    out = {"full": BoundaryMarch(g, sysm, BASE).run(l)}
    for width in (3, 9):
        st = replace(BASE, outside_cells=width)
        out[width] = BoundaryMarch(g, sysm, st).run(l)
        out[f"global_{width}"] = GlobalReachability(g, sysm, st).run(l)
    out["local_9"] = LocalReachability(g, sysm, replace(BASE, outside_cells=9)).run(l)
    return sysm, g, l, cruise_exact_kernel(sysm, *g.mesh()), out


@pytest.mark.parametrize("width", [3, 9])
def test_tube_keeps_the_exact_kernel_with_fewer_hamiltonians(runs, width):
    _, _, _, exact, out = runs
    full, tube, glob = out["full"], out[width], out[f"global_{width}"]
    assert tube.stop_reason == "no_leaks" and glob.stop_reason == "converged"
    np.testing.assert_array_equal(tube.kernel, full.kernel)
    np.testing.assert_array_equal(glob.kernel, full.kernel)
    np.testing.assert_array_equal(full.kernel, exact)
    assert tube.hamiltonians < 0.9 * full.hamiltonians
    # the acceptance figure of issue 2, both solvers on the same band: >= 10x fewer Hamiltonians
    assert glob.hamiltonians >= 10 * tube.hamiltonians


def test_local_solver_uses_the_tube(runs):
    _, g, _, exact, out = runs
    loc = out["local_9"]
    assert loc.stop_reason == "converged"
    np.testing.assert_array_equal(loc.kernel, exact)
    outside = (loc.values < 0) & ~near_kernel_mask(g, 9, loc.values).reshape(g.shape)
    assert np.any(loc.values[outside] == -3.0)  # local lowers the cells the tube leaves as the march does


def test_cells_the_tube_leaves_sit_at_the_band_floor(runs):
    """Cells further than 9 cells from the final kernel that the march ever touched hold -band_below or
    less (never a value above what the full band leaves them); the certificate on the tube passes, and a
    planted leak inside it is found."""
    sysm, g, l, _, out = runs
    tube, full = out[9].values, out["full"].values
    reach = near_kernel_mask(g, 9, tube).reshape(g.shape)
    touched = tube != l
    left = touched & ~reach
    assert left.sum() > 50
    assert np.all(tube[left] <= -3.0)  # at the floor, or below it where a step had overshot it before
    assert np.count_nonzero(tube[left] == -3.0) > 50
    assert np.all(tube[~reach] <= np.maximum(full[~reach], -3.0))
    on_tube = certify(g, sysm, tube, "weno5", 10.5, 1e-3, below=3.0, outside_cells=9)
    assert on_tube.leaky_cells == 0 and on_tube.outside_cells == 9
    assert on_tube.band_cells == int(((tube >= 0) | ((tube > -3.0) & reach)).sum())
    v = tube.copy()
    i = int(np.argmin(np.abs(g.axes[0] - 15.0)))
    j = int(np.argmin(np.abs(g.axes[1] - 45.0)))
    v[i - 1:i + 2, j - 1:j + 2] = 0.5  # claim safety closing at 15 m/s 5 m from r_min
    assert certify(g, sysm, v, "weno5", 10.5, 1e-3, below=3.0, outside_cells=9).leaky_cells > 0


def test_tube_never_adds_cells_outside_the_exact_kernel_on_a_fine_grid():
    """401x401, 6-cell tube: the kernel may shrink (conservative) but holds no cell outside the exact
    kernel; measured 19,167 cells vs 19,241 without the tube and 19,243 exact. (Freezing the cells the
    tube leaves where they were gave 19,263 cells, 22 of them outside the exact kernel.)"""
    sysm = Cruise()
    g = cruise_grid(401)
    l = sysm.failure_margin(g.mesh())
    exact = cruise_exact_kernel(sysm, *g.mesh())
    res = BoundaryMarch(g, sysm, replace(BASE, outside_cells=6)).run(l)
    assert res.stop_reason == "no_leaks"
    assert not np.any(res.kernel & ~exact)
    assert res.kernel.sum() >= 0.99 * exact.sum()


@pytest.mark.parametrize("bad", [0, -2, 2.5, True, "three", "stencil"])
def test_outside_cells_is_validated(bad):
    with pytest.raises(ValueError, match="outside_cells"):
        SolverSettings(outside_cells=bad).validate()


def test_cli_sets_clears_and_verifies_the_tube(tmp_path, capsys):
    r, n = str(tmp_path / "R.npz"), str(tmp_path / "N.npz")
    assert main(["refine", "--grid", "41,41", "--outside-cells", "4", "--out", r, "--json"]) == 0
    tube = json.loads(capsys.readouterr().out)
    assert tube["certificate"]["outside_cells"] == 4 and tube["leaky_cells"] == 0
    assert main(["refine", "--grid", "41,41", "--outside-cells", "none", "--out", n, "--json"]) == 0
    full = json.loads(capsys.readouterr().out)
    assert full["certificate"]["outside_cells"] is None
    assert full["certificate"]["band_cells"] > tube["certificate"]["band_cells"]
    assert main(["verify", r, "--json"]) == 0  # the file's own tube
    got = json.loads(capsys.readouterr().out)
    assert got["outside_cells"] == 4 and got["checked_cells"] == tube["certificate"]["band_cells"]
    assert main(["refine", "--grid", "41,41", "--outside-cells", "wide"]) == 2
    assert "--outside-cells" in capsys.readouterr().err
    assert main(["refine", "--grid", "41,41", "--outside-cells", "0"]) == 2
    assert "--outside-cells: must be a number of cells >= 1" in capsys.readouterr().err


@pytest.mark.parametrize("width", [None, 3])
def test_region_mask_with_a_kept_tube_is_the_region_mask(width):
    """The global solver keeps the tube of the kernel while the kernel stays: the region it gives is the
    region computed afresh, for values whose failure side and kernel both vary."""
    sysm = Cruise()
    g = cruise_grid(31)
    solver = GlobalReachability(g, sysm, replace(BASE, outside_cells=width))
    rng = np.random.default_rng(5)
    for _ in range(5):
        v = rng.normal(0.0, 4.0, g.size)
        tube = solver.kernel_tube(v)
        assert (tube is None) == (width is None)
        assert np.array_equal(solver.region_mask(v, tube), solver.region_mask(v))
        if width is not None:
            assert np.array_equal(tube, near_kernel_mask(g, width, v))


@pytest.mark.parametrize("width", [None, 2, 5])
@pytest.mark.parametrize("moving_fraction", [0.02, 1.0])
def test_global_moving_count_is_the_region_count(width, moving_fraction):
    """The global solver counts the cells of the region that move faster than ``tol`` by testing a few
    failure-side cells one by one and many through the tube: the count is the region's either way, and
    the tube it hands back (to keep while the kernel stays) is the kernel's."""
    sysm = Cruise()
    g = cruise_grid(41)
    solver = GlobalReachability(g, sysm, replace(BASE, outside_cells=width))
    rng = np.random.default_rng(7)
    made = set()
    counted = unrestricted = 0
    for _ in range(4):
        v = rng.normal(-2.0, 1.5, g.size)  # a sparse kernel: its tube leaves out many failure-side cells
        first = np.where(rng.random(g.size) < moving_fraction, -1.0, -0.5 * BASE.tol)
        expected = int(np.count_nonzero((first < -BASE.tol) & solver.region_mask(v)))
        count, tube = solver._moving(v, first, None)
        assert count == expected
        if tube is not None:
            assert width is not None and np.array_equal(tube, near_kernel_mask(g, width, v))
            assert solver._moving(v, first, tube) == (expected, tube)
        made.add(tube is not None)
        counted += count
        unrestricted += int(np.count_nonzero((first < -BASE.tol) & (v > -BASE.band_below)))
    assert (counted < unrestricted) == (width is not None)  # the tube leaves fast failure-side cells out
    # a few fast failure-side cells are tested one by one; the whole grid moving makes the tube
    assert made == ({False} if width is None or moving_fraction < 0.1 else {True})


def test_clamped_fast_cells_is_numpys_minimum_and_the_split():
    """The global solver's one pass over H: numpy's ``minimum(H, 0)`` (``+0`` for ``-0``), the fast cells
    of it split into kernel and failure side (numpy masks as the reference), and a count of the
    non-finite Hamiltonians; :func:`fast_cells` of ``min(H, 0)`` gives the same split."""
    from march_ros.certificate import clamped_fast_cells, fast_cells

    rng = np.random.default_rng(3)
    n = 5000
    ham = rng.normal(size=n)
    ham[:10] = -0.0
    ham[10:20] = 0.0
    v = rng.normal(0.0, 2.0, size=n)
    first, inside, side, bad = clamped_fast_cells(ham, v, 0.1, 1.5)
    ref = np.minimum(ham, 0.0)
    np.testing.assert_array_equal(first, ref)
    assert np.array_equal(np.signbit(first), np.signbit(ref)) and bad == 0
    fast = ref < -0.1
    ref_inside, ref_side = int(np.count_nonzero(fast & (v >= 0))), np.flatnonzero(fast & (v < 0) & (v > -1.5))
    assert inside == ref_inside > 0 and np.array_equal(side, ref_side) and side.size > 0
    assert fast_cells(ref, v, 0.1, 1.5)[0] == inside and np.array_equal(fast_cells(ref, v, 0.1, 1.5)[1], side)
    ham[[5, 70, 900]] = [np.nan, np.inf, -np.inf]
    assert clamped_fast_cells(ham, v, 0.1, 1.5)[3] == 3
    # fast_cells compares: a NaN rate is not fast, -inf is (numpy's masks as the reference)
    rate = np.minimum(ham, 0.0)
    v[[5, 900]] = [0.5, 0.5]
    fast = rate < -0.1
    assert fast_cells(rate, v, 0.1, 1.5)[0] == int(np.count_nonzero(fast & (v >= 0)))
    assert np.array_equal(fast_cells(rate, v, 0.1, 1.5)[1], np.flatnonzero(fast & (v < 0) & (v > -1.5)))


@pytest.mark.parametrize("rk_order", [1, 3])
def test_cells_the_tube_lowers_are_marked_lowered_in_that_iteration(rk_order, monkeypatch):
    """With a halo smaller than the stencil, a check re-evaluates the crosses of the cells lowered since
    the last one, so the failure-side cells the tube lowers to the band floor must count as lowered in
    the iteration that lowers them, like the leaky ones: with RK1 the pass marks the leaky cells and
    the march marks the tube's cells after it; with RK3 the march marks them all."""
    from march_ros import dilation
    from march_ros.solvers import march as march_mod

    events = []
    leave = march_mod.BoundaryMarch.leave_tube

    def recording_leave(self, values, left, lowered, mark):
        out = leave(self, values, left, lowered, mark)
        events.append(("tube", np.setdiff1d(out, lowered)))
        return out

    class RecordingFlags(dilation.CellFlags):
        def iteration_marks(self, lowered):
            events.append(("iteration", None))
            return super().iteration_marks(lowered)

        def evaluated(self, cells):
            events.append(("iteration", None))
            super().evaluated(cells)

        def lowered(self, cells):
            events.append(("lowered", np.array(cells)))
            super().lowered(cells)

    monkeypatch.setattr(march_mod.BoundaryMarch, "leave_tube", recording_leave)
    monkeypatch.setattr(dilation, "CellFlags", RecordingFlags)
    sysm = Cruise()
    g = cruise_grid(75)
    st = replace(BASE, rk_order=rk_order, outside_cells=3)
    r = BoundaryMarch(g, sysm, st).run(sysm.failure_margin(g.mesh()))
    assert r.stop_reason == "no_leaks"
    checked = 0
    for i, (kind, cells) in enumerate(events):
        if kind != "tube" or cells.size == 0:
            continue
        # the next lowered marks come before the next iteration's tube (RK1: right after this tube; RK3:
        # after this iteration's evaluated marks) and hold the tube's cells
        kind_next, nxt = next((k2, c2) for k2, c2 in events[i + 1:] if k2 in ("lowered", "tube"))
        assert kind_next == "lowered" and np.isin(cells, nxt).all()
        checked += 1
    assert checked > 0, "the tube lowered no cell: the test checks nothing"
