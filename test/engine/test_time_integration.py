"""The march's compiled RK1 step against the generic TVD-RK path."""
import numpy as np
import pytest

from march_ros import BoundaryMarch, Cruise, Grid, SolverSettings
from march_ros.time_integration import cfl_time_step, euler_update_leaky, local_time_steps, tvd_rk_update


@pytest.mark.parametrize("threaded", [False, True])
@pytest.mark.parametrize("local", [False, True])
def test_euler_update_leaky_is_the_order_1_update(local, threaded, monkeypatch):
    """Both builds (threaded: by blocks, several of them here) give the generic order-1 update."""
    import march_ros.time_integration as ti

    monkeypatch.setattr(ti, "EULER_PARALLEL_MIN_CELLS", 1 if threaded else 10**9)
    rng = np.random.default_rng(5)
    n = 3 * ti._EULER_BLOCK + 500 if threaded else 500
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
