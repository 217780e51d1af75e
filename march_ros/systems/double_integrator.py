"""Double integrator with a bounded disturbance, state (x, v): ``x' = v``, ``v' = u + d``.

``|u| <= u_max``, ``|d| <= d_max < u_max``, failure ``|x| > x_max``. The viability
kernel is known in closed form (:func:`double_integrator_exact_kernel`): the
worst-case braking deceleration is ``a = u_max - d_max``.
"""
from __future__ import annotations

import numpy as np

from ..dynamics import ControlAffineDynamics, jit_cell

__all__ = ["DoubleIntegrator", "double_integrator_exact_kernel", "double_integrator_cell"]


class DoubleIntegrator(ControlAffineDynamics):
    """Position and velocity with a bounded force and a bounded disturbing force."""

    name = "double_integrator"
    axis_names = ("x", "v")
    axis_units = ("m", "m/s")
    periodic_axes = ()
    control_names = ("u",)
    default_params = {"u_max": 1.0, "d_max": 0.25, "x_max": 1.0}

    def validate(self) -> None:
        p = self.params
        if p["u_max"] <= 0 or p["x_max"] <= 0:
            raise ValueError("system 'double_integrator': parameters 'u_max' and 'x_max' must be > 0")
        if not 0 <= p["d_max"] < p["u_max"]:
            raise ValueError("system 'double_integrator': need 0 <= d_max < u_max")
        super().validate()

    @property
    def control_lo(self):
        return np.array([-self.params["u_max"]])

    @property
    def control_hi(self):
        return np.array([self.params["u_max"]])

    @property
    def disturbance_lo(self):
        return np.array([-self.params["d_max"]])

    @property
    def disturbance_hi(self):
        return np.array([self.params["d_max"]])

    def f(self, x):
        _, v = x
        return [v, 0.0 * v]

    def g(self, x):
        return [[0.0], [1.0]]

    def k(self, x):
        return [[0.0], [1.0]]

    def failure_margin(self, x):
        """``l(x) = x_max - |x|``: right in position, wrong at speed (it ignores braking)."""
        return self.params["x_max"] - np.abs(x[0])


def _double_integrator_cell(x, p, f, g, k):
    """:meth:`DoubleIntegrator.f`, ``g``, ``k`` at one state, in the same arithmetic."""
    f[0] = x[1]
    f[1] = 0.0 * x[1]
    g[0, 0] = 0.0
    g[1, 0] = 1.0
    k[0, 0] = 0.0
    k[1, 0] = 1.0


double_integrator_cell = jit_cell(_double_integrator_cell)
DoubleIntegrator.cell_function = double_integrator_cell


def double_integrator_exact_kernel(system: DoubleIntegrator, x: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Exact viability kernel: the worst-case stopping distance ``v^2 / 2a`` fits before the wall
    (``a`` from the system's disturbance box, which ``system.disturbance`` may have replaced)."""
    p = system.params
    d_lo, d_hi = float(np.min(system.disturbance_lo)), float(np.max(system.disturbance_hi))
    a_fwd, a_back = p["u_max"] - max(d_hi, 0.0), p["u_max"] + min(d_lo, 0.0)  # braking a v > 0 / v < 0 motion
    if min(a_fwd, a_back) <= 0:
        raise ValueError("double_integrator: the disturbance box is as strong as the control; no kernel formula")
    stop = np.where(v >= 0, v * v / (2 * a_fwd), -v * v / (2 * a_back))
    return (np.abs(x) <= p["x_max"]) & (x + stop <= p["x_max"]) & (x + stop >= -p["x_max"])
