"""SafetyFilter.predicted_state: a late state carried to the present with the controls the filter returned.

On the cruise double integrator the midpoint rule is exact for a constant control, so the prediction
must equal the plant's exact step (march_ros/plants/cruise.py) over each stretch, to rounding. Where the
controls since the state are not all known, there is no prediction (None) and the filter uses the
measured state.
"""
from __future__ import annotations

import numpy as np
import pytest

from march_ros.filter.safety_filter import FilterConfig, SafetyFilter
from march_ros.plants.cruise import cruise_step
from march_ros.problem import RefineProblem

X0 = (2.0, 50.0)


@pytest.fixture(scope="module")
def grid():
    problem = RefineProblem.from_file("config/cruise.yaml").with_overrides(grid_shape=[41, 41])
    return problem.value_grid(problem.solve())


def _two_controls(grid, **cfg):
    sf = SafetyFilter(FilterConfig(**cfg), grid)
    u1 = float(sf.filter(np.array(X0), np.array([-1000.0]), 0.0, now=10.0).u_safe[0])    # returned at 10.0
    u2 = float(sf.filter(np.array(X0), np.array([800.0]), 0.0, now=10.03).u_safe[0])     # returned at 10.03
    assert u1 != u2
    return sf, u1, u2


def test_the_prediction_replays_the_returned_controls_from_their_times(grid):
    sf, u1, u2 = _two_controls(grid, hold_time=0.0)
    dyn = grid.rebuild_system()
    got = sf.predicted_state(dyn, np.array(X0), 0.08, 10.08)          # measured at 10.0
    np.testing.assert_allclose(got, cruise_step(cruise_step(X0, u1, 0.03), u2, 0.05), rtol=0, atol=1e-9)
    got = sf.predicted_state(dyn, np.array(X0), 0.05, 10.07)          # measured at 10.02: u1, then u2
    np.testing.assert_allclose(got, cruise_step(cruise_step(X0, u1, 0.01), u2, 0.04), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(sf.predicted_state(dyn, np.array(X0), 0.0, 10.08), X0)   # no age


def test_controls_that_are_not_known_give_no_prediction(grid):
    dyn = grid.rebuild_system()
    sf, _, _ = _two_controls(grid, hold_time=0.0)
    assert sf.predicted_state(dyn, np.array(X0), 0.09, 10.08) is None   # measured before the first control
    fresh = SafetyFilter(FilterConfig(hold_time=0.0), grid)
    np.testing.assert_array_equal(fresh.predicted_state(dyn, np.array(X0), 0.05, 1.0), X0)  # none returned
    # the last control drives the plant for at most hold_time, then the plant's watchdog acts
    sf, _, _ = _two_controls(grid, hold_time=0.1)
    assert sf.predicted_state(dyn, np.array(X0), 0.05, 10.12) is not None
    assert sf.predicted_state(dyn, np.array(X0), 0.05, 10.14) is None
    # nothing published (no grid and no fallback_command: the node withholds the unchecked fallback)
    sf = SafetyFilter(FilterConfig(hold_time=0.1))
    d = sf.filter(np.array(X0), np.array([0.0]), 0.0, now=5.0)
    assert not d.checked
    sf.set_grid(grid)
    sf.filter(np.array(X0), np.array([0.0]), 0.0, now=5.02)
    assert sf.predicted_state(dyn, np.array(X0), 0.03, 5.04) is None    # 5.01 .. 5.02: unknown
    assert sf.predicted_state(dyn, np.array(X0), 0.01, 5.04) is not None


def test_a_published_blind_fallback_is_what_the_prediction_replays(grid):
    """With fallback_command set, the node publishes the unchecked fallback (here: no grid yet)."""
    sf = SafetyFilter(FilterConfig(hold_time=0.1, fallback_command=(-2000.0,)))
    assert not sf.filter(np.array(X0), np.array([3000.0]), 0.0, now=1.0).checked
    got = sf.predicted_state(grid.rebuild_system(), np.array(X0), 0.05, 1.05)
    np.testing.assert_allclose(got, cruise_step(X0, -2000.0, 0.05), rtol=0, atol=1e-9)


def test_the_cost_does_not_grow_with_the_command_rate(grid):
    """1000 controls over 0.5 s (a 2 kHz trigger): one midpoint step per 0.01 s, 2 model calls each."""
    class Counting:
        def __init__(self, dyn):
            self.dyn, self.calls = dyn, 0

        def drift_and_input(self, x):
            self.calls += 1
            return self.dyn.drift_and_input(x)

    sf = SafetyFilter(FilterConfig(hold_time=0.2, state_timeout=0.6), grid)
    for k in range(1000):
        sf.filter(np.array(X0), np.array([(-1.0) ** k * 500.0]), 0.0, now=k * 5e-4)
    dyn = Counting(grid.rebuild_system())
    got = sf.predicted_state(dyn, np.array(X0), 0.49, 0.4995)
    assert got is not None and dyn.calls == 2 * 49


def test_the_filter_works_from_the_prediction_and_only_with_predict_state(grid):
    """The decision's value is V at the predicted state (the measured one with predict_state false)."""
    from march_ros.filter.value_function import ValueFunction

    vf = ValueFunction(grid)
    x0 = np.array([3.0, 52.0])
    for predict in (True, False):
        sf = SafetyFilter(FilterConfig(hold_time=0.3, predict_state=predict), grid)
        u = float(sf.filter(x0, np.array([500.0]), 0.0, now=0.0).u_safe[0])
        d = sf.filter(x0, np.array([500.0]), 0.2, now=0.2)
        x_used = cruise_step(tuple(x0), u, 0.2) if predict else tuple(x0)
        assert d.value == pytest.approx(float(vf.value(np.array(x_used))), abs=1e-12)


def test_a_predicted_state_outside_the_grid_is_a_fault_not_a_guess(grid):
    sf = SafetyFilter(FilterConfig(hold_time=0.5), grid)
    x0 = np.array([19.0, 21.0])                    # closing fast at the grid's low r edge
    sf.filter(x0, np.array([4000.0]), 0.0, now=0.0)
    d = sf.filter(x0, np.array([4000.0]), 0.4, now=0.4)
    assert d.reason == "state_outside_grid" and d.fallback
    assert "carried 0.400 s to the present" in d.detail


def test_a_clock_that_goes_back_or_a_bad_now_does_not_break_the_filter(grid):
    sf, _, _ = _two_controls(grid, hold_time=0.1)
    d = sf.filter(np.array(X0), np.array([0.0]), 0.02, now=3.0)     # back from 10.03: the record is dropped
    assert d.reason in ("inactive", "ok") and len(sf._returned) == 1
    d = sf.filter(np.array(X0), np.array([0.0]), 0.02, now="soon")  # not a time: no prediction, no raise
    assert d.reason in ("inactive", "ok")


def test_predict_state_must_be_a_bool():
    with pytest.raises(ValueError, match="^predict_state: must be true or false"):
        FilterConfig(predict_state="yes").validate()
