"""Planar quadrotor in 6-D, state (x, v_x, z, v_z, phi, omega).

The 4-D vertical quadcopter (:class:`~march_ros.systems.quadcopter.Quadcopter`,
thesis section 5.2) with the horizontal position and velocity added. ``phi`` is
periodic. Controls are the two rotor thrusts ``T1, T2`` with the quadcopter's
thrust model and parameters::

    x'     = v_x
    v_x'   = -(Cd_v / m) v_x - sin(phi) (T1 + T2) / m
    z'     = v_z
    v_z'   = -(Cd_v / m) v_z - g + cos(phi) (T1 + T2) / m
    phi'   = omega
    omega' = -(Cd_phi / Iyy) omega + arm (T2 - T1) / Iyy

The thrust points along the body axis ``(-sin(phi), cos(phi))`` in the
(x, z) plane, with ``phi`` counter-clockwise from ``+z`` towards ``-x``: at
``phi = 0`` it is straight up (the 4-D model's ``cos(phi)``). The 4-D model's
``omega' = arm (T2 - T1) / Iyy`` is the torque of that picture with rotor 2 on
the ``+x`` side and rotor 1 on the ``-x`` side: ``T2 > T1`` turns ``phi``
positive and the thrust towards ``-x``. The (z, v_z, phi, omega) components are the 4-D model's,
term for term. The failure set is leaving the box
``x_min <= x <= x_max, z_min <= z <= z_max``.
"""
from __future__ import annotations

import math

import numpy as np

from ..dynamics import ControlAffineDynamics, jit_cell
from .quadcopter import TwoRotorThrust

__all__ = ["PlanarQuadrotor", "QUADCOPTER_AXES", "planar_quadrotor_cell_py", "planar_quadrotor_cell"]

#: indices of the 4-D quadcopter's (z, v_z, phi, omega) in this system's state
QUADCOPTER_AXES = (2, 3, 4, 5)


class PlanarQuadrotor(TwoRotorThrust, ControlAffineDynamics):
    """Planar quadrotor kept inside a box in (x, z)."""

    name = "planar_quadrotor"
    axis_names = ("x", "v_x", "z", "v_z", "phi", "omega")
    axis_units = ("m", "m/s", "m", "m/s", "rad", "rad/s")
    periodic_axes = (4,)
    control_names = ("T1", "T2")
    default_params = {"mass": 2.5, "Cd_v": 0.25, "Cd_phi": 0.02255, "gravity": 9.81,
                      "Iyy": 1.0, "arm": 1.0, "T_min": 0.0, "T_max": 18.39375,
                      "x_min": -4.0, "x_max": 4.0, "z_min": 1.0, "z_max": 9.0}

    def validate(self) -> None:
        p = self.params
        label = f"system '{self.name}'"
        for key, value in p.items():
            if not np.isfinite(value):
                raise ValueError(f"{label}: parameter '{key}' must be finite, got {value!r}")
        for key in ("mass", "Iyy", "arm"):
            if p[key] <= 0:
                raise ValueError(f"{label}: parameter '{key}' must be > 0, got {p[key]!r}")
        for key in ("Cd_v", "Cd_phi", "gravity"):
            if p[key] < 0:
                raise ValueError(f"{label}: parameter '{key}' must be >= 0, got {p[key]!r}")
        if not p["T_min"] <= p["T_max"]:
            raise ValueError(f"{label}: need parameters T_min <= T_max, got T_min={p['T_min']!r} "
                             f"> T_max={p['T_max']!r}")
        for axis in ("x", "z"):
            lo, hi = p[f"{axis}_min"], p[f"{axis}_max"]
            if not lo < hi:
                raise ValueError(f"{label}: need parameters {axis}_min < {axis}_max, got "
                                 f"{axis}_min={lo!r}, {axis}_max={hi!r}")
        super().validate()

    def f(self, x):
        _, vx, _, vz, _, om = x
        p = self.params
        drag = p["Cd_v"] / p["mass"]
        return [vx, -drag * vx, vz, -drag * vz - p["gravity"], om, -p["Cd_phi"] / p["Iyy"] * om]

    def g(self, x):
        phi = x[4]
        p = self.params
        s = -np.sin(phi) / p["mass"]
        c = np.cos(phi) / p["mass"]
        a = p["arm"] / p["Iyy"]
        return [[0.0, 0.0], [s, s], [0.0, 0.0], [c, c], [0.0, 0.0], [-a, a]]

    def failure_margin(self, x):
        """``l(x) = min(x - x_min, x_max - x, z - z_min, z_max - z)``: positive inside the box,
        negative outside; inside the box it is the distance to the failure set in the
        (x, z) plane, outside minus the largest of the two axis distances to the box."""
        p = self.params
        px, z = x[0], x[2]
        return np.minimum(np.minimum(px - p["x_min"], p["x_max"] - px),
                          np.minimum(z - p["z_min"], p["z_max"] - z))


def planar_quadrotor_cell_py(x, p, f, g, k):
    """:meth:`PlanarQuadrotor.f`, :meth:`PlanarQuadrotor.g` at one state ``x`` (6,) into ``f (6,)``,
    ``g (6, 2)``, with ``p = cell_parameters()``, in the same arithmetic. Compiled as
    :data:`planar_quadrotor_cell`, the system's ``cell_function`` (march_ros/cell_dynamics.py)."""
    vx = x[1]
    vz = x[3]
    om = x[5]
    f[0] = vx
    f[1] = p[0] * vx
    f[2] = vz
    f[3] = p[0] * vz - p[1]
    f[4] = om
    f[5] = p[2] * om
    s = -math.sin(x[4]) / p[3]
    c = math.cos(x[4]) / p[3]
    for i in (0, 2, 4):
        g[i, 0] = 0.0
        g[i, 1] = 0.0
    g[1, 0] = s
    g[1, 1] = s
    g[3, 0] = c
    g[3, 1] = c
    g[5, 0] = -p[4]
    g[5, 1] = p[4]


planar_quadrotor_cell = jit_cell(planar_quadrotor_cell_py)
PlanarQuadrotor.cell_function = planar_quadrotor_cell
