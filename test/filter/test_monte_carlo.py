"""Monte Carlo: 1000 starts from the whole served kernel, in-process, the real SafetyFilter code.

Plant: the exact step of march_ros/plants/cruise.py (the cruise_plant node's) at 100 Hz; nominal:
the aggressive law of march_ros/nominal_controllers/cruise.py (the nominal_controller
node's) with a random phase of its 35 m / 65 m target schedule per start.
With the filter no start may leave 40 <= r <= 60; without it many must (else
the test would not show anything).

The starts are every grid node on the kernel's edge (V >= 0 next to V < 0),
300 random states of the boundary layer 0 <= V <= 0.3 and uniform random
states of the rest of the kernel. The sampled-data test runs them with the
command applied one plant period late (the DDS loop's latency) and asserts that
no trajectory leaves the exact kernel (a state outside it is lost whatever the
controller does next); the same starts with the continuous-time constraint
alone (hold_time 0) lose some.
"""
from __future__ import annotations

import numpy as np
import pytest

from march_ros.filter.simulate import (kernel_edge_starts, sample_kernel_starts, simulate_filtered_parallel,
                                      simulate_unfiltered)
from march_ros.filter.value_function import ValueFunction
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


def _whole_kernel_starts(vg) -> tuple[np.ndarray, int]:
    edge = kernel_edge_starts(vg)
    rng = np.random.default_rng(11)
    x = rng.uniform(vg.grid.lo, vg.grid.hi, size=(400_000, vg.grid.ndim))
    val = ValueFunction(vg).value(x)
    layer = x[(val >= 0.0) & (val <= 0.3)][:300]
    inner = sample_kernel_starts(vg, N_STARTS - len(edge) - len(layer), seed=7)
    return np.vstack([edge, layer, inner]), len(edge)


def test_sampled_data_whole_kernel_with_its_edge(grid):
    """hold_time 0.03 s (3 periods) and 0.23 s (the node's default) with a one-period command delay: no start
    of the served kernel, its edge nodes included, ever leaves the exact kernel; with hold_time 0 some do."""
    vg, path, dyn = grid
    starts, n_edge = _whole_kernel_starts(vg)
    assert len(starts) == N_STARTS and n_edge > 50
    assert cruise_exact_kernel(dyn, starts[:, 0], starts[:, 1]).all()  # the served kernel is inside the exact one
    phases = np.random.default_rng(12).uniform(0.0, 8.0, N_STARTS)
    held = simulate_filtered_parallel(path, starts, phases, STEPS, DT, {"gamma": 1.0, "hold_time": 0.03},
                                      workers=2, delay_steps=1)
    cont = simulate_filtered_parallel(path, starts, phases, STEPS, DT, {"gamma": 1.0, "hold_time": 0.0},
                                      workers=2, delay_steps=1)
    # the node's default, which covers a stall up to the plant's command_timeout (test_loop_stall.py)
    long_hold = simulate_filtered_parallel(path, starts, phases, STEPS, DT, {"gamma": 1.0, "hold_time": 0.23},
                                           workers=2, delay_steps=1)
    print(f"\n{N_STARTS} starts ({n_edge} edge nodes) x {STEPS} steps, command one period late: "
          f"hold_time 0.03: left the exact kernel {held['left_kernel_starts']}, violations "
          f"{held['violating_starts']}, min r {held['min_r'].min():.4f}, max r {held['max_r'].max():.4f}, "
          f"decisions {held['reasons']}; hold_time 0: left {cont['left_kernel_starts']} "
          f"(starts {np.flatnonzero(cont['left_kernel']).tolist()[:10]}), violations {cont['violating_starts']}; "
          f"hold_time 0.23: left {long_hold['left_kernel_starts']}, violations {long_hold['violating_starts']}, "
          f"min r {long_hold['min_r'].min():.4f}, decisions {long_hold['reasons']}")
    for res in (held, long_hold):
        assert res["left_kernel_starts"] == 0 and res["violating_starts"] == 0
        assert res["min_r"].min() >= 40.0 and res["max_r"].max() <= 60.0
        assert set(res["reasons"]) <= {"ok", "inactive", "qp_infeasible"}, res["reasons"]
    assert cont["left_kernel_starts"] > 0   # the continuous-time constraint alone is not enough
