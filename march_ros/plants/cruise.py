"""The cruise plant without ROS: the exact step of the double integrator and the watchdog's brake.

Used by the ``cruise_plant`` node (march_ros/nodes/cruise_plant.py) and the in-process simulations.
"""
from __future__ import annotations

import numpy as np

__all__ = ["PLANT_DEFAULTS", "cruise_step", "cruise_step_batch", "brake_command"]

PLANT_DEFAULTS = {"mass": 1650.0, "u_max": 4855.95, "r_min": 40.0, "r_max": 60.0}


def cruise_step(x, u: float, dt: float, mass: float = 1650.0) -> tuple[float, float]:
    """Exact step of ``v' = u/m, r' = -v`` over ``dt`` with constant ``u``."""
    a = u / mass
    v, r = float(x[0]), float(x[1])
    return v + a * dt, r - v * dt - 0.5 * a * dt * dt


def cruise_step_batch(x: np.ndarray, u: np.ndarray, dt: float, mass: float = 1650.0) -> np.ndarray:
    """Vectorised :func:`cruise_step` for states (k, 2) and controls (k,)."""
    a = np.asarray(u, dtype=float) / mass
    v, r = x[:, 0], x[:, 1]
    return np.column_stack([v + a * dt, r - v * dt - 0.5 * a * dt * dt])


def brake_command(v: float, dt: float, mass: float = 1650.0, u_brake: float = 4855.95) -> float:
    """The watchdog's brake: ``-clip(mass v / dt, -u_brake, u_brake)``, reaching ``v = 0`` without overshoot."""
    return -min(max(mass * float(v) / dt, -u_brake), u_brake)
