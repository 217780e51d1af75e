"""Monte Carlo: 1000 random starts inside the refined kernel, in-process, the real SafetyFilter code.

Plant: the exact step of march_ros/nodes/cruise_plant.py at 100 Hz; nominal:
the aggressive law of march_ros/nodes/nominal_controller.py (imported pure
function) with a random phase of its 35 m / 65 m target schedule per start.
With the filter no start may leave 40 <= r <= 60; without it many must (else
the test would not show anything).
"""
from __future__ import annotations

import numpy as np
import pytest

from march_ros.filter.simulate import sample_kernel_starts, simulate_filtered_parallel, simulate_unfiltered
from march_ros.problem import RefineProblem
from march_ros.systems import cruise_exact_kernel

N_STARTS = 1000
STEPS = 300          # 3 s at 100 Hz
DT = 0.01


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    problem = RefineProblem.from_file("config/cruise.yaml")
    vg = problem.value_grid(problem.solve())
    path = str(tmp_path_factory.mktemp("mc") / "cruise.npz")
    vg.save(path)
    return vg, path, problem.dynamics


def test_monte_carlo_filter_keeps_every_start_safe(grid):
    vg, path, dyn = grid
    starts = sample_kernel_starts(vg, N_STARTS, seed=7)
    assert len(starts) == N_STARTS
    inside_exact = cruise_exact_kernel(dyn, starts[:, 0], starts[:, 1])
    phases = np.random.default_rng(8).uniform(0.0, 8.0, N_STARTS)

    off = simulate_unfiltered(starts, phases, STEPS, DT)
    on = simulate_filtered_parallel(path, starts, phases, STEPS, DT, {"gamma": 1.0}, workers=2)
    print(f"\nMonte Carlo {N_STARTS} starts x {STEPS} steps: starts outside the exact kernel "
          f"{int((~inside_exact).sum())}; violations without filter {off['violating_starts']}, "
          f"with filter {on['violating_starts']}; filtered min r {on['min_r'].min():.4f}, "
          f"max r {on['max_r'].max():.4f}; decisions {on['reasons']}")
    assert off["violating_starts"] > N_STARTS // 4       # the nominal law is really unsafe
    assert on["violating_starts"] == 0, np.flatnonzero(on["violating"])[:10]
    assert on["min_r"].min() >= 40.0 and on["max_r"].max() <= 60.0
    assert on["reasons"].get("ok", 0) > 0               # the QP really had to act
    faults = {k: v for k, v in on["reasons"].items() if k not in ("ok", "inactive", "qp_infeasible")}
    assert not faults, faults                            # only boundary round-off may be infeasible
    assert on["steps"] == N_STARTS * STEPS
