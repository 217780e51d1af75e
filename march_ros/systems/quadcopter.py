"""Vertical (planar) quadcopter (thesis section 5.2), state (z, v_z, phi, omega).

``phi`` is periodic. Controls are the two rotor thrusts ``T1, T2``.
"""
from __future__ import annotations

import math

import numpy as np

from ..dynamics import ControlAffineDynamics, jit_cell

__all__ = ["Quadcopter", "quadcopter_cell", "thrust_model_parameters", "TwoRotorThrust"]


def thrust_model_parameters(p: dict) -> np.ndarray:
    """``-Cd_v/mass, gravity, -Cd_phi/Iyy, mass, arm/Iyy`` of the thrust model's parameters ``p`` (the cell
    functions of the quadcopter and of the planar quadrotor read these)."""
    return np.array([-p["Cd_v"] / p["mass"], p["gravity"], -p["Cd_phi"] / p["Iyy"], p["mass"],
                     p["arm"] / p["Iyy"]])


class TwoRotorThrust:
    """The quadcopter's thrust model, shared by the 4-D quadcopter and the 6-D planar quadrotor: two rotor
    thrusts in ``[T_min, T_max]`` and the parameters their cell functions read."""

    @property
    def control_lo(self):
        return np.array([self.params["T_min"]] * 2)

    @property
    def control_hi(self):
        return np.array([self.params["T_max"]] * 2)

    def cell_parameters(self) -> np.ndarray:
        """What the cell function reads (:func:`thrust_model_parameters`)."""
        return thrust_model_parameters(self.params)


class Quadcopter(TwoRotorThrust, ControlAffineDynamics):
    """Planar quadcopter hovering between a floor and a ceiling."""

    name = "quadcopter"
    axis_names = ("z", "v_z", "phi", "omega")
    axis_units = ("m", "m/s", "rad", "rad/s")
    periodic_axes = (2,)
    control_names = ("T1", "T2")
    default_params = {"mass": 2.5, "Cd_v": 0.25, "Cd_phi": 0.02255, "gravity": 9.81,
                      "Iyy": 1.0, "arm": 1.0, "T_min": 0.0, "T_max": 18.39375,
                      "z_min": 1.0, "z_max": 9.0}

    def validate(self) -> None:
        p = self.params
        for key in ("mass", "Iyy", "arm"):
            if p[key] <= 0:
                raise ValueError(f"system 'quadcopter': parameter '{key}' must be > 0")
        if not p["T_min"] <= p["T_max"]:
            raise ValueError("system 'quadcopter': need T_min <= T_max")
        if not p["z_min"] < p["z_max"]:
            raise ValueError("system 'quadcopter': need z_min < z_max")
        super().validate()


    def f(self, x):
        _, vz, _, om = x
        p = self.params
        return [vz, -p["Cd_v"] / p["mass"] * vz - p["gravity"], om, -p["Cd_phi"] / p["Iyy"] * om]

    def g(self, x):
        _, _, phi, _ = x
        p = self.params
        c = np.cos(phi) / p["mass"]
        a = p["arm"] / p["Iyy"]
        return [[0.0, 0.0], [c, c], [0.0, 0.0], [-a, a]]

    def failure_margin(self, x):
        """``l(x)`` = signed distance to the failure set ``z < z_min or z > z_max``."""
        z = x[0]
        return np.minimum(z - self.params["z_min"], self.params["z_max"] - z)


def _quadcopter_cell(x, p, f, g, k):
    """:meth:`Quadcopter.f`, :meth:`Quadcopter.g` at one state, in the same arithmetic."""
    vz = x[1]
    om = x[3]
    f[0] = vz
    f[1] = p[0] * vz - p[1]
    f[2] = om
    f[3] = p[2] * om
    c = math.cos(x[2]) / p[3]
    g[0, 0] = 0.0
    g[0, 1] = 0.0
    g[1, 0] = c
    g[1, 1] = c
    g[2, 0] = 0.0
    g[2, 1] = 0.0
    g[3, 0] = -p[4]
    g[3, 1] = p[4]


quadcopter_cell = jit_cell(_quadcopter_cell)
Quadcopter.cell_function = quadcopter_cell
