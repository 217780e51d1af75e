"""Active cruise control (thesis section 5.1), state (v, r).

``v`` is the relative velocity (positive = closing in on the lead car), ``r``
the distance; ``v' = u / m``, ``r' = -v`` with ``|u| <= u_max``.
"""
from __future__ import annotations

import numpy as np

from ..dynamics import ControlAffineDynamics, jit_cell

__all__ = ["Cruise", "cruise_exact_kernel", "cruise_cell"]


class Cruise(ControlAffineDynamics):
    """Double integrator of the gap to a lead car with bounded force."""

    name = "cruise"
    axis_names = ("v", "r")
    axis_units = ("m/s", "m")
    periodic_axes = ()
    control_names = ("u",)
    default_params = {"mass": 1650.0, "u_max": 4855.95, "r_min": 40.0, "r_max": 60.0}

    def validate(self) -> None:
        p = self.params
        if p["mass"] <= 0:
            raise ValueError("system 'cruise': parameter 'mass' must be > 0")
        if p["u_max"] <= 0:
            raise ValueError("system 'cruise': parameter 'u_max' must be > 0")
        if not p["r_min"] < p["r_max"]:
            raise ValueError("system 'cruise': need r_min < r_max")
        super().validate()

    @property
    def control_lo(self):
        return np.array([-self.params["u_max"]])

    @property
    def control_hi(self):
        return np.array([self.params["u_max"]])

    def cell_parameters(self) -> np.ndarray:
        """What :func:`cruise_cell` reads: ``1 / mass``."""
        return np.array([1.0 / self.params["mass"]])

    def f(self, x):
        v, _ = x
        return [0.0 * v, -v]

    def g(self, x):
        return [[1.0 / self.params["mass"]], [0.0]]

    def failure_margin(self, x):
        """``l(x)`` = signed distance to the failure set ``r < r_min or r > r_max``."""
        _, r = x
        return np.minimum(r - self.params["r_min"], self.params["r_max"] - r)


def _cruise_cell(x, p, f, g, k):
    """:meth:`Cruise.f`, :meth:`Cruise.g` at one state, in the same arithmetic."""
    f[0] = 0.0 * x[0]
    f[1] = -x[0]
    g[0, 0] = p[0]
    g[1, 0] = 0.0


cruise_cell = jit_cell(_cruise_cell)
Cruise.cell_function = cruise_cell


def cruise_exact_kernel(system: Cruise, v: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Exact viability kernel of the cruise problem (a double integrator)."""
    p = system.params
    a = p["u_max"] / p["mass"]
    inside = (r >= p["r_min"]) & (r <= p["r_max"])
    closing = np.where(v >= 0, v ** 2 <= 2 * a * (r - p["r_min"]), v ** 2 <= 2 * a * (p["r_max"] - r))
    return inside & closing
