"""Node ``quadcopter_nominal``: an aggressive quadcopter controller that ignores safety.

It tracks a height target that jumps between ``target_low`` (0 m) and
``target_high`` (10 m) every ``period`` seconds (both outside the safe band
1 <= z <= 9) with a high-gain PD law on the collective thrust, and holds the
attitude level with a PD law on the differential thrust::

    a_z  = kp (z_t(t) - z) - kd v_z                  (desired vertical acceleration)
    T    = m (g + a_z) / max(cos(phi), 0.2)          (collective thrust)
    tau  = Iyy (-kp_phi phi - kd_phi omega)          (torque, arm (T2 - T1) = tau)
    T1, T2 = clip(T/2 -+ tau / (2 arm), T_min, T_max)

Without the safety filter the loop leaves 1 <= z <= 9 within a few seconds
from any start (the thrust saturates: free fall downwards, up to ~4.9 m/s^2
upwards). ``t`` is the time since the plant started moving plus ``phase``
(the clock is re-anchored while the received state still equals the first one,
as in ``nominal_controller``).

The control law is the pure function :func:`quadcopter_nominal_control` (no
ROS) and its vectorised :func:`quadcopter_nominal_control_batch`, used by the
in-process Monte Carlo. Subscribes ``state`` (march_ros/State), publishes
``nominal_command`` (march_ros/Control, stamp copied from the state).
"""
from __future__ import annotations

import math
import sys

import numpy as np

from ..systems.quadcopter import Quadcopter

__all__ = ["QUAD_NOMINAL_DEFAULTS", "target_height", "quadcopter_nominal_control",
           "quadcopter_nominal_control_batch", "main"]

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
    d = tau / (2.0 * p["arm"])
    u = np.column_stack([0.5 * T - d, 0.5 * T + d])
    return np.clip(u, p["T_min"], p["T_max"])


def quadcopter_nominal_control(x, t: float, params: dict | None = None) -> np.ndarray:
    """Aggressive thrusts ``(T1, T2)`` at state ``x = (z, v_z, phi, omega)`` and time ``t``."""
    return quadcopter_nominal_control_batch(np.asarray(x, dtype=float).reshape(1, 4), t, params)[0]


def main(argv: list[str] | None = None) -> int:
    from march_ros.nodes.nominal_node import NominalNode

    class QuadcopterNominal(NominalNode):
        NODE_NAME = "quadcopter_nominal"
        DEFAULTS = QUAD_NOMINAL_DEFAULTS
        STATE_NAMES = ("z", "v_z", "phi", "omega")

        def check(self, p):
            for key in ("period", "mass", "Iyy", "arm"):
                if not (math.isfinite(p[key]) and p[key] > 0):
                    raise ValueError(f"{key}: must be > 0, got {p[key]}")
            for key in ("kp", "kd", "kp_phi", "kd_phi", "target_low", "target_high", "phase"):
                if not math.isfinite(p[key]):
                    raise ValueError(f"{key}: must be finite, got {p[key]}")
            if not p["T_min"] <= p["T_max"]:
                raise ValueError(f"T_min/T_max: need T_min <= T_max, got {p['T_min']} > {p['T_max']}")

        def control(self, x, t):
            return quadcopter_nominal_control(x, t, self.p)

    return QuadcopterNominal.run(argv)


if __name__ == "__main__":
    sys.exit(main())
