"""Quadcopter Monte Carlo: random starts inside the refined kernel, in-process, the real SafetyFilter code.

Grid: the march of config/quadcopter_neural.yaml (neural candidate) on a
21x17x31x17 grid (module fixture, ~10 s). Plant: the RK4 step of
march_ros/nodes/quadcopter_plant.py at 100 Hz; nominal: the aggressive
0 m / 10 m height law of march_ros/nodes/quadcopter_nominal.py with a random
phase of its target schedule per start. Starts are drawn cell-wise: a grid
cell whose 16 corner values are all >= MARGIN, jittered uniformly inside it.

Measured finding (see test_full_kernel_...): on this coarse grid the kernel
also contains inverted / fast-spinning states (|phi| near pi, |omega| > 5)
where the grid V is not a valid CBF: even the best bounded control makes V
drop at several units/s, the QP is infeasible and the fail-closed fallback
(bang-bang on the grid gradient) cannot recover; about 1-2 % of those starts
leave 1 <= z <= 9. Restricted to the upright part of the kernel
(|phi| <= 0.8 rad, |omega| <= 3 rad/s) the filter keeps every start safe.
"""
from __future__ import annotations

import numpy as np
import pytest

from march_ros.filter.simulate_quadcopter import (sample_kernel_cells, simulate_quadcopter_filtered_parallel,
                                                  simulate_quadcopter_unfiltered)
from march_ros.filter.value_function import ValueFunction
from march_ros.problem import RefineProblem

GRID_SHAPE = [21, 17, 31, 17]
N_STARTS = 1000
STEPS = 250          # 2.5 s at 100 Hz
DT = 0.01
MARGIN = 0.1
UPRIGHT = ([None, None, -0.8, -3.0], [None, None, 0.8, 3.0])


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    problem = RefineProblem.from_file("config/quadcopter_neural.yaml").with_overrides(grid_shape=GRID_SHAPE)
    vg = problem.value_grid(problem.solve())
    assert vg.system == "quadcopter" and list(vg.grid.shape) == GRID_SHAPE
    path = str(tmp_path_factory.mktemp("mc_quad") / "quadcopter.npz")
    vg.save(path)
    return vg, path


def test_cell_sampling_stays_inside_the_kernel(grid):
    vg, _ = grid
    s = sample_kernel_cells(vg, 2000, seed=3, margin=MARGIN, region=UPRIGHT)
    assert s.shape == (2000, 4)
    v = ValueFunction(vg).value(s)
    assert v.min() >= MARGIN - 1e-9          # multilinear interpolation of corners all >= MARGIN
    assert np.all(np.abs(s[:, 2]) <= 0.8 + 1e-9) and np.all(np.abs(s[:, 3]) <= 3.0 + 1e-9)
    with pytest.raises(ValueError, match="margin"):
        sample_kernel_cells(vg, 10, margin=1e3)


def test_monte_carlo_filter_keeps_every_upright_start_safe(grid):
    vg, path = grid
    starts = sample_kernel_cells(vg, N_STARTS, seed=1, margin=MARGIN, region=UPRIGHT)
    phases = np.random.default_rng(2).uniform(0.0, 8.0, N_STARTS)
    off = simulate_quadcopter_unfiltered(vg, starts, phases, STEPS, DT)
    on = simulate_quadcopter_filtered_parallel(path, starts, phases, STEPS, DT, {"gamma": 1.0}, workers=2)
    print(f"\nquadcopter Monte Carlo (upright kernel) {N_STARTS} starts x {STEPS} steps: violations without "
          f"filter {off['violating_starts']}, with filter {on['violating_starts']}; filtered z in "
          f"[{on['min_z'].min():.4f}, {on['max_z'].max():.4f}]; decisions {on['reasons']}")
    assert off["violating_starts"] > N_STARTS // 2       # the nominal law is really unsafe
    assert on["violating_starts"] == 0, starts[np.flatnonzero(on["violating"])[:5]]
    assert on["min_z"].min() >= 1.0 and on["max_z"].max() <= 9.0
    assert on["reasons"].get("ok", 0) > 0               # the QP really had to act
    assert on["steps"] == N_STARTS * STEPS


def test_full_kernel_measures_the_coarse_grid_limit(grid):
    """Starts from the whole kernel (inverted states included): the filter removes almost all violations
    but not all on this grid (documented limitation above); the numbers are asserted, not hidden."""
    vg, path = grid
    n = 200
    starts = sample_kernel_cells(vg, n, seed=5, margin=MARGIN)
    phases = np.random.default_rng(6).uniform(0.0, 8.0, n)
    off = simulate_quadcopter_unfiltered(vg, starts, phases, STEPS, DT)
    on = simulate_quadcopter_filtered_parallel(path, starts, phases, STEPS, DT, {"gamma": 1.0}, workers=2)
    bad = np.flatnonzero(on["violating"])
    print(f"\nquadcopter Monte Carlo (full kernel) {n} starts: violations without filter "
          f"{off['violating_starts']}, with filter {on['violating_starts']}; failing starts "
          f"{np.round(starts[bad], 2).tolist()}")
    assert off["violating_starts"] > 0.9 * n
    assert on["violating_starts"] <= 0.05 * n
    # every failure is outside the upright region where the test above proves 0 violations
    up = (np.abs(starts[bad, 2]) <= 0.8) & (np.abs(starts[bad, 3]) <= 3.0)
    assert not up.any(), starts[bad[up]]
