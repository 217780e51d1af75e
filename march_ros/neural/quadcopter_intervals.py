"""The vertical quadcopter's ``f + g u`` over boxes of states, in interval arithmetic.

State ``(z, v_z, phi, omega)``, controls ``(T1, T2)``::

    z' = v_z,  v_z' = -(Cd_v/m) v_z - g + cos(phi)/m (T1 + T2),
    phi' = omega,  omega' = -(Cd_phi/Iyy) omega + l/Iyy (T2 - T1)

(``march_ros.systems.quadcopter``). These are the only interval dynamics the
certification has.
"""
from __future__ import annotations

import numpy as np

from .intervals import interval_cos, interval_scale

__all__ = ["quadcopter_interval_terms"]


def quadcopter_interval_terms(params: dict, lo: np.ndarray, hi: np.ndarray):
    """Interval pieces of the quadcopter's ``f + g u`` over boxes ``[lo, hi]`` (N, 4).

    Returns a dict with intervals (pairs of (N,) arrays):
    ``vz`` (= z'), ``vdrift`` (= -(Cd_v/m) v_z - g), ``cos_m`` (= cos(phi)/m),
    ``om`` (= phi'), ``odrift`` (= -(Cd_phi/Iyy) omega) and the scalar ``arm_I`` (= l/Iyy).
    """
    m, cdv, grav = params["mass"], params["Cd_v"], params["gravity"]
    iyy, cdp, arm = params["Iyy"], params["Cd_phi"], params["arm"]
    vz = (lo[:, 1], hi[:, 1])
    vd = interval_scale(lo[:, 1], hi[:, 1], -cdv / m)
    vd = (vd[0] - grav, vd[1] - grav)
    cl, ch = interval_cos(lo[:, 2], hi[:, 2])
    om = (lo[:, 3], hi[:, 3])
    od = interval_scale(lo[:, 3], hi[:, 3], -cdp / iyy)
    return {"vz": vz, "vdrift": vd, "cos_m": (cl / m, ch / m), "om": om, "odrift": od,
            "arm_I": arm / iyy}
