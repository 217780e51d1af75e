"""The march from the shipped leaky neural candidate (nominal.type mlp)."""
import numpy as np

from march_ros.neural.source import mlp_values_on_grid
from march_ros.problem import RefineProblem


def test_march_from_neural_candidate_is_certified_and_inside_the_candidate():
    p = RefineProblem.from_file("config/quadcopter_neural.yaml").with_overrides(grid_shape=[15, 13, 21, 13])
    v0 = p.initial_values()
    h = mlp_values_on_grid(p.grid, p.resolve_path(p.nominal["path"]))
    l = p.dynamics.failure_margin(p.grid.mesh())
    assert np.array_equal(v0 >= 0, (h >= 0) & (l >= 0))  # L = {h < 0} joined with the failure set
    r = p.solve()
    assert r.stop_reason == "no_leaks" and r.certificate.leaky_cells == 0
    k = r.kernel
    assert 0 < k.sum() < (v0 >= 0).sum()  # the candidate leaks: the march removes cells
    assert not np.any(k & (v0 < 0))  # and never adds any
