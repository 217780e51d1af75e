"""Unicycle ground robot (a Dubins-like car), state (x, y, theta).

``x' = v cos(theta)``, ``y' = v sin(theta)``, ``theta' = omega`` with the forward
speed ``v_min <= v <= v_max`` (``v_min > 0``: it cannot stop, so it must keep
turning to stay safe and the kernel is not the free space) and the turn rate
``|omega| <= omega_max``. ``theta`` is periodic. The defaults are a TurtleBot3
Burger's limits (0.22 m/s, 2.84 rad/s) with a least forward speed of 0.1 m/s.

The failure set is leaving the workspace walls ``[x_lo, x_hi] x [y_lo, y_hi]``;
obstacles (circles and boxes in the plane) come with the problem's nominal
(``nominal.type: obstacles``, :mod:`march_ros.obstacles`).
"""
from __future__ import annotations

import math

import numpy as np

from ..dynamics import ControlAffineDynamics, jit_cell

__all__ = ["Unicycle", "unicycle_cell"]


class Unicycle(ControlAffineDynamics):
    """Planar robot with a bounded forward speed (bounded away from zero) and turn rate."""

    name = "unicycle"
    axis_names = ("x", "y", "theta")
    axis_units = ("m", "m", "rad")
    periodic_axes = (2,)
    control_names = ("v", "omega")
    default_params = {"v_min": 0.1, "v_max": 0.22, "omega_max": 2.84,
                      "x_lo": -2.0, "x_hi": 2.0, "y_lo": -2.0, "y_hi": 2.0}

    def validate(self) -> None:
        p = self.params
        if not 0 < p["v_min"] <= p["v_max"]:
            raise ValueError("system 'unicycle': need 0 < v_min <= v_max (a forward speed bounded away from zero)")
        if p["omega_max"] <= 0:
            raise ValueError("system 'unicycle': parameter 'omega_max' must be > 0")
        if not (p["x_lo"] < p["x_hi"] and p["y_lo"] < p["y_hi"]):
            raise ValueError("system 'unicycle': need x_lo < x_hi and y_lo < y_hi (the workspace walls)")
        super().validate()

    @property
    def control_lo(self):
        return np.array([self.params["v_min"], -self.params["omega_max"]])

    @property
    def control_hi(self):
        return np.array([self.params["v_max"], self.params["omega_max"]])

    def f(self, x):
        zero = 0.0 * x[0]
        return [zero, zero, zero]

    def g(self, x):
        theta = x[2]
        return [[np.cos(theta), 0.0], [np.sin(theta), 0.0], [0.0, 1.0]]

    def failure_margin(self, x):
        """``l(x)``: distance to the nearest workspace wall (negative outside)."""
        p = self.params
        px, py = x[0], x[1]
        return np.minimum(np.minimum(px - p["x_lo"], p["x_hi"] - px), np.minimum(py - p["y_lo"], p["y_hi"] - py))

    @property
    def turn_radius(self) -> float:
        """Radius of the tightest circle the robot can drive (``v_min / omega_max``)."""
        return self.params["v_min"] / self.params["omega_max"]


def _unicycle_cell(x, p, f, g, k):
    """:meth:`Unicycle.f`, :meth:`Unicycle.g` at one state, in the same arithmetic."""
    zero = 0.0 * x[0]
    f[0] = zero
    f[1] = zero
    f[2] = zero
    g[0, 0] = math.cos(x[2])
    g[0, 1] = 0.0
    g[1, 0] = math.sin(x[2])
    g[1, 1] = 0.0
    g[2, 0] = 0.0
    g[2, 1] = 1.0


unicycle_cell = jit_cell(_unicycle_cell)
Unicycle.cell_function = unicycle_cell
