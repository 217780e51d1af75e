"""The unicycle and obstacles: kernel against a simulation reference, warm start after an obstacle."""
from __future__ import annotations

import numpy as np
import pytest

from march_ros.obstacles import obstacle_margin, parse_obstacles
from march_ros.problem import RefineProblem
from march_ros.systems import Unicycle
from ros_harness import REPO_ROOT
from unicycle_reference import viable_by_maneuver

CONFIG = str(REPO_ROOT / "config" / "unicycle.yaml")
SHAPE = [41, 41, 32]
NEW_BOX = {"name": "crate", "box": {"lo": [-1.0, -0.6], "hi": [-0.6, 0.2]}}


@pytest.fixture(scope="module")
def refined():
    problem = RefineProblem.from_file(CONFIG).with_overrides(grid_shape=SHAPE)
    return problem, problem.solve()


def test_obstacle_margins_are_signed_distances():
    circle, box = parse_obstacles([{"circle": {"center": [1.0, 2.0], "radius": 0.5}},
                                   {"name": "b", "box": {"lo": [0.0, 0.0], "hi": [2.0, 1.0]}}])
    assert circle.name == "obstacle_0" and box.name == "b"
    np.testing.assert_allclose(circle.margin(np.array([1.0, 1.0, 4.0]), np.array([2.0, 3.0, 6.0])), [-0.5, 0.5, 4.5])
    np.testing.assert_allclose(box.margin(np.array([1.0, 3.0, 3.0, 1.0]), np.array([0.5, 0.5, 2.0, 1.5])),
                               [-0.5, 1.0, np.hypot(1.0, 1.0), 0.5])
    assert np.all(obstacle_margin([], np.zeros(3), np.zeros(3)) == np.inf)


@pytest.mark.parametrize("bad, field", [
    ([{"circle": {"center": [0, 0], "radius": -1}}], r"nominal.obstacles\[0\].circle.radius"),
    ([{"circle": {"centre": [0, 0], "radius": 1}}], r"nominal.obstacles\[0\].circle: unknown key"),
    ([{"box": {"lo": [1, 0], "hi": [0, 1]}}], r"nominal.obstacles\[0\].box: need lo < hi"),
    ([{"box": {"lo": [0, 0], "hi": [1, 1]}, "circle": {"center": [0, 0], "radius": 1}}], r"exactly one"),
    ([{"name": "a", "box": {"lo": [0, 0], "hi": [1, 1]}}, {"name": "a", "circle": {"center": [0, 0], "radius": 1}}],
     r"unique"),
    ("pillar", r"nominal.obstacles: give a list"),
])
def test_bad_obstacles_name_the_field(bad, field):
    cfg = RefineProblem.from_file(CONFIG).config
    cfg["nominal"]["obstacles"] = bad
    with pytest.raises(ValueError, match=field):
        RefineProblem.from_dict(cfg)


def test_unicycle_parameters_are_checked():
    with pytest.raises(ValueError, match="v_min"):
        Unicycle(v_min=0.0)
    assert Unicycle().turn_radius == pytest.approx(0.1 / 2.84)


def test_kernel_states_are_viable_by_simulation(refined):
    """Every sampled kernel state (or one a cell away) has a clear maneuver ending on a clear
    tightest circle; states deeper than two cells outside the kernel mostly have none."""
    problem, r = refined
    assert r.certificate.passed and r.stop_reason == "no_leaks"
    grid, sysm, obstacles = problem.grid, problem.dynamics, problem.obstacles()
    kernel = r.values >= 0
    rng = np.random.default_rng(3)
    cells = np.argwhere(kernel)
    pick = cells[rng.choice(len(cells), 500, replace=False)]
    axes = grid.axes
    states = np.stack([axes[d][pick[:, d]] for d in range(3)], axis=1)
    ok = viable_by_maneuver(sysm, obstacles, states)
    h = np.array([axes[d][1] - axes[d][0] for d in range(3)])
    for i in np.flatnonzero(~ok):  # one cell away along each axis (the grid's own resolution)
        near = states[i] + np.array([s * h for s in np.vstack([np.eye(3), -np.eye(3)])])
        ok[i] = viable_by_maneuver(sysm, obstacles, near).any()
    assert ok.all(), f"{int((~ok).sum())} of 500 kernel states have no safe maneuver: {states[~ok][:5]}"
    # outside: free states (l > 0) at least two cells from the kernel
    from scipy import ndimage

    far = ~ndimage.binary_dilation(kernel, iterations=2) & (problem.initial_values() > 0)
    out = np.argwhere(far)
    assert len(out) > 100
    pick = out[rng.choice(len(out), min(500, len(out)), replace=False)]
    states = np.stack([axes[d][pick[:, d]] for d in range(3)], axis=1)
    viable_outside = viable_by_maneuver(sysm, obstacles, states)
    assert viable_outside.mean() < 0.05, f"{viable_outside.mean():.1%} of far-outside states are viable"


