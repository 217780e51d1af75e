"""The aggressive quadcopter height law that ignores safety (the unsafe nominal of the quadcopter loop).

It tracks a height target that jumps between ``target_low`` and ``target_high``
every ``period`` seconds (the node's docstring, march_ros/nodes/quadcopter_nominal.py,
gives the law). No ROS; that node publishes it and the in-process simulations call it.
"""
from __future__ import annotations

import math

import numpy as np

from ..systems.quadcopter import Quadcopter

__all__ = ["QUAD_NOMINAL_DEFAULTS", "target_height", "quadcopter_nominal_control", "quadcopter_nominal_control_batch",
           "mixed_thrusts"]

QUAD_NOMINAL_DEFAULTS = {"target_low": 0.0, "target_high": 10.0, "period": 4.0, "kp": 4.0, "kd": 2.0,
                         "kp_phi": 10.0, "kd_phi": 5.0, "phase": 0.0,
                         **{k: float(v) for k, v in Quadcopter.default_params.items()}}


def target_height(t, target_low: float = 0.0, target_high: float = 10.0, period: float = 4.0):
    """Height target at time(s) t: ``target_low`` in even periods, ``target_high`` in odd ones."""
    even = np.floor(np.asarray(t, dtype=float) / period).astype(np.int64) % 2 == 0
    return np.where(even, target_low, target_high)


def quadcopter_nominal_control_batch(x: np.ndarray, t, params: dict | None = None) -> np.ndarray:
    """Aggressive thrusts (k, 2) for states (k, 4) at times t (scalar or (k,)); see module docstring."""
    p = QUAD_NOMINAL_DEFAULTS if params is None else {**QUAD_NOMINAL_DEFAULTS, **params}
    x = np.atleast_2d(np.asarray(x, dtype=float))
    z, vz, phi, om = x[:, 0], x[:, 1], x[:, 2], x[:, 3]
    phi = (phi + math.pi) % (2.0 * math.pi) - math.pi
    zt = target_height(np.asarray(t, dtype=float) + p["phase"], p["target_low"], p["target_high"], p["period"])
    az = p["kp"] * (zt - z) - p["kd"] * vz
    T = p["mass"] * (p["gravity"] + az) / np.maximum(np.cos(phi), 0.2)
    tau = p["Iyy"] * (-p["kp_phi"] * phi - p["kd_phi"] * om)
    return mixed_thrusts(T, tau, p)


def mixed_thrusts(total, tau, p: dict) -> np.ndarray:
    """Rotor thrusts ``(T1, T2)`` (k, 2) giving the total thrust ``total`` and the torque ``tau`` (rotor 2 on
    the arm's + side), clipped to ``[T_min, T_max]``."""
    d = tau / (2.0 * p["arm"])
    u = np.column_stack([0.5 * total - d, 0.5 * total + d])
    return np.clip(u, p["T_min"], p["T_max"])


def quadcopter_nominal_control(x, t: float, params: dict | None = None) -> np.ndarray:
    """Aggressive thrusts ``(T1, T2)`` at state ``x = (z, v_z, phi, omega)`` and time ``t``."""
    return quadcopter_nominal_control_batch(np.asarray(x, dtype=float).reshape(1, 4), t, params)[0]
