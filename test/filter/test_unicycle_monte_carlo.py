"""Monte Carlo: 1000 unicycle starts in the kernel, an obstacle appears mid-run, in-process, the real filter.

config/unicycle.yaml on a 41x41x32 grid (walls and the pillar). Four obstacles (two boxes, two circles, drawn
at random inside the walls) each get a grid refined warm-started from the base grid, as the refiner does
(``V0 = min(V, l_new)``). 250 starts per obstacle: random states of the base kernel (V >= margin) and random
goals; the goal-seeking nominal ignores every obstacle. The obstacle appears after 1 s, and the filter swaps
to its grid at once. Starts whose state at that moment lies outside the new kernel cannot be saved by any
controller; they are counted, and every other start must never collide. Without the filter many collide.
"""
from __future__ import annotations

import numpy as np
import pytest

from march_ros.filter.safety_filter import hold_time_for
from march_ros.filter.simulate_unicycle import simulate_unicycle_parallel
from march_ros.filter.value_function import ValueFunction
from march_ros.obstacles import parse_obstacles
from march_ros.problem import RefineProblem
from ros_harness import REPO_ROOT

CONFIG = str(REPO_ROOT / "config" / "unicycle.yaml")
SHAPE = [41, 41, 32]
PER_OBSTACLE = 250
STEPS, DT, SWITCH = 250, 0.02, 50           # 5 s at 50 Hz, the obstacle appears at 1 s
MARGIN = 0.05                               # the filter's margin on this coarse grid (as in the DDS tests)
#: the DDS loop's hold: the plant's 0.5 s watchdog + 3 periods (hold_time_for). 0.06 s (3 periods) measured the
#: same: 0 collisions, least margin 0.0312 m against 0.0276 m
FILTER = {"system": "unicycle", "margin": MARGIN, "hold_time": hold_time_for(0.5, 1.0 / DT)}


def _obstacles(rng) -> list[dict]:
    out = []
    for k in range(4):
        cx, cy = (float(v) for v in rng.uniform(-1.3, 1.3, 2))
        if k % 2 == 0:
            hx, hy = (float(v) for v in rng.uniform(0.1, 0.25, 2))
            out.append({"name": f"box{k}", "box": {"lo": [cx - hx, cy - hy], "hi": [cx + hx, cy + hy]}})
        else:
            out.append({"name": f"disc{k}", "circle": {"center": [cx, cy], "radius": float(rng.uniform(0.1, 0.25))}})
    return out


@pytest.fixture(scope="module")
def scenarios(tmp_path_factory):
    folder = tmp_path_factory.mktemp("unicycle_mc")
    problem = RefineProblem.from_file(CONFIG).with_overrides(grid_shape=SHAPE)
    base = problem.solve()
    assert base.certificate.passed
    vg0 = problem.value_grid(base)
    p0 = str(folder / "base.npz")
    vg0.save(p0)
    rng = np.random.default_rng(21)
    out = []
    for i, obs in enumerate(_obstacles(rng)):
        new = problem.with_obstacles(problem.obstacles() + parse_obstacles([obs]))
        res = new.solve(initial_values=np.minimum(base.values, new.initial_values()), warm_from=base.values,
                        warm_floor=base.settings["band_floor"])
        assert res.certificate.passed, obs
        path = str(folder / f"obstacle{i}.npz")
        new.value_grid(res).save(path)
        out.append((obs, path))
    return vg0, p0, out


def test_obstacles_appearing_mid_run_no_collision_from_a_savable_state(scenarios):
    vg0, p0, cases = scenarios
    vf = ValueFunction(vg0)
    rng = np.random.default_rng(22)
    totals = {"starts": 0, "outside": 0, "collided": 0, "collided_outside": 0, "unfiltered": 0}
    reasons: dict[str, int] = {}
    for obs, path in cases:
        x = np.column_stack([rng.uniform(-2.0, 2.0, 20 * PER_OBSTACLE), rng.uniform(-2.0, 2.0, 20 * PER_OBSTACLE),
                             rng.uniform(-np.pi, np.pi, 20 * PER_OBSTACLE)])
        starts = x[vf.value(x) >= MARGIN][:PER_OBSTACLE]
        assert len(starts) == PER_OBSTACLE
        goals = rng.uniform(-1.8, 1.8, (PER_OBSTACLE, 2))
        on = simulate_unicycle_parallel(p0, path, CONFIG, obs, starts, goals, STEPS, DT, SWITCH, FILTER)
        off = simulate_unicycle_parallel(p0, path, CONFIG, obs, starts, goals, STEPS, DT, SWITCH, FILTER,
                                         use_filter=False)
        savable = ~on["outside_at_switch"]
        totals["starts"] += len(starts)
        totals["outside"] += int((~savable).sum())
        totals["collided"] += int((on["collided"] & savable).sum())
        totals["collided_outside"] += int((on["collided"] & ~savable).sum())
        totals["unfiltered"] += int(off["collided"].sum())
        for k, v in on["reasons"].items():
            reasons[k] = reasons.get(k, 0) + v
        print(f"\n{obs}: outside the new kernel at the switch {int((~savable).sum())}, collisions from savable "
              f"states {int((on['collided'] & savable).sum())}, least margin of those "
              f"{on['min_margin'][savable].min():.4f} m; without the filter {int(off['collided'].sum())}")
    print(f"\ntotal {totals}; filter decisions {reasons}")
    assert totals["starts"] == 4 * PER_OBSTACLE
    assert totals["collided"] == 0, totals
    assert totals["unfiltered"] > totals["starts"] // 10, totals     # the nominal really drives into things
    assert totals["outside"] < totals["starts"] // 4, totals         # most starts are savable at the switch
