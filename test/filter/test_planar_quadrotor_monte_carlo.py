"""Planar-quadrotor (6-D) Monte Carlo: random starts inside the refined kernel, in-process, the real
SafetyFilter code (march_ros/filter/simulate_planar_quadrotor.py).

Grid: config/planar_quadrotor.yaml on 9^6 (the ``planar_quadrotor_9`` fixture of test/conftest.py). Plant: the RK4 step of
march_ros/plants/planar_quadrotor.py at 100 Hz for 2.5 s; nominal: the aggressive corner-to-corner
law of march_ros/nominal_controllers/planar_quadrotor.py (targets outside the box) with a random
phase per start. Starts are drawn cell-wise: a grid cell whose 64 corner values are all >= MARGIN,
jittered inside it (inverted and spinning states included). A violation is the state leaving the
box x in [-4, 4], z in [1, 9] at any step.
"""
from __future__ import annotations

import numpy as np
import pytest

from march_ros.filter.simulate_planar_quadrotor import (simulate_planar_quadrotor_filtered,
                                                        simulate_planar_quadrotor_unfiltered)
from march_ros.filter.simulate_quadcopter import sample_kernel_cells
from march_ros.filter.value_function import ValueFunction

N = 9
N_STARTS = 40
STEPS = 250
DT = 0.01
MARGIN = 0.1


@pytest.fixture(scope="module")
def grid(planar_quadrotor_9):
    _, result, vg = planar_quadrotor_9
    assert result.certificate.passed and vg.system == "planar_quadrotor" and list(vg.grid.shape) == [N] * 6
    return vg


def test_no_violation_from_kernel_starts_with_the_filter(grid):
    starts = sample_kernel_cells(grid, N_STARTS, seed=11, margin=MARGIN)
    assert starts.shape == (N_STARTS, 6)
    assert ValueFunction(grid).value(starts).min() >= MARGIN - 1e-9
    phases = np.random.default_rng(11).uniform(0.0, 8.0, N_STARTS)
    bare = simulate_planar_quadrotor_unfiltered(grid, starts, phases, STEPS, DT)
    filtered = simulate_planar_quadrotor_filtered(grid, starts, phases, STEPS, DT)
    print("without filter", bare["violating_starts"], "with", filtered["violating_starts"], filtered["reasons"],
          "min margin", float(filtered["min_margin"].min()))
    assert bare["violating_starts"] >= 0.9 * N_STARTS   # the nominal law leaves the box
    assert filtered["violating_starts"] == 0
    assert filtered["min_margin"].min() >= 0.0
