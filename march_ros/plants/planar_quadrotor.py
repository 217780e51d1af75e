"""The 6-D planar quadrotor plant without ROS: the RK4 step of
:class:`march_ros.systems.planar_quadrotor.PlanarQuadrotor` under held thrusts.

Used by the in-process simulations (:mod:`march_ros.filter.simulate_planar_quadrotor`) and
the maneuver witnesses of test/models/test_planar_quadrotor_witnesses.py.
"""
from __future__ import annotations

import numpy as np

from ..systems.planar_quadrotor import PlanarQuadrotor
from .quadcopter import one_step, rk4_held

__all__ = ["PLANAR_DEFAULTS", "planar_quadrotor_rhs", "planar_quadrotor_step_batch", "planar_quadrotor_step"]

PLANAR_DEFAULTS = dict(PlanarQuadrotor.default_params)


def planar_quadrotor_rhs(x: np.ndarray, u: np.ndarray, p: dict) -> np.ndarray:
    """``x'`` of states (k, 6) under thrusts (k, 2) (the system's f + g u, vectorised)."""
    vx, vz, phi, om = x[:, 1], x[:, 3], x[:, 4], x[:, 5]
    total = u[:, 0] + u[:, 1]
    drag = p["Cd_v"] / p["mass"]
    return np.column_stack([
        vx,
        -drag * vx - np.sin(phi) / p["mass"] * total,
        vz,
        -drag * vz - p["gravity"] + np.cos(phi) / p["mass"] * total,
        om,
        -p["Cd_phi"] / p["Iyy"] * om + p["arm"] / p["Iyy"] * (u[:, 1] - u[:, 0]),
    ])


def planar_quadrotor_step_batch(x: np.ndarray, u: np.ndarray, dt: float, params: dict | None = None) -> np.ndarray:
    """One RK4 step of states (k, 6) under held controls (k, 2); phi wrapped into [-pi, pi)."""
    p = PLANAR_DEFAULTS if params is None else {**PLANAR_DEFAULTS, **params}
    return rk4_held(planar_quadrotor_rhs, x, u, dt, p, angle_axis=4)


def planar_quadrotor_step(x, u, dt: float, params: dict | None = None) -> tuple:
    """:func:`planar_quadrotor_step_batch` for one state ``(x, v_x, z, v_z, phi, omega)`` and ``(T1, T2)``."""
    return one_step(planar_quadrotor_step_batch, x, u, dt, params)