def test_warm_start_after_an_obstacle_matches_a_march_from_l(refined):
    problem, r0 = refined
    new = problem.with_obstacles(problem.obstacles() + parse_obstacles([NEW_BOX]))
    start = np.minimum(r0.values, new.initial_values())
    warm = new.solve(initial_values=start, warm_from=r0.values, warm_floor=r0.settings["band_floor"])
    cold = new.solve()
    glob = new.with_overrides(solver="global").solve(initial_values=start)
    for res in (warm, cold, glob):
        assert res.succeeded and res.certificate.passed, res.certificate.reasons()
    assert np.array_equal(warm.kernel, cold.kernel)
    assert abs(glob.kernel_cells - warm.kernel_cells) <= 0.002 * warm.kernel_cells
    assert warm.kernel_cells < r0.kernel_cells
    assert warm.hamiltonians < cold.hamiltonians and warm.hamiltonians * 10 < glob.hamiltonians
    # the warm start's first active set is only the cells near the new obstacle
    assert warm.iterations[0].active_cells < 0.5 * cold.iterations[0].active_cells


def test_the_full_grid_after_a_box_is_viable_by_simulation():
    """config/unicycle.yaml at its own 101x101x64 (value cap 0.5): the grid warm-started after the box,
    certified incrementally by the refiner's certifier, against the extremal-maneuver reference."""
    from scipy import ndimage

    problem = RefineProblem.from_file(CONFIG)
    assert list(problem.grid.shape) == [101, 101, 64] and problem.settings.value_cap == 0.5
    cert = problem.certifier()
    r0 = problem.solve(certifier=cert)
    new = problem.with_obstacles(problem.obstacles() + parse_obstacles([NEW_BOX]))
    r1 = new.solve(initial_values=np.minimum(r0.values, new.initial_values()), warm_from=r0.values,
                   warm_floor=r0.settings["band_floor"], certifier=cert)
    assert r0.certificate.passed and r1.certificate.passed and r1.stop_reason == "no_leaks"
    assert 0 < cert.evaluated < r1.certificate.band_cells // 2  # incremental
    assert r1.certificate == new.certify(r1.values, r1.settings["band_floor"])  # the full one
    axes = new.grid.axes
    rng = np.random.default_rng(3)
    cells = np.argwhere(r1.kernel)
    pick = cells[rng.choice(len(cells), 500, replace=False)]
    states = np.stack([axes[d][pick[:, d]] for d in range(3)], axis=1)
    ok = viable_by_maneuver(new.dynamics, new.obstacles(), states)
    h = np.array([axes[d][1] - axes[d][0] for d in range(3)])
    for i in np.flatnonzero(~ok):
        near = states[i] + np.array([s * h for s in np.vstack([np.eye(3), -np.eye(3)])])
        ok[i] = viable_by_maneuver(new.dynamics, new.obstacles(), near).any()
    assert ok.all(), f"{int((~ok).sum())} of 500 kernel states have no safe maneuver"
    far = ~ndimage.binary_dilation(r1.kernel, iterations=2) & (new.initial_values() > 0)
    out = np.argwhere(far)
    pick = out[rng.choice(len(out), 500, replace=False)]
    states = np.stack([axes[d][pick[:, d]] for d in range(3)], axis=1)
    assert viable_by_maneuver(new.dynamics, new.obstacles(), states).mean() < 0.05
