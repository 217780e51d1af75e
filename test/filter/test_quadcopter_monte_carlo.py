"""Quadcopter Monte Carlo: random starts inside the refined kernel, in-process, the real SafetyFilter code.

Grid: the march of config/quadcopter_neural.yaml (neural candidate) on a
21x17x31x17 grid (module fixture, ~30 s). Plant: the RK4 step of
march_ros/plants/quadcopter.py at 100 Hz; nominal: the aggressive
0 m / 10 m height law of march_ros/nominal_controllers/quadcopter.py with a random
phase of its target schedule per start. Starts are drawn cell-wise: a grid
cell whose 16 corner values are all >= MARGIN, jittered uniformly inside it.

Whole kernel (inverted and spinning states included; README "quadcopter
safety"): with the one-step fallback argmax_u gradV.g u some inverted,
fast-climbing starts were lost (the refined V there gives an infeasible QP and
a gradient that says "cut the thrust" instead of "flip"); those starts are
viable in continuous time. The lookahead fallback (SafetyFilter default) keeps
every start here; the 1000-start runs of both fallbacks are
bench/quadcopter_monte_carlo.py.
"""
from __future__ import annotations

import numpy as np
import pytest

from march_ros.filter.simulate_quadcopter import (sample_kernel_cells, simulate_quadcopter_filtered_parallel,
                                                  simulate_quadcopter_unfiltered)
from march_ros.filter.value_function import ValueFunction
from march_ros.problem import RefineProblem

GRID_SHAPE = [21, 17, 31, 17]
N_STARTS = 500      # upright starts (was 1000: > 60 s on the shared 2 cores; 1000+ in the bench)
N_WHOLE = 400        # whole-kernel starts in the test suite (1000+ in bench/quadcopter_monte_carlo.py)
N_HARD = 120         # inverted, climbing starts for the one-step vs lookahead comparison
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


def _with_and_without_filter(grid, label: str, n: int, seed: int, region=None):
    """``n`` kernel starts (seed ``seed``), each driven by the nominal with and without the filter; prints the
    counts and returns (starts, unfiltered, filtered)."""
    vg, path = grid
    starts = sample_kernel_cells(vg, n, seed=seed, margin=MARGIN, region=region)
    phases = np.random.default_rng(seed + 1).uniform(0.0, 8.0, n)
    off = simulate_quadcopter_unfiltered(vg, starts, phases, STEPS, DT)
    on = simulate_quadcopter_filtered_parallel(path, starts, phases, STEPS, DT, {"gamma": 1.0}, workers=2)
    print(f"\nquadcopter Monte Carlo ({label}) {n} starts x {STEPS} steps: violations without filter "
          f"{off['violating_starts']}, with filter {on['violating_starts']}; filtered z in "
          f"[{on['min_z'].min():.4f}, {on['max_z'].max():.4f}]; decisions {on['reasons']}")
    return starts, off, on


def test_monte_carlo_filter_keeps_every_upright_start_safe(grid):
    starts, off, on = _with_and_without_filter(grid, "upright kernel", N_STARTS, 1, UPRIGHT)
    assert off["violating_starts"] > N_STARTS // 2       # the nominal law is really unsafe
    assert on["violating_starts"] == 0, starts[np.flatnonzero(on["violating"])[:5]]
    assert on["min_z"].min() >= 1.0 and on["max_z"].max() <= 9.0
    assert on["reasons"].get("ok", 0) > 0               # the QP really had to act
    assert on["steps"] == N_STARTS * STEPS


def test_whole_kernel_monte_carlo_no_violation_with_the_lookahead_fallback(grid):
    """Starts from the WHOLE kernel (inverted and spinning states included): 0 violations.

    The >= 1000-start version of this run (and the one-step fallback beside it) is
    bench/quadcopter_monte_carlo.py; numbers in the README."""
    starts, off, on = _with_and_without_filter(grid, "whole kernel", N_WHOLE, 5)
    assert off["violating_starts"] > 0.9 * N_WHOLE
    inverted = np.abs(starts[:, 2]) >= 2.0
    assert inverted.sum() > 0.1 * N_WHOLE                 # the sample really holds inverted states
    assert on["reasons"].get("qp_infeasible", 0) > 0      # and the fallback really had to act
    assert on["violating_starts"] == 0, np.round(starts[np.flatnonzero(on["violating"])[:5]], 3).tolist()
    assert on["min_z"].min() >= 1.0 and on["max_z"].max() <= 9.0


def test_one_step_fallback_loses_inverted_climbing_starts_that_the_lookahead_keeps(grid):
    """Inverted while climbing fast (where the README's analysis found the failures): the one-step
    fallback argmax_u gradV.g u (lookahead_horizon 0) cuts the thrust instead of flipping and lets
    some starts leave 1 <= z <= 9; the lookahead fallback keeps all of them (so both tests can fail)."""
    vg, path = grid
    region = ([None, 4.0, 1.8, None], [None, None, None, None])
    starts = sample_kernel_cells(vg, N_HARD, seed=7, margin=MARGIN, region=region)
    phases = np.random.default_rng(8).uniform(0.0, 8.0, N_HARD)
    one = simulate_quadcopter_filtered_parallel(path, starts, phases, STEPS, DT,
                                                {"gamma": 1.0, "lookahead_horizon": 0.0}, workers=2)
    la = simulate_quadcopter_filtered_parallel(path, starts, phases, STEPS, DT, {"gamma": 1.0}, workers=2)
    print(f"\ninverted climbing starts {N_HARD}: violations one-step fallback {one['violating_starts']}, "
          f"lookahead {la['violating_starts']}; decisions {la['reasons']}")
    assert one["violating_starts"] > 0
    assert la["violating_starts"] == 0, np.round(starts[np.flatnonzero(la["violating"])[:5]], 3).tolist()


def test_fallback_flips_an_inverted_climbing_state(grid):
    """Inverted (phi 2.8 rad), climbing at 4.56 m/s, V about 1.7: no bounded thrust keeps
    dV/dt >= -gamma V, and the fallback commands full torque to flip. The lookahead plans it; the
    one-step control argmax gradV . g u agrees here because the march refines the values above its
    starting band too (frozen there, they pointed the gradient at cutting the thrust)."""
    from march_ros.filter import FilterConfig, SafetyFilter

    vg, _ = grid
    x = [4.85, 4.56, 2.8, 0.11]
    u_nom = [18.39375, 18.39375]
    one = SafetyFilter(FilterConfig(system="quadcopter", lookahead_horizon=0.0), vg).filter(x, u_nom, 0.0)
    la = SafetyFilter(FilterConfig(system="quadcopter"), vg).filter(x, u_nom, 0.0)
    assert one.reason == la.reason == "qp_infeasible"
    t_max = float(vg.control_hi[0])
    assert abs(la.u_safe[1] - la.u_safe[0]) == pytest.approx(t_max)   # full torque: flip
    assert abs(one.u_safe[1] - one.u_safe[0]) == pytest.approx(t_max)
    assert "lookahead" in la.detail
