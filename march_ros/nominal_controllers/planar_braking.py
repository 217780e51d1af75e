"""A family of braking maneuvers of the planar quadrotor: witnesses of viability that do not use a value grid.

Each member is a feedback law: a wanted acceleration that stops ``v_x`` and ``v_z`` and pulls towards
the centre of the box, ``a = (-kv_x v_x - kx (x - x_c), -kv_z v_z - kz (z - z_c))``; the tilt that
gives it, ``phi_t = atan2(-a_x, g + a_z)`` clipped to ``+-tilt``; an attitude PD law on
``phi - phi_t`` for the thrust difference (kept whole where the bounds allow, as in the quadcopter
watchdog's :func:`~march_ros.plants.quadcopter.level_command`); the thrust sum that holds
``g + a_z`` vertically when ``cos(phi) >= 0.3`` and ``m g`` while the vehicle is righted.
:func:`braking_witnesses` simulates every member from every start (RK4, held thrusts per step) and
reports, per start, whether some member stays in the constraint set for the horizon and ends at rest.

What a witness proves: that trajectory (a continuous-time solution, to the RK4 step's accuracy)
stays inside for the horizon, and ends near hover at rest strictly inside, where the level law
holds it. What no witness proves: nothing about other controls; a start that no member saves may
still be viable.
"""
from __future__ import annotations

import itertools

import numpy as np

from ..plants.planar_quadrotor import PLANAR_DEFAULTS, planar_quadrotor_step_batch

__all__ = ["BRAKING_FAMILY", "braking_command_batch", "braking_witnesses"]

#: the members: every combination of these gains and tilt limits
BRAKING_FAMILY = [dict(tilt=t, kv_x=kv, kx=kv * kx, kv_z=kvz, kz=0.5, kp_phi=kp, kd_phi=kd)
                  for t, kv, kx, kvz, (kp, kd) in itertools.product(
                      (0.35, 0.7, 1.0), (1.0, 2.5, 5.0), (0.0, 0.3), (2.0, 4.0), ((16.0, 8.0), (49.0, 14.0)))]


def braking_command_batch(x: np.ndarray, law: dict, params: dict) -> np.ndarray:
    """Thrusts (k, 2) of the member ``law`` at states (k, 6); ``law`` values may be arrays (k,)."""
    p = {**PLANAR_DEFAULTS, **params}
    px, vx, z, vz, phi, om = (x[:, i] for i in range(6))
    phi = (phi + np.pi) % (2.0 * np.pi) - np.pi
    xc, zc = 0.5 * (p["x_min"] + p["x_max"]), 0.5 * (p["z_min"] + p["z_max"])
    ax = -law["kv_x"] * vx - law["kx"] * (px - xc)
    az = -law["kv_z"] * vz - law["kz"] * (z - zc)
    up = np.maximum(p["gravity"] + az, 0.5)
    phi_t = np.clip(np.arctan2(-ax, up), -law["tilt"], law["tilt"])
    err = (phi - phi_t + np.pi) % (2.0 * np.pi) - np.pi
    lo, hi, m = p["T_min"], p["T_max"], p["mass"]
    tau = p["Iyy"] * (-law["kp_phi"] * err - law["kd_phi"] * om) + p["Cd_phi"] * om
    d = np.clip(tau / p["arm"], -(hi - lo), hi - lo)
    c = np.cos(phi)
    level = c >= 0.3
    total = np.where(level, (m * up + p["Cd_v"] * vz) / np.where(level, c, 1.0), m * p["gravity"])
    total = np.clip(total, 2 * lo + np.abs(d), 2 * hi - np.abs(d))
    return np.column_stack([0.5 * (total - d), 0.5 * (total + d)])


def braking_witnesses(starts, params: dict, horizon: float = 10.0, dt: float = 0.01, constraint=None,
                      family=None) -> dict:
    """Simulate every member of ``family`` (default :data:`BRAKING_FAMILY`) from every start.

    ``constraint(states (k, 6)) -> margins (k,)``: the set to stay in (>= 0 at every step), default the
    system's failure box. A (start, member) pair is a witness when the margin stays >= 0 for
    ``horizon`` seconds and the end state is nearly at rest near hover: ``|v_x|, |v_z| <= 0.2``,
    ``|phi| <= 0.1``, ``|omega| <= 0.2``, with margin >= 0.25 there. Returns ``witness`` (bool per
    start), ``members`` (how many members witness each start) and ``min_margin`` (the best member's
    smallest margin along its trajectory, per start).
    """
    from ..systems.planar_quadrotor import PlanarQuadrotor

    p = {**PLANAR_DEFAULTS, **params}
    fam = BRAKING_FAMILY if family is None else family
    if constraint is None:
        system = PlanarQuadrotor(**{k: p[k] for k in PlanarQuadrotor.default_params})

        def constraint(s):
            return system.failure_margin([s[:, i] for i in range(6)])
    starts = np.atleast_2d(np.asarray(starts, dtype=float))
    n, k = len(starts), len(fam)
    x = np.repeat(starts, k, axis=0)
    law = {key: np.tile(np.array([m[key] for m in fam], dtype=float), n) for key in fam[0]}
    low = constraint(x)
    for _ in range(int(round(horizon / dt))):
        x = planar_quadrotor_step_batch(x, braking_command_batch(x, law, p), dt, p)
        low = np.minimum(low, constraint(x))
    phi = (x[:, 4] + np.pi) % (2.0 * np.pi) - np.pi
    rest = ((np.abs(x[:, 1]) <= 0.2) & (np.abs(x[:, 3]) <= 0.2) & (np.abs(phi) <= 0.1)
            & (np.abs(x[:, 5]) <= 0.2) & (constraint(x) >= 0.25))
    ok = ((low >= 0.0) & rest).reshape(n, k)
    return {"witness": ok.any(axis=1), "members": ok.sum(axis=1), "min_margin": low.reshape(n, k).max(axis=1)}
