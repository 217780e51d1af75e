"""An aggressive planar-quadrotor law that ignores safety (the unsafe nominal of the 6-D loop).

It tracks a target that jumps every ``period`` seconds between ``(x_low, z_low)`` and
``(x_high, z_high)``, corners outside the box ``x_min <= x <= x_max, z_min <= z <= z_max``,
with PD gains: the wanted acceleration ``a = (kp_x (x_t - x) - kd_x v_x, kp (z_t - z) - kd v_z)``
gives the wanted tilt ``phi_t = atan2(-a_x, g + a_z)`` (clipped to ``max_tilt``) and thrust sum
``m |(a_x, g + a_z)|``; an attitude PD on ``phi - phi_t`` sets the thrust difference. Thrusts
are clipped to ``[T_min, T_max]``. No ROS; the in-process simulations call it.
"""
from __future__ import annotations

import math

import numpy as np

from ..systems.planar_quadrotor import PlanarQuadrotor
from .quadcopter import mixed_thrusts, target_height

__all__ = ["PLANAR_NOMINAL_DEFAULTS", "planar_quadrotor_nominal_control_batch", "planar_quadrotor_nominal_control"]

PLANAR_NOMINAL_DEFAULTS = {"x_low": -6.0, "x_high": 6.0, "z_low": 0.0, "z_high": 10.0, "period": 4.0,
                           "kp_x": 3.0, "kd_x": 1.5, "kp": 4.0, "kd": 2.0, "kp_phi": 10.0, "kd_phi": 5.0,
                           "max_tilt": 1.0, "phase": 0.0,
                           **{k: float(v) for k, v in PlanarQuadrotor.default_params.items()}}


def planar_quadrotor_nominal_control_batch(x: np.ndarray, t, params: dict | None = None) -> np.ndarray:
    """Aggressive thrusts (k, 2) for states (k, 6) at times t (scalar or (k,)); see module docstring."""
    p = PLANAR_NOMINAL_DEFAULTS if params is None else {**PLANAR_NOMINAL_DEFAULTS, **params}
    x = np.atleast_2d(np.asarray(x, dtype=float))
    px, vx, z, vz, phi, om = (x[:, i] for i in range(6))
    phi = (phi + math.pi) % (2.0 * math.pi) - math.pi
    t = np.asarray(t, dtype=float) + p["phase"]
    xt = target_height(t, p["x_low"], p["x_high"], p["period"])
    zt = target_height(t, p["z_low"], p["z_high"], p["period"])
    ax = p["kp_x"] * (xt - px) - p["kd_x"] * vx
    az = p["kp"] * (zt - z) - p["kd"] * vz
    up = np.maximum(p["gravity"] + az, 0.5)
    phi_t = np.clip(np.arctan2(-ax, up), -p["max_tilt"], p["max_tilt"])
    total = p["mass"] * np.hypot(ax, up)
    err = (phi - phi_t + math.pi) % (2.0 * math.pi) - math.pi
    tau = p["Iyy"] * (-p["kp_phi"] * err - p["kd_phi"] * om)
    return mixed_thrusts(total, tau, p)


def planar_quadrotor_nominal_control(x, t: float, params: dict | None = None) -> np.ndarray:
    """Aggressive thrusts ``(T1, T2)`` at state ``x = (x, v_x, z, v_z, phi, omega)`` and time ``t``."""
    return planar_quadrotor_nominal_control_batch(np.asarray(x, dtype=float).reshape(1, 6), t, params)[0]
