"""CBF-QP against brute-force search of the control box; SafetyFilter faults -> fail-closed fallbacks."""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from march_ros.filter import FAULT_REASONS, FilterConfig, SafetyFilter, cbf_qp_filter
from march_ros.filter.qp import SLACK_TOL, CachedOsqpQp
from march_ros.problem import RefineProblem

U_MAX = 4855.95
# qpsolvers calls OSQP.solve() without raise_error; osqp 1.1 warns about its future default
pytestmark = pytest.mark.filterwarnings("ignore:The default value of raise_error")


@pytest.fixture(scope="module")
def cruise_grid():
    problem = RefineProblem.from_file("config/cruise.yaml")
    return problem.value_grid(problem.solve())


def _random_instance(rng, m, scale):
    """A constraint a.u + b >= 0 that the nominal violates but some box control satisfies."""
    lo = -scale * rng.uniform(0.5, 2.0, m)
    hi = scale * rng.uniform(0.5, 2.0, m)
    while True:
        a = rng.normal(size=m) / scale
        u_nom = rng.uniform(lo, hi) * 1.5
        best = np.where(a > 0, hi, lo)
        # b between -a.best (just feasible) and -a.u_nom (nominal just infeasible)
        lo_b, hi_b = -a @ best, -a @ np.clip(u_nom, lo, hi)
        if hi_b > lo_b + 1e-3:
            b = rng.uniform(lo_b + 0.05 * (hi_b - lo_b), hi_b)
            return u_nom, a, b, lo, hi


def _brute_force(u_nom, a, b, lo, hi, Rd, n):
    axes = [np.linspace(lo[j], hi[j], n) for j in range(len(lo))]
    U = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(lo))
    feas = U @ a + b >= 0
    cost = ((U - u_nom) ** 2 * Rd).sum(axis=1)
    cost[~feas] = np.inf
    k = int(np.argmin(cost))
    return U[k], cost[k], feas.any()


@pytest.mark.parametrize("m,n", [(1, 200001), (2, 801)])
def test_qp_matches_brute_force_search(m, n):
    rng = np.random.default_rng(10 + m)
    for trial in range(25):
        scale = [1.0, U_MAX][trial % 2]
        u_nom, a, b, lo, hi = _random_instance(rng, m, scale)
        Rd = rng.uniform(0.2, 5.0, m)
        # express the constraint as gradV.(f + g u) + gamma V with n = m + 1 states
        gradV = np.concatenate([[1.0], a])
        f = np.concatenate([[b - 0.5], np.zeros(m)])
        g = np.vstack([np.zeros((1, m)), np.eye(m)])
        V, gamma = 0.25, 2.0  # gamma V = 0.5
        u_bf, c_bf, feasible = _brute_force(u_nom, a, b, lo, hi, Rd, n)
        assert feasible
        sol = cbf_qp_filter(u_nom, V, gradV, f, g, lo, hi, gamma, R=Rd)
        cached = CachedOsqpQp(lo, hi, Rd).filter(u_nom, V, gradV, f, g, gamma)
        for s in (sol, cached):
            assert s.success and s.status == "solved", (s.status, s.detail)
            assert s.slack >= -SLACK_TOL
            assert s.slack == pytest.approx(a @ s.u + b, abs=1e-9)
            assert np.all(s.u >= lo) and np.all(s.u <= hi)
            cost = float(((s.u - u_nom) ** 2 * Rd).sum())
            # the QP optimum is no worse than any feasible grid point ...
            assert cost <= c_bf * (1 + 1e-7) + 1e-9 * scale ** 2
            # ... and the best grid point is only a grid step worse
            spacing = (hi - lo) / (n - 1)
            d = 2.0 * float(np.linalg.norm(spacing))
            gc = float(np.linalg.norm(2 * Rd * (s.u - u_nom)))
            assert c_bf - cost <= gc * d + Rd.max() * d * d + 1e-9 * scale ** 2
            if m == 1:  # in 1-D the optimum is unique on the grid line too
                assert abs(s.u[0] - u_bf[0]) <= 2 * spacing[0] + 1e-6 * scale, (s.u, u_bf)
        np.testing.assert_allclose(sol.u, cached.u, rtol=0, atol=1e-6 * scale)


