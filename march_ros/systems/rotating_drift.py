"""A system with a periodic axis and a known kernel, state (theta, y).

``theta' = omega`` (a constant rotation), ``y' = b cos(theta) + u`` with
``|u| <= u_max < b``; failure ``|y| > y_max``. While ``b cos(theta)`` exceeds what
the control can cancel, ``y`` is pushed out; :func:`rotating_drift_exact_kernel`
gives the kernel from the worst future excursion, a one-dimensional maximum.
"""
from __future__ import annotations

import math

import numpy as np

from ..dynamics import ControlAffineDynamics, jit_cell

__all__ = ["RotatingDrift", "rotating_drift_exact_kernel", "rotating_drift_cell"]


class RotatingDrift(ControlAffineDynamics):
    """A scalar pushed by a rotating drift, with a periodic phase axis."""

    name = "rotating_drift"
    axis_names = ("theta", "y")
    axis_units = ("rad", "m")
    periodic_axes = (0,)
    control_names = ("u",)
    default_params = {"omega": 1.0, "b": 1.0, "u_max": 0.5, "y_max": 1.0}

    def validate(self) -> None:
        p = self.params
        for key in ("omega", "b", "u_max", "y_max"):
            if p[key] <= 0:
                raise ValueError(f"system 'rotating_drift': parameter '{key}' must be > 0")
        super().validate()

    @property
    def control_lo(self):
        return np.array([-self.params["u_max"]])

    @property
    def control_hi(self):
        return np.array([self.params["u_max"]])

    def cell_parameters(self) -> np.ndarray:
        """What :func:`rotating_drift_cell` reads: ``omega, b``."""
        return np.array([self.params["omega"], self.params["b"]])

    def f(self, x):
        theta, _ = x
        return [self.params["omega"] + 0.0 * theta, self.params["b"] * np.cos(theta)]

    def g(self, x):
        return [[0.0], [1.0]]

    def failure_margin(self, x):
        """``l(x) = y_max - |y|``."""
        return self.params["y_max"] - np.abs(x[1])


def _rotating_drift_cell(x, p, f, g, k):
    """:meth:`RotatingDrift.f`, ``g`` at one state, in the same arithmetic."""
    f[0] = p[0] + 0.0 * x[0]
    f[1] = p[1] * math.cos(x[0])
    g[0, 0] = 0.0
    g[1, 0] = 1.0


rotating_drift_cell = jit_cell(_rotating_drift_cell)
RotatingDrift.cell_function = rotating_drift_cell


def _worst_excursion(phase: np.ndarray, primitive, omega: float, samples: int = 4001) -> np.ndarray:
    """``max_{s in [0, 2 pi]} (P(theta + s) - P(theta)) / omega`` for each theta (>= 0)."""
    s = np.linspace(0.0, 2 * np.pi, samples)
    th = np.asarray(phase, dtype=float).reshape(-1, 1)
    return ((primitive(th + s) - primitive(th)).max(axis=1) / omega).reshape(np.shape(phase))


def rotating_drift_exact_kernel(system: RotatingDrift, theta, y) -> np.ndarray:
    """Exact viability kernel ``lo(theta) <= y <= hi(theta)``.

    Pushing down at full control, ``y`` still climbs by the worst excursion of
    ``int (b cos - u_max) / omega`` ahead; pushing up, it still falls by that of
    ``int -(b cos + u_max) / omega``. Both bounds are necessary; they are sufficient
    while ``lo < hi`` everywhere (the defaults), since ``hi`` can always be followed
    at full downward control and ``lo`` at full upward control.
    """
    p = system.params
    b, um, w = p["b"], p["u_max"], p["omega"]
    theta = np.asarray(theta, dtype=float)
    up = _worst_excursion(theta, lambda t: b * np.sin(t) - um * t, w)
    down = _worst_excursion(theta, lambda t: -(b * np.sin(t) + um * t), w)
    y = np.asarray(y, dtype=float)
    return (y <= p["y_max"] - up) & (y >= -p["y_max"] + down)
