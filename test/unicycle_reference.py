"""Independent viability reference for the unicycle: simulation of extremal maneuvers.

A state is shown viable when some maneuver of ``segments`` pieces (each a corner of
the control box or straight at either speed, held ``piece`` seconds, integrated in
closed form) stays clear of the walls and obstacles and ends on a tightest circle
(forward speed ``v_min``, full turn rate, either way) that is clear all the way
round: the robot can then circle there for ever. This shares no code with the
solvers; it can only show viability (an inner reference), which is what a
soundness check of a certified kernel needs.
"""
from __future__ import annotations

import itertools

import numpy as np

from march_ros.obstacles import obstacle_margin


def margin(system, obstacles, px, py):
    p = system.params
    walls = np.minimum(np.minimum(px - p["x_lo"], p["x_hi"] - px), np.minimum(py - p["y_lo"], p["y_hi"] - py))
    return np.minimum(walls, obstacle_margin(obstacles, px, py))


def _arc(x, y, th, v, w, t):
    """Closed-form unicycle motion for time t (arrays broadcast)."""
    w_safe = np.where(np.abs(w) < 1e-12, 1.0, w)
    turning = np.abs(w) >= 1e-12
    th1 = th + w * t
    xs = np.where(turning, x + v / w_safe * (np.sin(th1) - np.sin(th)), x + v * t * np.cos(th))
    ys = np.where(turning, y - v / w_safe * (np.cos(th1) - np.cos(th)), y + v * t * np.sin(th))
    return xs, ys, th1


def viable_by_maneuver(system, obstacles, states: np.ndarray, segments: int = 3, piece: float = 1.0,
                       samples: int = 12) -> np.ndarray:
    """Boolean per state (rows x, y, theta): a clear maneuver ending on a clear tightest circle exists."""
    p = system.params
    vmin, vmax, wmax = p["v_min"], p["v_max"], p["omega_max"]
    controls = [(vmin, wmax), (vmin, -wmax), (vmin, 0.0), (vmax, 0.0), (vmax, wmax), (vmax, -wmax)]
    radius = vmin / wmax
    x0, y0, th0 = (states[:, i][:, None] for i in range(3))
    found = np.zeros(states.shape[0], dtype=bool)
    ring = np.linspace(0.0, 2 * np.pi, 48, endpoint=False)
    for seq in itertools.chain([()], *(itertools.product(controls, repeat=k) for k in range(1, segments + 1))):
        x, y, th = x0[:, 0], y0[:, 0], th0[:, 0]
        clear = margin(system, obstacles, x, y) > 0
        for v, w in seq:
            ts = np.linspace(piece / samples, piece, samples)[None, :]
            xs, ys, ths = _arc(x[:, None], y[:, None], th[:, None], v, w, ts)
            clear &= np.all(margin(system, obstacles, xs, ys) > 0, axis=1)
            x, y, th = xs[:, -1], ys[:, -1], ths[:, -1]
        for side in (1.0, -1.0):  # the tightest circle to the left / right of the end state
            cx, cy = x - side * radius * np.sin(th), y + side * radius * np.cos(th)
            px, py = cx[:, None] + radius * np.cos(ring), cy[:, None] + radius * np.sin(ring)
            found |= clear & np.all(margin(system, obstacles, px, py) > 0, axis=1)
        if found.all():
            break
    return found
