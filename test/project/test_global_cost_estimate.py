"""bench/global_cost_estimate.py: the estimate's arithmetic, and one measured step on a small grid."""
import importlib.util
import os

import pytest

_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "bench", "global_cost_estimate.py")
_spec = importlib.util.spec_from_file_location("global_cost_estimate", _PATH)
gce = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(gce)


def test_high_uses_the_finest_reference_and_low_extrapolates_linearly_in_dt():
    step = {"dt": 0.25, "step_hamiltonians": 100, "step_wall": 0.5}
    coarse = {"dt": 1.0, "sim_time": 10.0}
    fine = {"dt": 0.5, "sim_time": 8.0}
    est = gce.estimate(step, [fine, coarse])  # any order
    assert est["high"] == {"steps": 32.0, "hamiltonians": 3200.0, "wall": 16.0}   # 8 / 0.25
    assert est["low"]["steps"] == pytest.approx(28.0)                             # T(0.25) = 7
    assert set(gce.estimate(step, [coarse])) == {"high"}
    falling = {"dt": 0.5, "sim_time": 2.0}  # T(0.25) would be -2: no low estimate
    assert set(gce.estimate(step, [falling, coarse])) == {"high"}


def test_the_cruise_global_run_matches_its_measured_parts():
    from march_ros.problem import RefineProblem

    base = RefineProblem.from_file("config/cruise.yaml")
    full = gce.run_to_end(base.with_overrides(grid_shape=[31, 31]))
    step = gce.measure_steps(base.with_overrides(grid_shape=[31, 31]), timed_steps=2)
    assert step["cells"] == 961 and step["steps_timed"] == 2 and step["dt"] == pytest.approx(full["dt"])
    assert full["stop_reason"] == "converged" and full["sim_time"] == pytest.approx(full["steps"] * full["dt"],
                                                                                   rel=0.05)
    # the same grid as its own reference: the high estimate is its own step count (the last step is the check)
    est = gce.estimate(step, [full])["high"]
    assert est["steps"] == pytest.approx(full["steps"] - 1, rel=1e-9)
