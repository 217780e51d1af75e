"""The goal-seeking unicycle law that ignores obstacles (the unsafe nominal of the ground-robot loop).

Turn toward the goal at ``k_heading`` times the bearing error (bounded by ``max_turn_rate``) and drive on at
``speed``. No ROS; the node ``unicycle_nominal`` (march_ros/nodes/unicycle_nominal.py) publishes it and the
in-process simulations call it.
"""
from __future__ import annotations

import math

__all__ = ["goal_seeking_control"]


def goal_seeking_control(state, goal, speed: float = 0.22, k_heading: float = 1.5,
                         max_turn_rate: float = 0.4) -> tuple[float, float]:
    """``(v, omega)`` that turns state ``(x, y, theta)`` toward ``goal = (x_g, y_g)`` and drives on."""
    e = math.atan2(goal[1] - state[1], goal[0] - state[0]) - state[2]
    e = (e + math.pi) % (2.0 * math.pi) - math.pi
    return float(speed), float(min(max(k_heading * e, -max_turn_rate), max_turn_rate))