def test_feasible_nominal_is_returned_unchanged_and_infeasible_gives_bang_bang():
    lo, hi = np.array([-2.0, -1.0]), np.array([3.0, 1.0])
    gradV, f, g = np.array([1.0, 0.5]), np.array([0.0, 0.0]), np.eye(2)
    sol = cbf_qp_filter([0.3, -0.2], 1.0, gradV, f, g, lo, hi, 1.0)
    assert sol.status == "inactive" and sol.success and list(sol.u) == [0.3, -0.2]
    # V = -10, gamma 1: need u0 + 0.5 u1 >= 10, but at most 3 + 0.5 = 3.5 is possible
    sol = cbf_qp_filter([0.0, 0.0], -10.0, gradV, f, g, lo, hi, 1.0)
    assert sol.status == "infeasible" and not sol.success
    assert list(sol.u) == [3.0, 1.0]
    assert sol.slack == pytest.approx(3.5 - 10.0)
    u_bf, c_bf, feasible = _brute_force(np.zeros(2), np.array([1.0, 0.5]), -10.0, lo, hi, np.ones(2), 201)
    assert not feasible
    # warm start is accepted and gives the same answer
    a = cbf_qp_filter([3.0, 0.0], 0.0, np.array([-1.0, 0.0]), f, g, lo, hi, 1.0)
    b = cbf_qp_filter([3.0, 0.0], 0.0, np.array([-1.0, 0.0]), f, g, lo, hi, 1.0, warm_start=[0.1, 0.0])
    assert a.success and b.success
    np.testing.assert_allclose(a.u, [0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(a.u, b.u, atol=1e-6)


def test_malformed_qp_inputs_name_the_argument():
    g = np.eye(1)
    with pytest.raises(ValueError, match="u_lo/u_hi"):
        cbf_qp_filter([0.0], 1.0, [1.0], [0.0], g, [1.0], [-1.0], 1.0)
    with pytest.raises(ValueError, match="u_nom"):
        cbf_qp_filter([0.0, 1.0], 1.0, [1.0], [0.0], g, [-1.0], [1.0], 1.0)
    with pytest.raises(ValueError, match="gamma"):
        cbf_qp_filter([0.0], 1.0, [1.0], [0.0], g, [-1.0], [1.0], -1.0)
    with pytest.raises(ValueError, match="R"):
        cbf_qp_filter([0.0], 1.0, [1.0], [0.0], g, [-1.0], [1.0], 1.0, R=[-1.0])
    with pytest.raises(ValueError, match="gradV"):
        cbf_qp_filter([0.0], 1.0, [float("nan")], [0.0], g, [-1.0], [1.0], 1.0)


# ------------------------------------------------------------ SafetyFilter
def test_no_grid_publishes_configured_or_midpoint_fallback(cruise_grid):
    sf = SafetyFilter(FilterConfig())
    d = sf.filter([0.0, 50.0], [4000.0], 0.0)
    assert (d.reason, d.fallback, list(d.u_safe)) == ("no_grid", True, [0.0])  # cruise bounds midpoint
    assert d.intervened and d.log and "no_grid" in d.log
    sf2 = SafetyFilter(FilterConfig(fallback_command=(-100.0,)))
    d = sf2.filter([0.0, 50.0], [4000.0], 0.0)
    assert d.reason == "no_grid" and list(d.u_safe) == [-100.0]
    assert sf2.fault_counts["no_grid"] == 1 and sf2.fallbacks == 1


def test_normal_filtering_inactive_and_active(cruise_grid):
    # the QP at the measured state (predict_state would carry the 0.01 s old state forward first)
    sf = SafetyFilter(FilterConfig(gamma=1.0, predict_state=False), cruise_grid)
    d = sf.filter([0.0, 50.0], [100.0], 0.01)
    assert (d.reason, d.fallback, d.intervened, list(d.u_safe)) == ("inactive", False, False, [100.0])
    assert d.value > 0 and d.constraint_slack >= 0
    # closing in at 5 m/s, 46 m gap, full throttle: the QP must cut the force
    d = sf.filter([5.0, 46.0], [U_MAX], 0.01)
    assert d.reason == "ok" and not d.fallback and d.intervened
    assert d.u_safe[0] < U_MAX - 1.0 and -U_MAX <= d.u_safe[0]
    assert d.constraint_slack >= -SLACK_TOL
    # brute-force check of that QP from the filter's own V, gradV, f, g
    vf = sf.value_function
    V, dV = vf.value_and_gradient(np.array([5.0, 46.0]))
    a = dV[0] / 1650.0
    b = -dV[1] * 5.0 + 1.0 * V
    u_bf, _, _ = _brute_force(np.array([U_MAX]), np.array([a]), b, np.array([-U_MAX]), np.array([U_MAX]),
                              np.ones(1), 400001)
    assert d.u_safe[0] == pytest.approx(u_bf[0], abs=0.05)
    assert d.u_safe[0] == pytest.approx(-b / a, rel=1e-6)  # active constraint: a u + b = 0


def _safest(sf, x, tie=0.0):
    vf = sf.value_function
    _, dV = vf.value_and_gradient(vf.clamp(np.asarray(x, float)))
    if abs(dV[0]) < 1e-2 * np.abs(vf._data[:, 1:]).max():
        return np.array([tie])  # flat values (clipped outside the band): no preference
    return np.array([U_MAX if dV[0] > 0 else -U_MAX])  # g = (1/m, 0)


def test_each_fault_publishes_the_fallback_with_its_reason(cruise_grid):
    # lookahead_horizon=0: the one-step "safest" control argmax gradV.g u (the lookahead is tested below)
    sf = SafetyFilter(FilterConfig(state_timeout=0.5, fallback_command=(0.0,), lookahead_horizon=0.0), cruise_grid)
    x = [5.0, 46.0]
    assert list(_safest(sf, x)) == [-U_MAX]  # closing in: brake
    cases = [
        (dict(x=x, u=[U_MAX], age=0.8), "stale_state", [-U_MAX]),
        (dict(x=x, u=[U_MAX], age=-0.8), "stale_state", [-U_MAX]),
        (dict(x=None, u=[U_MAX], age=math.inf), "stale_state", [0.0]),
        (dict(x=[25.0, 45.0], u=[U_MAX], age=0.0), "state_outside_grid", [0.0]),  # flat there
        (dict(x=[4.0, 19.0], u=[U_MAX], age=0.0), "state_outside_grid", list(_safest(sf, [4.0, 19.0]))),
        (dict(x=[float("nan"), 50.0], u=[0.0], age=0.0), "bad_input", [0.0]),
        (dict(x=[1.0, float("inf")], u=[0.0], age=0.0), "bad_input", [0.0]),
        (dict(x=x, u=[float("nan")], age=0.0), "bad_input", [-U_MAX]),
        (dict(x=x, u=None, age=0.0), "bad_input", [-U_MAX]),
        (dict(x=[1.0, 2.0, 3.0], u=[0.0], age=0.0), "bad_input", [0.0]),
        (dict(x=x, u=[0.0, 1.0], age=0.0), "bad_input", [-U_MAX]),
        (dict(x=x, u=[1e300], age=0.0), "bad_input", [-U_MAX]),  # finite, but no command: a units error
        (dict(x=[0.0, 50.0], u=[-1.7e308], age=0.0), "bad_input", [0.0]),
        (dict(x=x, u=[0.0], age=float("nan")), "bad_input", [0.0]),
        (dict(x="garbage", u=object(), age="x"), "bad_input", [0.0]),
        (dict(x=[6.0, 45.0], u=[U_MAX], age=0.0), "qp_infeasible", [-U_MAX]),  # just outside the kernel
        (dict(x=[15.0, 41.0], u=[U_MAX], age=0.0), "qp_infeasible", [0.0]),  # deep outside: flat values
    ]
    for kw, reason, u_expected in cases:
        d = sf.filter(kw["x"], kw["u"], kw["age"])
        assert d.reason == reason, (kw, d.reason, d.detail)
        assert d.fallback and d.reason in FAULT_REASONS
        assert list(d.u_safe) == u_expected, (kw, d.u_safe)
    assert sf.fault_counts["stale_state"] == 3 and sf.fault_counts["bad_input"] == 10
    assert sf.fault_counts["state_outside_grid"] == 2 and sf.fault_counts["qp_infeasible"] == 2
    assert sf.fallbacks == len(cases)
    d = sf.filter(x, [1e300], 0.0)
    assert "within 1e+06 times the largest control bound" in d.detail, d.detail
    assert sf.filter(x, [1e9], 0.0).reason == "ok"  # (below the limit: the closest command, as for any nominal)
    # the infeasible case reports the slack of the published control (< 0)
    d = sf.filter([6.0, 45.0], [U_MAX], 0.0)
    assert d.constraint_slack < -SLACK_TOL and d.qp_status == "infeasible"


def test_a_failed_osqp_answer_is_replaced_by_the_exact_one(cruise_grid):
    """A real OSQP failure (one iteration) and answers OSQP calls solved that violate the constraint (loose
    tolerances): the filter publishes the exact minimiser (reason ok, qp_status 'exact (OSQP: ...)'), the same
    control a converged OSQP gives."""
    ref = SafetyFilter(FilterConfig(), cruise_grid).filter([5.0, 46.0], [U_MAX], 0.0)
    assert ref.reason == "ok" and ref.qp_status == "solved"
    sf = SafetyFilter(FilterConfig(), cruise_grid)
    sf._active.qp._prob.update_settings(max_iter=1, polishing=False)  # a real OSQP failure
    d = sf.filter([5.0, 46.0], [U_MAX], 0.0)
    assert d.reason == "ok" and not d.fallback and d.qp_status.startswith("exact (OSQP: maximum iterations")
    np.testing.assert_allclose(d.u_safe, ref.u_safe, rtol=1e-6)
    sf = SafetyFilter(FilterConfig(), cruise_grid)
    sf._active.qp._prob.update_settings(eps_abs=0.3, eps_rel=0.3, polishing=False, max_iter=2)
    exact = 0
    for v in np.linspace(2.0, 8.0, 13):
        r = 40.0 + v * v / (2 * 2.943) + 1.5
        d = sf.filter([v, r], [U_MAX], 0.0)
        assert d.reason in ("ok", "qp_infeasible"), d
        if d.reason == "ok":
            assert d.constraint_slack >= -SLACK_TOL
            exact += d.qp_status.startswith("exact")
    assert exact > 0


def test_solver_failure_without_an_exact_answer_is_qp_failed(cruise_grid, monkeypatch):
    """When neither OSQP nor the exact path gives a verified control, the decision is qp_failed and the
    fallback is published (never the unverified answer)."""
    import march_ros.filter.qp as qp

    monkeypatch.setattr(qp, "_exact_fallback", lambda u_nom, prep, R, failed: failed)
    sf = SafetyFilter(FilterConfig(), cruise_grid)
    sf._active.qp._prob.update_settings(max_iter=1, polishing=False)
    d = sf.filter([5.0, 46.0], [U_MAX], 0.0)
    assert d.reason == "qp_failed" and d.fallback and list(d.u_safe) == [-U_MAX]
    assert "maximum iterations" in d.qp_status


def test_fault_logged_once_per_episode(cruise_grid):
    sf = SafetyFilter(FilterConfig())
    assert sf.filter([0.0, 50.0], [0.0], 0.0).log is not None
    assert sf.filter([0.0, 50.0], [0.0], 0.0).log is None
    sf.set_grid(cruise_grid)
    d = sf.filter([0.0, 50.0], [0.0], 0.0)
    assert d.reason == "inactive" and d.log and d.log.startswith("recovered") and "no_grid x2" in d.log
    assert sf.filter([0.0, 50.0], [0.0], 0.0).log is None
    logs = [sf.filter([0.0, 50.0], [0.0], 5.0).log for _ in range(3)]
    assert logs[0] and "stale_state" in logs[0] and logs[1:] == [None, None]
    d = sf.filter([0.0, 90.0], [0.0], 0.0)  # a new kind within the same episode is logged
    assert d.reason == "state_outside_grid" and d.log
    assert sf.filter([0.0, 90.0], [0.0], 0.0).log is None
    d = sf.filter([0.0, 50.0], [0.0], 0.0)
    assert d.log and "stale_state x3" in d.log and "state_outside_grid x2" in d.log
    assert sf.counters()["stale_state"] == 3 and sf.counters()["no_grid"] == 2


def test_bad_grid_is_rejected_and_the_old_one_kept(cruise_grid):
    from march_ros.grid import Grid

    sf = SafetyFilter(FilterConfig(), cruise_grid)
    good_hash = sf.problem_hash
    before = sf.filter([5.0, 46.0], [U_MAX], 0.0).u_safe.copy()

    def variant(**changes):
        vg = copy.deepcopy(cruise_grid)
        for k, v in changes.items():
            setattr(vg, k, v)
        vg.meta = dict(vg.meta, problem_hash="other") if "meta" not in changes else changes["meta"]
        return vg

    nan_values = cruise_grid.values.copy()
    nan_values[3, 3] = np.nan
    bad = [
        (variant(values=nan_values), "NaN"),
        (variant(system="quadcopter"), "ValueGrid.system"),
        (variant(control_lo=np.zeros(0)), "control_lo"),
        (variant(control_lo=np.array([10.0]), control_hi=np.array([-10.0])), "ValueGrid.control_lo"),
        (variant(control_lo=np.array([-20 * U_MAX]), control_hi=np.array([20 * U_MAX])), "ValueGrid.control_lo"),
        (variant(meta={"certified": False}), "ValueGrid.certified"),
        (variant(meta={}), "ValueGrid.certified"),
        (variant(system_params={"mass": 3300.0}), "ValueGrid.system_params_json: mass"),
        (variant(axis_names=["r", "v"]), "ValueGrid.axis_names"),
        (variant(grid=Grid(cruise_grid.grid.lo, cruise_grid.grid.hi, cruise_grid.grid.shape, [False, True])),
         "ValueGrid.periodic"),
        (variant(values=-np.abs(cruise_grid.values) - 1.0), "empty safe set"),
        (variant(system_params={"mass": -1.0}), "mass"),
        (variant(system_params={"bogus": 1.0}), "unknown parameter"),
        ("not a grid", "expected a ValueGrid"),
    ]
    for vg, msg in bad:
        with pytest.raises(ValueError, match=msg):
            sf.set_grid(vg)
        assert sf.problem_hash == good_hash
        # the same grid answers (to the warm-started OSQP's rounding: each solve starts from the last one)
        np.testing.assert_allclose(sf.filter([5.0, 46.0], [U_MAX], 0.0).u_safe, before, rtol=1e-9)
    assert sf.grid_rejections == len(bad)
    new = variant()
    new.values = cruise_grid.values - 0.5  # a smaller kernel, valid
    sf.set_grid(new)
    assert sf.problem_hash == "other"
    assert sf.value_function.value([0.0, 50.0]) == pytest.approx(
        SafetyFilter(FilterConfig(), cruise_grid).value_function.value([0.0, 50.0]) - 0.5)


def test_config_validation_names_the_field():
    cases = [
        (dict(gamma=-1.0), "gamma"),
        (dict(gamma=float("nan")), "gamma"),
        (dict(margin=-1.0), "margin"),  # would let the state leave the certified kernel
        (dict(lookahead_dt=1e-4), "lookahead_dt"),  # 3,000 planner steps on the command path
        (dict(R_diag=(0.0,)), "R_diag"),
        (dict(R_diag=(1.0, 1.0)), "R_diag"),
        (dict(fallback_command=(1e6,)), "fallback_command"),
        (dict(fallback_command=(0.0, 0.0)), "fallback_command"),
        (dict(backend="cvx"), "backend"),
        (dict(fallback_mode="pray"), "fallback_mode"),
        (dict(fallback_mode="command"), "fallback_command"),
        (dict(state_timeout=0.0), "state_timeout"),
        (dict(lookahead_horizon=-0.1), "lookahead_horizon"),
        (dict(lookahead_horizon=float("inf")), "lookahead_horizon"),
        (dict(lookahead_segments=0), "lookahead_segments"),
        (dict(lookahead_segments=2.5), "lookahead_segments"),
        (dict(lookahead_dt=0.0), "lookahead_dt"),
        (dict(hold_time=-0.01), "hold_time"),
        (dict(hold_time=2.0), "hold_time"),
        (dict(hold_time=float("nan")), "hold_time"),
        (dict(system="nosuch"), "system"),
        (dict(system_params={"mass": 0.0}), "mass"),
    ]
    for kw, field in cases:
        with pytest.raises(ValueError, match=field):
            SafetyFilter(FilterConfig(**kw))


def _dpp_scores_brute_force(vf, mass, l_fn, x0, pieces, u_first, horizon, segments, dt):
    """Independent scalar re-implementation of the planner's score for every sequence (cruise)."""
    import itertools

    seg_t = horizon / segments
    sub = int(math.ceil(seg_t / dt - 1e-9))
    h = seg_t / sub
    out = []
    firsts = [u_first] + list(pieces)
    for first in firsts:
        for rest in itertools.product(pieces, repeat=segments - 1):
            v, r = x0
            score = math.inf
            for u in (first,) + rest:
                for _ in range(sub):
                    vm, rm = v + 0.5 * h * u / mass, r - 0.5 * h * v   # midpoint rule, v' = u/m, r' = -v
                    v, r = v + h * u / mass, r - h * vm
                    score = min(score, l_fn(r))
            score = min(score, float(vf.value(np.array([v, r]))))
            out.append((score, first))
    return out


@pytest.mark.parametrize("horizon, substeps", [(None, 1), (0.6, 2)], ids=["default_0.3s", "0.6s"])
def test_lookahead_fallback_is_the_best_predicted_bang_bang_sequence(cruise_grid, horizon, substeps):
    """The lookahead fallback maximises min(min_s l(x(s)), V(x(T))) over the bang-bang sequences."""
    one = SafetyFilter(FilterConfig(fallback_command=(0.0,), lookahead_horizon=0.0), cruise_grid)
    cfg = FilterConfig(fallback_command=(0.0,)) if horizon is None else \
        FilterConfig(fallback_command=(0.0,), lookahead_horizon=horizon)
    if horizon is None:
        assert cfg.lookahead_horizon == 0.3 and cfg.lookahead_segments == 3 and cfg.lookahead_dt == 0.1
    horizon = cfg.lookahead_horizon
    la = SafetyFilter(cfg, cruise_grid)
    planner = la._active.planner
    assert planner is not None and one._active.planner is None
    # 3 pieces (lo, centre, hi) + u_first; pieces of horizon / 3 in steps of at most lookahead_dt
    assert planner.sequences == 4 * 9 and planner.substeps == substeps
    mass = float(cruise_grid.system_params.get("mass", 1650.0))
    dyn = la._active.dyn
    for x in ([6.0, 45.0], [15.0, 41.0], [25.0, 45.0], [-8.0, 58.0]):
        d1, d2 = one.filter(x, [U_MAX], 0.0), la.filter(x, [U_MAX], 0.0)
        assert d1.reason == d2.reason and d1.reason in ("qp_infeasible", "state_outside_grid")
        u_first = one.filter(x, [U_MAX], 0.0).u_safe[0]
        scores = _dpp_scores_brute_force(la.value_function, mass, lambda r: float(dyn.failure_margin([0.0, r])),
                                         x, [-U_MAX, 0.0, U_MAX], u_first, horizon, 3, 0.1)
        best = max(s for s, _ in scores)
        u, score, own = planner.plan(np.array(x, float), np.array([u_first]))
        assert score == pytest.approx(best, abs=1e-9)
        assert own == pytest.approx(max(s for s, f in scores[:9]), abs=1e-9)
        assert any(f == u[0] and s == pytest.approx(best, abs=1e-9) for s, f in scores)
        assert list(d2.u_safe) == [u[0]]
        if d2.reason == "qp_infeasible":
            assert f"lookahead {horizon} s" in d2.detail
    # closing in at 25 m/s, 45 m gap (outside the grid, values flat there): the one-step control has no
    # gradient and takes the tie command (0 N); the lookahead sees the gap shrink and brakes
    assert list(one.filter([25.0, 45.0], [U_MAX], 0.0).u_safe) == [0.0]
    assert list(la.filter([25.0, 45.0], [U_MAX], 0.0).u_safe) == [-U_MAX]
    # inside the kernel with a feasible QP the lookahead never runs: same decisions
    for x in ([0.0, 50.0], [5.0, 46.0]):
        a, b = one.filter(x, [U_MAX], 0.0), la.filter(x, [U_MAX], 0.0)
        assert a.reason == b.reason and a.reason in ("ok", "inactive")
        np.testing.assert_allclose(a.u_safe, b.u_safe, atol=1e-6)


def test_fallback_mode_command_always_publishes_the_command(cruise_grid):
    sf = SafetyFilter(FilterConfig(fallback_mode="command", fallback_command=(-500.0,)), cruise_grid)
    for x, age in (([5.0, 46.0], 9.0), ([25.0, 45.0], 0.0), ([6.0, 45.0], 0.0)):
        d = sf.filter(x, [U_MAX], age)
        assert d.fallback and list(d.u_safe) == [-500.0]


def test_qpsolvers_backend_gives_the_same_decisions(cruise_grid):
    a = SafetyFilter(FilterConfig(backend="osqp_cached"), cruise_grid)
    b = SafetyFilter(FilterConfig(backend="qpsolvers"), cruise_grid)
    rng = np.random.default_rng(5)
    n_ok = 0
    for _ in range(200):
        x = [rng.uniform(-10, 10), rng.uniform(40, 60)]
        u = [rng.uniform(-U_MAX, U_MAX)]
        da, db = a.filter(x, u, 0.0), b.filter(x, u, 0.0)
        assert da.reason == db.reason
        n_ok += da.reason == "ok"
        np.testing.assert_allclose(da.u_safe, db.u_safe, atol=1e-3)
    assert n_ok > 10


def test_quadcopter_grid_two_controls_and_periodic_axis():
    """SafetyFilter is generic: 4-D state with a periodic angle, 2 thrust controls."""
    from march_ros.grid import Grid
    from march_ros.systems import Quadcopter
    from march_ros.value_grid import ValueGrid

    dyn = Quadcopter()
    grid = Grid([0.0, -8.0, -math.pi, -10.0], [10.0, 8.0, math.pi, 10.0], [11, 9, 16, 9],
                [False, False, True, False])
    z, vz, phi, om = grid.mesh()
    # a smooth candidate CBF: room to the floor/ceiling, minus speed and tilt penalties
    values = np.minimum(z - 1.0, 9.0 - z) - 0.1 * vz ** 2 - 0.5 * (1 - np.cos(phi)) - 0.01 * om ** 2
    vg = ValueGrid(grid=grid, values=values, system="quadcopter", system_params=dict(dyn.params),
                   axis_names=list(dyn.axis_names), axis_units=list(dyn.axis_units),
                   control_lo=dyn.control_lo, control_hi=dyn.control_hi, meta={"problem_hash": "quad"})
    cfg = dict(system="quadcopter", gamma=2.0, require_certified=False)  # a hand-made candidate
    a = SafetyFilter(FilterConfig(**cfg), vg)
    b = SafetyFilter(FilterConfig(backend="qpsolvers", **cfg), vg)
    rng = np.random.default_rng(3)
    seen = {}
    T = dyn.params["T_max"]
    for _ in range(300):
        x = [rng.uniform(1.5, 8.5), rng.uniform(-3, 3), rng.uniform(-3 * math.pi, 3 * math.pi), rng.uniform(-5, 5)]
        u = [rng.uniform(-5, T + 5), rng.uniform(-5, T + 5)]  # may even violate the bounds
        da, db = a.filter(x, u, 0.0), b.filter(x, u, 0.0)
        seen[da.reason] = seen.get(da.reason, 0) + 1
        assert da.reason == db.reason and da.reason in ("ok", "inactive", "qp_infeasible")
        assert np.all(da.u_safe >= 0.0) and np.all(da.u_safe <= T)
        if da.reason == "ok":
            assert da.constraint_slack >= -SLACK_TOL
            np.testing.assert_allclose(da.u_safe, db.u_safe, atol=1e-4)
        if da.reason == "inactive":
            assert list(da.u_safe) == u
    assert seen.get("ok", 0) > 20 and seen.get("inactive", 0) > 20, seen
    # periodic angle: phi and phi + 2 pi give the same decision
    d1 = a.filter([5.0, 1.0, 0.3, 0.0], [T, 0.0], 0.0)
    d2 = a.filter([5.0, 1.0, 0.3 + 2 * math.pi, 0.0], [T, 0.0], 0.0)
    assert d1.reason == d2.reason and d1.value == pytest.approx(d2.value)
    np.testing.assert_allclose(d1.u_safe, d2.u_safe, atol=1e-6)


def test_drift_and_input_batch_matches_single_states():
    """The planner's batched model equals the per-state f, g the QP uses."""
    from march_ros.systems import make_system

    rng = np.random.default_rng(0)
    for name, n in (("cruise", 2), ("quadcopter", 4)):
        dyn = make_system(name, {})
        X = rng.uniform(-5, 5, (7, n))
        f, g = dyn.drift_and_input_batch(X)
        assert f.shape == (7, n) and g.shape == (7, n, dyn.control_dim)
        for i, x in enumerate(X):
            f1, g1 = dyn.drift_and_input(x)
            np.testing.assert_allclose(f[i], f1, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(g[i], g1, rtol=1e-12, atol=1e-12)


def test_stale_nominal_filters_the_fallback_command_never_the_nominal(cruise_grid):
    sf = SafetyFilter(FilterConfig(nominal_timeout=0.1), cruise_grid)
    # fresh nominal: passed / filtered as usual
    assert sf.filter([0.0, 50.0], [500.0], 0.0, 0.05).reason == "inactive"
    # stale nominal at a safe state: the fallback command (0 N midpoint) passes the QP unchanged
    d = sf.filter([0.0, 50.0], [U_MAX], 0.0, 0.5)
    assert (d.reason, d.fallback, list(d.u_safe), list(d.u_nominal)) == ("stale_nominal", True, [0.0], [U_MAX])
    assert d.checked and d.constraint_slack >= -SLACK_TOL and "0.500 s old" in d.log
    # closing fast near the floor: 0 N would violate the constraint, so the QP brakes
    d = sf.filter([5.0, 46.0], [U_MAX], 0.0, 0.5)
    assert d.reason == "stale_nominal" and d.u_safe[0] < 0.0 and d.u_safe[0] != U_MAX
    assert sf.fault_counts["stale_nominal"] == 2
    # no grid / no state: the blind fallback, marked unchecked (the node withholds it)
    assert not SafetyFilter(FilterConfig()).filter([0.0, 50.0], [0.0], 0.0).checked
    assert not sf.filter(None, [0.0], math.inf).checked
    assert sf.filter([5.0, 46.0], [U_MAX], 0.8).checked  # stale state: safest control from the grid
    with pytest.raises(ValueError, match="nominal_timeout"):
        FilterConfig(nominal_timeout=-1.0).validate()


def test_hold_check_on_the_kernel_edge(cruise_grid):
    """The edge start (v, r) = (10.404677, 59.784181) with the nominal at full acceleration: the continuous
    constraint passes it unchanged (V there is set by r_max, whose gradient does not see braking); the
    sampled-data condition lowers it to a control whose predicted V over the hold satisfies
    V(x(s)) >= (1 - gamma s) V(x), still satisfying the continuous constraint; a state deep inside keeps the
    nominal unchanged."""
    from march_ros.filter.value_function import ValueFunction
    from march_ros.plants.cruise import cruise_step

    x = np.array([10.404677, 59.784181])
    un = np.array([U_MAX])
    cont = SafetyFilter(FilterConfig(hold_time=0.0), cruise_grid).filter(x, un)
    assert cont.reason == "inactive" and cont.u_safe[0] == U_MAX
    held = SafetyFilter(FilterConfig(hold_time=0.03), cruise_grid).filter(x, un)
    assert held.reason == "ok" and held.qp_status == "hold_check" and held.intervened
    assert -U_MAX <= held.u_safe[0] < U_MAX and held.constraint_slack >= -SLACK_TOL
    vf = ValueFunction(cruise_grid)
    v0 = vf.value(x)
    for s in (0.015, 0.03):  # the exact plant step, the published control held for s
        assert vf.value(np.array(cruise_step(tuple(x), float(held.u_safe[0]), s, 1650.0))) >= (1 - s) * v0 - 1e-9
    # full acceleration fails the same condition (else the check would not have acted)
    assert vf.value(np.array(cruise_step(tuple(x), U_MAX, 0.03, 1650.0))) < (1 - 0.03) * v0
    deep = SafetyFilter(FilterConfig(hold_time=0.03), cruise_grid).filter(np.array([0.0, 50.0]), np.array([100.0]))
    assert deep.reason == "inactive" and deep.u_safe[0] == 100.0


def _random_qp(rng, m):
    lo = rng.uniform(-3.0, 0.0, m)
    hi = lo + rng.uniform(0.1, 4.0, m)
    a = rng.normal(size=m) * rng.choice([1e-3, 1.0, 1e3], size=m)
    a[rng.random(m) < 0.15] = 0.0
    u_nom = rng.uniform(lo - 1.0, hi + 1.0)
    best = np.where(a > 0, hi, lo)
    b = -float(a @ best) + rng.uniform(0.0, 1.0) * float(np.abs(a) @ (hi - lo))   # feasible: max slack >= 0
    r = rng.uniform(0.1, 10.0, m)
    return u_nom, a, b, lo, hi, r


def test_exact_diagonal_qp_matches_an_independent_solver():
    """The closed-form minimiser (breakpoints of the KKT path) against scipy's SLSQP from many starts, on random
    QPs with diagonal weights, nominal commands inside and outside the box, and zero coefficients."""
    from scipy.optimize import minimize

    from march_ros.filter.qp import _Box, _Prepared, exact_diagonal_qp

    rng = np.random.default_rng(7)
    for trial in range(300):
        m = int(rng.integers(1, 4))
        u_nom, a, b, lo, hi, r = _random_qp(rng, m)
        prep = _Prepared(a, b, _Box(lo, hi))
        u = exact_diagonal_qp(u_nom, prep, r)
        assert u is not None, trial
        assert np.all(u >= lo) and np.all(u <= hi) and prep.slack(u) >= -1e-9 * max(1.0, np.abs(a).sum()), trial
        cost = float(r @ (u - u_nom) ** 2)
        ref = math.inf
        for x0 in (np.clip(u_nom, lo, hi), np.where(a > 0, hi, lo), 0.5 * (lo + hi)):
            res = minimize(lambda x: float(r @ (x - u_nom) ** 2), x0, method="SLSQP", bounds=list(zip(lo, hi)),
                           constraints=[{"type": "ineq", "fun": lambda x: float(a @ x + b)}],
                           options={"ftol": 1e-14, "maxiter": 500})
            if res.success and float(a @ res.x + b) >= -1e-9 * max(1.0, np.abs(a).sum()):
                ref = min(ref, float(res.fun))
        assert cost <= ref * (1 + 1e-6) + 1e-9, (trial, cost, ref)


def test_an_osqp_failure_is_replaced_by_the_exact_minimiser(monkeypatch):
    """OSQP stopped after one iteration (its 'maximum iterations reached'): both QP paths return the exact
    minimiser, marked as such, instead of a failure."""
    import march_ros.filter.qp as qp

    rng = np.random.default_rng(3)
    u_nom, a, b, lo, hi, r = _random_qp(rng, 2)
    while qp._precheck(u_nom, qp._Prepared(a, b, qp._Box(lo, hi))) is not None:   # a QP that needs the solver
        u_nom, a, b, lo, hi, r = _random_qp(rng, 2)
    gradV, g, f = np.array([1.0]), a[None, :], np.array([b])           # a . u + b with V = 0, gamma = 0
    converged = CachedOsqpQp(lo, hi, r).filter(u_nom, 0.0, gradV, f, g, 0.0)
    assert converged.success and converged.solver_status == "solved"
    monkeypatch.setitem(qp._OSQP_SETTINGS, "max_iter", 1)
    monkeypatch.setitem(qp._OSQP_SETTINGS, "polishing", False)
    for sol in (CachedOsqpQp(lo, hi, r).filter(u_nom, 0.0, gradV, f, g, 0.0),
                cbf_qp_filter(u_nom, 0.0, gradV, f, g, lo, hi, 0.0, R=r)):
        assert sol.success and sol.status == "solved" and sol.solver_status.startswith("exact (OSQP:"), sol
        np.testing.assert_allclose(sol.u, converged.u, rtol=1e-6, atol=1e-7 * float(np.max(hi - lo)))


def test_an_empty_system_locks_onto_the_first_grids_system(cruise_grid):
    """``system`` None (the node's empty ``system``): the first accepted grid decides; a certified grid of
    another system, or of the same system with other parameters, is refused and the first one kept
    (a review saw a double-integrator grid replace the cruise one and its control bound applied)."""
    di = RefineProblem.from_dict({"system": {"name": "double_integrator"},
                                  "grid": {"lo": [-1.5, -2.0], "hi": [1.5, 2.0], "shape": [31, 31]},
                                  "nominal": {"type": "failure_margin"}})
    di_grid = di.value_grid(di.solve())
    assert di_grid.meta["certified"] is True
    sf = SafetyFilter(FilterConfig(system=None, fallback_command=(0.0,)))
    sf.set_grid(cruise_grid)
    with pytest.raises(ValueError, match="took 'cruise' from its first grid"):
        sf.set_grid(di_grid)
    heavier = copy.deepcopy(cruise_grid)
    heavier.system_params = dict(cruise_grid.system_params, mass=3300.0)
    heavier.meta = dict(heavier.meta, problem_hash="other")
    with pytest.raises(ValueError, match="mass"):
        sf.set_grid(heavier)
    assert sf.grid_rejections == 2 and sf.problem_hash == cruise_grid.meta["problem_hash"]
    # a filter that starts with the other system takes that one
    other = SafetyFilter(FilterConfig(system=None, fallback_command=(0.0,)))
    other.set_grid(di_grid)
    with pytest.raises(ValueError, match="took 'double_integrator'"):
        other.set_grid(cruise_grid)
