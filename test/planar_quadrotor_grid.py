"""The refined planar-quadrotor grid the 6-D safety tests share: config/planar_quadrotor.yaml on a
coarse grid, V_0 lifted from config/quadcopter.yaml refined on the same (z, v_z, phi, omega) axes."""
from __future__ import annotations

from pathlib import Path

from march_ros.problem import RefineProblem

REPO_ROOT = Path(__file__).resolve().parents[1]
CONFIG = REPO_ROOT / "config" / "planar_quadrotor.yaml"
QUAD_CONFIG = REPO_ROOT / "config" / "quadcopter.yaml"


def planar_problem(folder: Path, n: int) -> RefineProblem:
    """config/planar_quadrotor.yaml on n^6, its 4-D V4 refined on n^4 and saved in ``folder``."""
    quad = RefineProblem.from_file(str(QUAD_CONFIG)).with_overrides(grid_shape=[n] * 4)
    r4 = quad.solve()
    assert r4.certificate.passed
    path = str(folder / f"quadcopter_{n}.npz")
    quad.value_grid(r4).save(path)
    cfg = RefineProblem.from_file(str(CONFIG)).config
    cfg["grid"]["shape"] = [n] * 6
    cfg["nominal"]["path"] = path
    return RefineProblem.from_dict(cfg)


def refined_planar_grid(folder: Path, n: int):
    """(problem, result, value grid) of the march of :func:`planar_problem`."""
    problem = planar_problem(folder, n)
    result = problem.solve()
    return problem, result, problem.value_grid(result)
