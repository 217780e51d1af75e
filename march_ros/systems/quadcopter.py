"""Vertical (planar) quadcopter (thesis section 5.2), state (z, v_z, phi, omega).

``phi`` is periodic. Controls are the two rotor thrusts ``T1, T2``.
"""
from __future__ import annotations

import numpy as np

from ..dynamics import ControlAffineDynamics

__all__ = ["Quadcopter"]


class Quadcopter(ControlAffineDynamics):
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

    @property
    def control_lo(self):
        return np.array([self.params["T_min"]] * 2)

    @property
    def control_hi(self):
        return np.array([self.params["T_max"]] * 2)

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
