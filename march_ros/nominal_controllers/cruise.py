"""The aggressive cruise law that ignores safety (the unsafe nominal the filter is tested against).

It tracks a target gap that jumps between ``target_low`` (35 m) and
``target_high`` (65 m) every ``period`` seconds (both outside the safe band
40..60 m) with a high-gain PD law saturated at the force bound::

    u = clip(mass * (kp * (r - r_target(t)) - kd * v), -u_max, u_max)

No ROS; the node ``nominal_controller`` (march_ros/nodes/nominal_controller.py)
publishes it, and the in-process simulations call it.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["NOMINAL_DEFAULTS", "target_gap", "nominal_control", "nominal_control_batch"]

NOMINAL_DEFAULTS = {"target_low": 35.0, "target_high": 65.0, "period": 4.0, "kp": 2.0, "kd": 1.0,
                    "mass": 1650.0, "u_max": 4855.95, "phase": 0.0}


def target_gap(t: float, target_low: float = 35.0, target_high: float = 65.0, period: float = 4.0) -> float:
    """Target gap at time t: ``target_low`` in even periods, ``target_high`` in odd ones."""
    return target_low if int(math.floor(t / period)) % 2 == 0 else target_high


def nominal_control(x, t: float, params: dict | None = None) -> float:
    """Aggressive nominal force (N) at state ``x = (v, r)`` and time ``t`` (see module docstring)."""
    p = NOMINAL_DEFAULTS if params is None else {**NOMINAL_DEFAULTS, **params}
    v, r = float(x[0]), float(x[1])
    rt = target_gap(t + p["phase"], p["target_low"], p["target_high"], p["period"])
    u = p["mass"] * (p["kp"] * (r - rt) - p["kd"] * v)
    return float(min(max(u, -p["u_max"]), p["u_max"]))


def nominal_control_batch(x: np.ndarray, t: np.ndarray, params: dict | None = None) -> np.ndarray:
    """Vectorised :func:`nominal_control` for states (k, 2) and times (k,)."""
    p = NOMINAL_DEFAULTS if params is None else {**NOMINAL_DEFAULTS, **params}
    x = np.asarray(x, dtype=float)
    tt = np.asarray(t, dtype=float) + p["phase"]
    rt = np.where(np.floor(tt / p["period"]).astype(np.int64) % 2 == 0, p["target_low"], p["target_high"])
    u = p["mass"] * (p["kp"] * (x[:, 1] - rt) - p["kd"] * x[:, 0])
    return np.clip(u, -p["u_max"], p["u_max"])
