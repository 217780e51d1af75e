"""solver.value_cap: the solvers start from min(V_0, c); the kernel stays, the certificate is unchanged."""
from __future__ import annotations

import numpy as np
import pytest

from march_ros.certificate import failure_side_depth
from march_ros.obstacles import parse_obstacles
from march_ros.problem import RefineProblem
from march_ros.solvers import SolverSettings
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]

UNICYCLE = str(REPO_ROOT / "config" / "unicycle.yaml")
CRUISE = str(REPO_ROOT / "config" / "cruise.yaml")


def without_cap(path: str, **overrides) -> RefineProblem:
    cfg = RefineProblem.from_file(path).config
    cfg["solver"]["value_cap"] = None
    return RefineProblem(cfg).with_overrides(**overrides)


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), float("inf"), True, "0.5"])
def test_bad_caps_name_the_setting(bad):
    with pytest.raises(ValueError, match="value_cap"):
        SolverSettings(value_cap=bad).validate()


def test_no_cap_leaves_the_problem_hash_as_it_was():
    plain = without_cap(CRUISE)
    cfg = plain.config
    cfg["solver"].pop("value_cap")
    assert RefineProblem(cfg).problem_hash() == plain.problem_hash()
    assert plain.with_overrides(value_cap=2.0).problem_hash() != plain.problem_hash()


@pytest.mark.parametrize("solver", ["march", "global", "local"])
def test_cruise_kernel_is_the_same_under_a_cap(solver):
    """A cap 2.5 failure-side depths above zero keeps the kernel; one closer to zero flattens the
    boundary (like a thin band floor): still certified, the kernel only smaller."""
    plain = without_cap(CRUISE, solver=solver)
    ref = plain.solve()
    depth = failure_side_depth(plain.grid, ref.values, 3)
    capped = plain.with_overrides(value_cap=2.5 * depth).solve()
    assert capped.certificate.passed and capped.succeeded
    assert np.array_equal(capped.kernel, ref.kernel)
    assert capped.values.max() <= 2.5 * depth
    assert capped.hamiltonians <= ref.hamiltonians
    low = plain.with_overrides(value_cap=0.4 * depth).solve()
    assert low.certificate.passed and not np.any(low.kernel & ~ref.kernel)


def test_unicycle_cap_keeps_the_kernel_and_cuts_the_warm_start():
    """config/unicycle.yaml's cap (0.5) against no cap on 41x41x32: the same kernels before and after a
    box appears, far fewer Hamiltonians for the warm-started march."""
    box = parse_obstacles([{"name": "crate", "box": {"lo": [-1.0, -0.6], "hi": [-0.6, 0.2]}}])
    out = {}
    for label, problem in (("capped", RefineProblem.from_file(UNICYCLE).with_overrides(grid_shape=[41, 41, 32])),
                           ("plain", without_cap(UNICYCLE, grid_shape=[41, 41, 32]))):
        r0 = problem.solve()
        new = problem.with_obstacles(problem.obstacles() + box)
        r1 = new.solve(initial_values=np.minimum(r0.values, new.initial_values()), warm_from=r0.values,
                       warm_floor=r0.settings["band_floor"])
        assert r0.certificate.passed and r1.certificate.passed
        out[label] = (r0, r1)
    assert out["capped"][0].values.max() <= 0.5
    for i in (0, 1):
        assert np.array_equal(out["capped"][i].kernel, out["plain"][i].kernel)
    assert out["capped"][1].hamiltonians * 4 < out["plain"][1].hamiltonians
