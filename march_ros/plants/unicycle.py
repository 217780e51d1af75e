"""The unicycle plant without ROS: the exact step, the Dubins car's watchdog action, the collision margin.

Used by the ``unicycle_plant`` node (march_ros/nodes/unicycle_plant.py) and the in-process simulations.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["unicycle_step", "watchdog_action", "UnicycleModel"]


def unicycle_step(x, u, dt: float) -> tuple[float, float, float]:
    """Exact step of the unicycle over ``dt`` under constant ``u = (v, omega)``; theta wrapped to [-pi, pi)."""
    px, py, th = float(x[0]), float(x[1]), float(x[2])
    v, w = float(u[0]), float(u[1])
    if abs(w * dt) < 1e-9:  # straight line (second-order term of the arc kept)
        c, s = math.cos(th + 0.5 * w * dt), math.sin(th + 0.5 * w * dt)
        px, py = px + v * dt * c, py + v * dt * s
    else:
        th1 = th + w * dt
        px += v / w * (math.sin(th1) - math.sin(th))
        py -= v / w * (math.cos(th1) - math.cos(th))
    th = (th + w * dt + math.pi) % (2.0 * math.pi) - math.pi
    return px, py, th


def watchdog_action(system, turn: float = 1.0) -> tuple[float, float]:
    """The Dubins car's safe action: least forward speed, full turn rate (the tightest circle)."""
    return float(system.params["v_min"]), float(math.copysign(system.params["omega_max"], turn))


class UnicycleModel:
    """The ROS-free part of the plant: the system and obstacles of a problem file, clipping, the margin."""

    def __init__(self, config: str = "unicycle.yaml", extra_obstacles=()):
        from march_ros.problem import RefineProblem

        problem = RefineProblem.from_file(RefineProblem.resolve_path(config))
        if problem.dynamics.name != "unicycle":
            raise ValueError(f"parameter config: {config} is a {problem.dynamics.name!r} problem; "
                             "the unicycle plant needs system.name unicycle")
        self.problem = problem
        self.system = problem.dynamics
        from march_ros.obstacles import parse_obstacles

        self.obstacles = problem.obstacles() + parse_obstacles(list(extra_obstacles), field="extra_obstacles")
        self.u_lo = np.asarray(self.system.control_lo, dtype=float)
        self.u_hi = np.asarray(self.system.control_hi, dtype=float)

    def clip(self, u) -> tuple[list[float], bool]:
        """``u`` clipped to the control bounds, and whether anything was clipped."""
        uc = [min(max(float(v), lo), hi) for v, lo, hi in zip(u, self.u_lo, self.u_hi)]
        return uc, uc != [float(v) for v in u]

    def margin(self, x) -> float:
        """``min(distance to the walls, signed distance to the obstacles)`` at state ``x`` (< 0: collision)."""
        from march_ros.obstacles import obstacle_margin

        walls = float(self.system.failure_margin(np.asarray(x, dtype=float)))
        obs = float(obstacle_margin(self.obstacles, np.array(float(x[0])), np.array(float(x[1]))))
        return min(walls, obs)
