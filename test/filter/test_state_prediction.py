"""SafetyFilter.predicted_state: a late state carried to the present with the controls the filter returned.

On the cruise double integrator the midpoint rule is exact for a constant control, so the prediction
must equal the plant's exact step (march_ros/plants/cruise.py) over each stretch, to rounding.
"""
from __future__ import annotations

import numpy as np
import pytest

from march_ros.filter.safety_filter import FilterConfig, SafetyFilter
from march_ros.plants.cruise import cruise_step
from march_ros.problem import RefineProblem


@pytest.fixture(scope="module")
def grid():
    problem = RefineProblem.from_file("config/cruise.yaml").with_overrides(grid_shape=[41, 41])
    return problem.value_grid(problem.solve())


def test_the_prediction_replays_the_returned_controls_from_their_times(grid):
    sf = SafetyFilter(FilterConfig(hold_time=0.0), grid)
    dyn = grid.rebuild_system()
    x0 = (2.0, 50.0)
    d1 = sf.filter(np.array(x0), np.array([-1000.0]), 0.0, now=10.0)      # returned at t = 10.0
    d2 = sf.filter(np.array(x0), np.array([800.0]), 0.0, now=10.03)       # returned at t = 10.03
    u1, u2 = float(d1.u_safe[0]), float(d2.u_safe[0])
    assert u1 != u2
    # a state measured at 9.99 (before any control was returned: the earliest stands for the plant's)
    got = sf.predicted_state(dyn, np.array(x0), 0.09, 10.08)
    want = cruise_step(cruise_step(cruise_step(x0, u1, 0.01), u1, 0.03), u2, 0.05)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    # no age, or no control returned yet: the measured state
    np.testing.assert_array_equal(sf.predicted_state(dyn, np.array(x0), 0.0, 10.08), x0)
    fresh = SafetyFilter(FilterConfig(hold_time=0.0), grid)
    np.testing.assert_array_equal(fresh.predicted_state(dyn, np.array(x0), 0.05, 1.0), x0)


def test_the_filter_works_from_the_prediction_and_only_with_predict_state(grid):
    """The decision's value is V at the predicted state (the measured one with predict_state false)."""
    from march_ros.filter.value_function import ValueFunction

    vf = ValueFunction(grid)
    x0 = np.array([3.0, 52.0])
    for predict in (True, False):
        sf = SafetyFilter(FilterConfig(hold_time=0.0, predict_state=predict), grid)
        u = float(sf.filter(x0, np.array([500.0]), 0.0, now=0.0).u_safe[0])
        d = sf.filter(x0, np.array([500.0]), 0.2, now=0.2)
        x_used = cruise_step(tuple(x0), u, 0.2) if predict else tuple(x0)
        assert d.value == pytest.approx(float(vf.value(np.array(x_used))), abs=1e-12)


def test_a_predicted_state_outside_the_grid_is_a_fault_not_a_guess(grid):
    sf = SafetyFilter(FilterConfig(hold_time=0.0), grid)
    x0 = np.array([19.0, 21.0])                    # closing fast at the grid's low r edge
    sf.filter(x0, np.array([4000.0]), 0.0, now=0.0)
    d = sf.filter(x0, np.array([4000.0]), 0.4, now=0.4)
    assert d.reason == "state_outside_grid" and d.fallback


def test_predict_state_must_be_a_bool():
    with pytest.raises(ValueError, match="^predict_state: must be true or false"):
        FilterConfig(predict_state="yes").validate()
