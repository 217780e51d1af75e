"""The quadcopter plant without ROS: the RK4 step of the vertical quadcopter and its hover watchdog.

Used by the ``quadcopter_plant`` node (march_ros/nodes/quadcopter_plant.py), the in-process
simulations and bench/quadcopter_kernel_check.py.
"""
from __future__ import annotations

import math

import numpy as np

from ..systems.quadcopter import Quadcopter

__all__ = ["QUAD_DEFAULTS", "LEVEL_GAINS", "level_command", "quadcopter_step", "quadcopter_step_batch", "hover_thrust", "wrap_angle",
           "rk4_held", "one_step"]

QUAD_DEFAULTS = dict(Quadcopter.default_params)


def wrap_angle(phi):
    """Wrap angle(s) into ``[-pi, pi)``."""
    return (np.asarray(phi, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi


def hover_thrust(params: dict | None = None) -> float:
    """Per-rotor thrust that balances gravity at phi = 0, clamped to [T_min, T_max]."""
    p = QUAD_DEFAULTS if params is None else {**QUAD_DEFAULTS, **params}
    return float(min(max(0.5 * p["mass"] * p["gravity"], p["T_min"]), p["T_max"]))


#: gains of the watchdog's level law (1/s^2, 1/s): attitude PD, vertical velocity and height
LEVEL_GAINS = {"kp_phi": 16.0, "kd_phi": 8.0, "kv": 2.0, "kz": 0.5}


def level_command(x, params: dict | None = None, gains: dict | None = None) -> list:
    """The watchdog's level law at ``x = (z, v_z, phi, omega)``: thrusts ``(T1, T2)`` in the bounds.

    Thrust difference ``D = Iyy (-kp_phi phi - kd_phi omega + Cd_phi/Iyy omega) / arm`` (attitude
    first: it is kept whole by the clamp where the bounds allow); thrust sum
    ``S = m (g + kv (-v_z) + kz (z_mid - z) + Cd_v/m v_z) / cos(phi)`` for ``cos(phi) >= 0.3``,
    else ``m g`` (righting the vehicle before climbing); then ``S`` is clamped to what the bounds
    leave after ``D``.
    """
    p = QUAD_DEFAULTS if params is None else {**QUAD_DEFAULTS, **params}
    k = LEVEL_GAINS if gains is None else {**LEVEL_GAINS, **gains}
    z, vz, phi, om = (float(v) for v in x)
    phi = float(wrap_angle(phi))
    lo, hi, m = p["T_min"], p["T_max"], p["mass"]
    tau = p["Iyy"] * (-k["kp_phi"] * phi - k["kd_phi"] * om) + p["Cd_phi"] * om
    d = min(max(tau / p["arm"], -(hi - lo)), hi - lo)
    c = math.cos(phi)
    z_mid = 0.5 * (p["z_min"] + p["z_max"])
    if c >= 0.3:
        a = -k["kv"] * vz + k["kz"] * (z_mid - z)
        total = m * (p["gravity"] + a) / c + p["Cd_v"] * vz / c
    else:
        total = m * p["gravity"]
    total = min(max(total, 2 * lo + abs(d)), 2 * hi - abs(d))
    return [0.5 * (total - d), 0.5 * (total + d)]


def _rhs(x: np.ndarray, u: np.ndarray, p: dict) -> np.ndarray:
    vz, phi, om = x[:, 1], x[:, 2], x[:, 3]
    t1, t2 = u[:, 0], u[:, 1]
    return np.column_stack([
        vz,
        -p["Cd_v"] / p["mass"] * vz - p["gravity"] + np.cos(phi) / p["mass"] * (t1 + t2),
        om,
        -p["Cd_phi"] / p["Iyy"] * om + p["arm"] / p["Iyy"] * (t2 - t1),
    ])


def rk4_held(rhs, x, u, dt: float, p: dict, angle_axis: int) -> np.ndarray:
    """One RK4 step of states ``x`` (k, n) under held controls ``u`` (k, m) of ``rhs(x, u, p)``; the
    periodic ``angle_axis`` wrapped into [-pi, pi)."""
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    k1 = rhs(x, u, p)
    k2 = rhs(x + 0.5 * dt * k1, u, p)
    k3 = rhs(x + 0.5 * dt * k2, u, p)
    k4 = rhs(x + dt * k3, u, p)
    out = x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    out[:, angle_axis] = wrap_angle(out[:, angle_axis])
    return out


def quadcopter_step_batch(x: np.ndarray, u: np.ndarray, dt: float, params: dict | None = None) -> np.ndarray:
    """One RK4 step of states (k, 4) under held controls (k, 2); phi wrapped into [-pi, pi)."""
    p = QUAD_DEFAULTS if params is None else {**QUAD_DEFAULTS, **params}
    return rk4_held(_rhs, x, u, dt, p, angle_axis=2)


def one_step(step_batch, x, u, dt: float, params: dict | None) -> tuple:
    """``step_batch`` (states (k, n), controls (k, m)) for one state ``x`` and control ``u``, as a tuple."""
    out = step_batch(np.asarray(x, dtype=float).reshape(1, -1), np.asarray(u, dtype=float).reshape(1, -1), dt, params)
    return tuple(float(v) for v in out[0])


def quadcopter_step(x, u, dt: float, params: dict | None = None) -> tuple:
    """:func:`quadcopter_step_batch` for one state ``(z, v_z, phi, omega)`` and control ``(T1, T2)``."""
    return one_step(quadcopter_step_batch, x, u, dt, params)
