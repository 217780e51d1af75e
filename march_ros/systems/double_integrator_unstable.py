"""A 3-D product system with a known kernel, state (x, v, y).

``x' = v``, ``v' = u`` (``|u| <= u_max``) and an independent unstable mode
``y' = y + w`` (``|w| <= w_max``); failure ``|x| > x_max`` or ``|y| > y_max``.
The kernel is the product of the double-integrator kernel and ``|y| <= w_max``
(past that the drift beats the control), :func:`double_integrator_unstable_exact_kernel`.
"""
from __future__ import annotations

import numpy as np

from ..dynamics import ControlAffineDynamics, jit_cell

__all__ = ["DoubleIntegratorUnstable", "double_integrator_unstable_exact_kernel", "double_integrator_unstable_cell"]


class DoubleIntegratorUnstable(ControlAffineDynamics):
    """Double integrator times an unstable scalar mode, two controls."""

    name = "double_integrator_unstable"
    axis_names = ("x", "v", "y")
    axis_units = ("m", "m/s", "m")
    periodic_axes = ()
    control_names = ("u", "w")
    default_params = {"u_max": 1.0, "x_max": 1.0, "w_max": 0.5, "y_max": 1.0}

    def validate(self) -> None:
        p = self.params
        for key in ("u_max", "x_max", "w_max", "y_max"):
            if p[key] <= 0:
                raise ValueError(f"system 'double_integrator_unstable': parameter '{key}' must be > 0")
        super().validate()

    @property
    def control_lo(self):
        return np.array([-self.params["u_max"], -self.params["w_max"]])

    @property
    def control_hi(self):
        return np.array([self.params["u_max"], self.params["w_max"]])

    def f(self, x):
        _, v, y = x
        return [v, 0.0 * v, y]

    def g(self, x):
        return [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]

    def failure_margin(self, x):
        """``l(x) = min(x_max - |x|, y_max - |y|)``."""
        p = self.params
        return np.minimum(p["x_max"] - np.abs(x[0]), p["y_max"] - np.abs(x[2]))


def _double_integrator_unstable_cell(x, p, f, g, k):
    """:meth:`DoubleIntegratorUnstable.f`, ``g`` at one state, in the same arithmetic."""
    f[0] = x[1]
    f[1] = 0.0 * x[1]
    f[2] = x[2]
    g[0, 0] = 0.0
    g[0, 1] = 0.0
    g[1, 0] = 1.0
    g[1, 1] = 0.0
    g[2, 0] = 0.0
    g[2, 1] = 1.0


double_integrator_unstable_cell = jit_cell(_double_integrator_unstable_cell)
DoubleIntegratorUnstable.cell_function = double_integrator_unstable_cell


def double_integrator_unstable_exact_kernel(system: DoubleIntegratorUnstable, x, v, y) -> np.ndarray:
    """Exact viability kernel (product of the two modes' kernels)."""
    p = system.params
    stop = v * np.abs(v) / (2 * p["u_max"])
    di = (np.abs(x) <= p["x_max"]) & (np.abs(x + stop) <= p["x_max"])
    return di & (np.abs(y) <= min(p["w_max"], p["y_max"]))
