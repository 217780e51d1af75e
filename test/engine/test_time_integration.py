"""The march's compiled RK1 step against the generic TVD-RK path."""
import numpy as np
import pytest

from march_ros import BoundaryMarch, Cruise, Grid, SolverSettings
from march_ros.time_integration import cfl_time_step, euler_update_leaky, local_time_steps, tvd_rk_update


@pytest.mark.parametrize("threaded", [False, True])
@pytest.mark.parametrize("local", [False, True])
def test_euler_update_leaky_is_the_order_1_update(local, threaded, monkeypatch):
    """Both builds (by blocks, several of them here, in turn or on threads) give the generic order-1 update."""
    import march_ros.time_integration as ti

    monkeypatch.setattr(ti, "EULER_PARALLEL_MIN_CELLS", 1 if threaded else 10**9)
    rng = np.random.default_rng(5)
    n = 3 * ti._EULER_BLOCK + 500
    v = rng.normal(size=n)
    cells = np.unique(rng.integers(0, n, size=2 * n // 5))
    ham = rng.normal(size=cells.size)
    rate = rng.uniform(0.0, 3.0, size=cells.size)
    rate[:5] = 0.0
    tol = 1e-3
    leaky = ham < -tol
    ref = v.copy()
    step = local_time_steps(0.75, rate[leaky], 0.4) if local else cfl_time_step(0.75, rate.max(), 0.4)
    tvd_rk_update(ref, cells[leaky], None, step, 1, first_rate=ham[leaky])
    got = v.copy()
    qm, gained, dt = euler_update_leaky(got, cells, ham, rate, tol, 0.75, 0.4, local)
    np.testing.assert_array_equal(qm, cells[leaky])
    np.testing.assert_array_equal(got, ref)
    assert gained == int((ref[cells] >= 0).sum() - (v[cells] >= 0).sum())
    assert dt == float(np.min(step))


@pytest.mark.parametrize("time_step", ["uniform", "local"])
def test_march_rk1_step_matches_the_generic_rk_step(time_step):
    """On a real cruise evaluation the compiled RK1 step and the generic TVD-RK step (order 1) agree exactly."""
    sysm = Cruise()
    g = Grid([-20, 20], [20, 80], [41, 41])
    l = sysm.failure_margin(g.mesh())
    st = SolverSettings(scheme="weno5", rk_order=1, eps=10.5, band_below=3.0, tol=1e-3, time_step=time_step)
    march = BoundaryMarch(g, sysm, st)
    v = l.reshape(-1).copy()
    q = np.flatnonzero(st.in_band(v))
    ev = march.evaluator.evaluate(v, q)
    w = v.copy()
    qm_a, gained_a, dt_a, later = march._rk_step(v, q, ev)
    qm_b, gained_b, dt_b = euler_update_leaky(w, q, ev.hamiltonian, ev.cfl_rate, st.tol, st.cfl, st.max_dt,
                                              time_step == "local")
    assert qm_a.size > 0 and later == 0
    np.testing.assert_array_equal(qm_a, qm_b)
    np.testing.assert_array_equal(v, w)
    assert gained_a == gained_b and dt_a == dt_b


@pytest.mark.parametrize("per_cell", [False, True])
def test_euler_update_all_is_the_whole_grid_order_1_update(per_cell):
    """The global solver's fused RK1 pass: the values of tvd_rk_update (order 1, whole grid), the kernel
    mask brought up to date, whether it changed and its count; kernel_update alone for the other orders."""
    from march_ros.time_integration import euler_update_all, kernel_update

    rng = np.random.default_rng(9)
    n = 2000
    v = rng.normal(size=n)
    rate = np.minimum(rng.normal(size=n), 0.0)
    dt = rng.uniform(0.01, 0.5, size=n) if per_cell else 0.3
    ref = v.copy()
    cells = np.arange(n, dtype=np.int64)
    tvd_rk_update(ref, cells, None, dt, 1, first_rate=rate, whole_grid=True)
    got = v.copy()
    kernel = v >= 0
    changed, count = euler_update_all(got, rate, dt, kernel)
    np.testing.assert_array_equal(got, ref)
    np.testing.assert_array_equal(kernel, ref >= 0)
    assert changed and count == int(np.count_nonzero(ref >= 0)) and count < int(np.count_nonzero(v >= 0))
    assert euler_update_all(got, np.zeros(n), dt, kernel) == (False, count)  # nothing moves
    mask = np.zeros(n, dtype=bool)
    assert kernel_update(ref, mask) == (True, count) and np.array_equal(mask, ref >= 0)
    assert kernel_update(ref, mask) == (False, count)


@pytest.mark.parametrize("threaded", [False, True])
@pytest.mark.parametrize("lowered", [False, True])
def test_euler_update_leaky_writes_the_marks_of_cell_flags(lowered, threaded, monkeypatch):
    """With ``marks`` the pass writes exactly what CellFlags.evaluated(cells) and .lowered(leaky) write,
    in either build, over several blocks and an epoch fold."""
    import march_ros.time_integration as ti
    from march_ros.dilation import CellFlags

    monkeypatch.setattr(ti, "EULER_PARALLEL_MIN_CELLS", 1 if threaded else 10**9)
    grid = Grid([0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [23, 19, 31])
    rng = np.random.default_rng(11)
    fused, ref = CellFlags(grid, 3, epoch=3), CellFlags(grid, 3, epoch=3)
    v_a = rng.normal(size=grid.size)
    v_b = v_a.copy()
    for _ in range(5):  # past the epoch: the fold runs in both
        cells = np.unique(rng.integers(0, grid.size, size=grid.size // 2))
        ham = rng.normal(size=cells.size)
        rate = rng.uniform(0.5, 2.0, size=cells.size)
        qm, gained, dt = euler_update_leaky(v_a, cells, ham, rate, 1e-3, 0.5, None, False,
                                            marks=fused.iteration_marks(lowered))
        qm_b, gained_b, dt_b = euler_update_leaky(v_b, cells, ham, rate, 1e-3, 0.5, None, False)
        ref.evaluated(cells)
        if lowered:
            ref.lowered(qm_b)
        np.testing.assert_array_equal(qm, qm_b)
        assert (gained, dt) == (gained_b, dt_b)
        for name in ("flags", "last_eval", "last_low"):
            np.testing.assert_array_equal(getattr(fused, name), getattr(ref, name), err_msg=name)
        assert fused.stamp == ref.stamp
    np.testing.assert_array_equal(v_a, v_b)
    assert (fused.flags != 0).any()


@pytest.mark.parametrize("threaded", [False, True])
def test_a_non_finite_hamiltonian_writes_nothing_and_calls_back(threaded, monkeypatch):
    """A NaN or infinite Hamiltonian is never read as "not leaky": no value and no mark is written,
    the callback is called (and raises), else a ValueError names the first such cell."""
    import march_ros.time_integration as ti
    from march_ros.dilation import CellFlags

    monkeypatch.setattr(ti, "EULER_PARALLEL_MIN_CELLS", 1 if threaded else 10**9)
    grid = Grid([0.0, 0.0], [1.0, 1.0], [101, 97])
    flags = CellFlags(grid, 3)
    cells = np.arange(0, grid.size, 2)
    ham = np.full(cells.size, -1.0)
    v = np.ones(grid.size)
    for bad in (np.nan, np.inf, -np.inf):
        h = ham.copy()
        h[-7] = bad
        seen = []

        def callback(hh, cc):
            seen.append(int(cc[int(np.flatnonzero(~np.isfinite(hh))[0])]))
            raise RuntimeError("named")

        with pytest.raises(RuntimeError, match="named"):
            euler_update_leaky(v, cells, h, np.ones(cells.size), 1e-3, 0.5, None, False,
                               marks=flags.iteration_marks(True), non_finite=callback)
        assert seen == [int(cells[-7])]
        with pytest.raises(ValueError, match=rf"1 non-finite Hamiltonians \(first at cell {cells[-7]}\)"):
            euler_update_leaky(v, cells, h, np.ones(cells.size), 1e-3, 0.5, None, False)
        assert (v == 1.0).all() and not flags.flags.any() and not flags.last_eval.any()
