"""Node ``quadcopter_plant``: simulates the planar (vertical) quadcopter.

State ``x = (z, v_z, phi, omega)`` (m, m/s, rad, rad/s), controls the rotor
thrusts ``u = (T1, T2)`` in ``[T_min, T_max]`` (N), dynamics of
:class:`march_ros.systems.quadcopter.Quadcopter`::

    z' = v_z,   v_z' = -Cd_v/m v_z - g + cos(phi)/m (T1 + T2),
    phi' = omega,   omega' = -Cd_phi/Iyy omega + arm/Iyy (T2 - T1)

Each timer tick (``rate`` Hz, ``dt = 1/rate`` of simulated time) integrates one
classical RK4 step with the held control (:func:`quadcopter_step`), wraps
``phi`` into ``[-pi, pi)`` and publishes ``state`` (march_ros/State).

Conventions are those of ``cruise_plant``: subscribes ``command_topic``
(default ``safe_command``; remap to ``nominal_command`` to run without the
filter), zero-order hold. **Watchdog:** before the first command and when the
last one is older than ``command_timeout`` s the plant applies
``timeout_command``: ``level`` (the default, :func:`level_command`), a state
feedback that levels the vehicle (PD on phi and omega through the thrust
difference, which has priority in the clamp) and brings the vertical velocity to
zero and the height back toward the middle of ``[z_min, z_max]`` (thrust sum
``m (g + kv (-v_z) + kz (z_mid - z)) / cos(phi)`` when upright, ``m g`` while
``cos(phi) < 0.3``); ``hover`` (``T1 = T2 = m g / 2`` clamped to the bounds,
open loop) or ``zero`` (both thrusts 0). Every timeout episode is logged and
counted (``timeouts`` per step, ``timeout_episodes``). Commands are clamped to the bounds (counted);
malformed commands (not 2 finite entries) are ignored and counted. With
``wait_for_command`` the initial state is held until the first command. After
``duration`` s of simulated time it prints ``PLANT_SUMMARY {json}`` (steps,
min/max z, violations of ``z_min <= z <= z_max`` counted per step, first
violation time, latency) and writes ``log_file`` (CSV t,z,v_z,phi,omega,T1,T2).
The violation count is published on ``violations`` (std_msgs/UInt64).
"""
from __future__ import annotations

import math
import sys

import numpy as np

from ..systems.quadcopter import Quadcopter

__all__ = ["QUAD_DEFAULTS", "LEVEL_GAINS", "level_command", "quadcopter_step", "quadcopter_step_batch", "hover_thrust", "wrap_angle", "main"]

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


def quadcopter_step_batch(x: np.ndarray, u: np.ndarray, dt: float, params: dict | None = None) -> np.ndarray:
    """One RK4 step of states (k, 4) under held controls (k, 2); phi wrapped into [-pi, pi)."""
    p = QUAD_DEFAULTS if params is None else {**QUAD_DEFAULTS, **params}
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    k1 = _rhs(x, u, p)
    k2 = _rhs(x + 0.5 * dt * k1, u, p)
    k3 = _rhs(x + 0.5 * dt * k2, u, p)
    k4 = _rhs(x + dt * k3, u, p)
    out = x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    out[:, 2] = wrap_angle(out[:, 2])
    return out


def quadcopter_step(x, u, dt: float, params: dict | None = None) -> tuple:
    """:func:`quadcopter_step_batch` for one state ``(z, v_z, phi, omega)`` and control ``(T1, T2)``."""
    out = quadcopter_step_batch(np.asarray(x, dtype=float).reshape(1, 4),
                                np.asarray(u, dtype=float).reshape(1, 2), dt, params)
    return tuple(float(v) for v in out[0])


def main(argv: list[str] | None = None) -> int:
    from march_ros.nodes.simulated_plant import SimulatedPlant

    class QuadcopterPlant(SimulatedPlant):
        NODE_NAME = "quadcopter_plant"
        INITIAL_STATE = [5.0, 0.0, 0.0, 0.0]
        INITIAL_STATE_DESC = "initial (z [m], v_z [m/s], phi [rad], omega [rad/s])"
        TIMEOUT_DESC = "timeout_command if the last command is older (s)"
        COMMAND_HINT = "2 finite entries (T1, T2)"
        CSV_HEADER = "t,z,v_z,phi,omega,T1,T2"
        WATCHED = ("z", 0)

        def configure(self, x0):
            self.p = {}
            for key, default in QUAD_DEFAULTS.items():
                self.p[key] = float(self.param(key, float(default), f"quadcopter parameter {key}"))
            self.timeout_mode = str(self.param("timeout_command", "level",
                                               "watchdog on command timeout: 'level' (level law), "
                                               "'hover' (T = m g / 2 each) or 'zero'"))
            if not (math.isfinite(self.rate) and self.rate > 0):
                raise ValueError(f"rate: must be > 0 Hz, got {self.rate}")
            if len(x0) != 4 or not all(math.isfinite(v) for v in x0):
                raise ValueError(f"initial_state: need 4 finite numbers [z, v_z, phi, omega], got {x0}")
            if self.timeout_mode not in ("level", "hover", "zero"):
                raise ValueError(f"timeout_command: must be 'level', 'hover' or 'zero', got {self.timeout_mode!r}")
            self.WATCHDOG_DESC = {"level": "level law", "hover": "hover thrust", "zero": "zero thrust"}[
                self.timeout_mode]
            if not (math.isfinite(self.timeout) and self.timeout > 0):
                raise ValueError(f"command_timeout: must be > 0 s, got {self.timeout}")
            Quadcopter(**self.p).validate()  # ValueError names the bad parameter
            self.u_lo, self.u_hi = self.p["T_min"], self.p["T_max"]
            self.u_idle = ([min(max(0.0, self.u_lo), self.u_hi)] * 2 if self.timeout_mode == "zero"
                           else [hover_thrust(self.p)] * 2)
            self.band = (self.p["z_min"], self.p["z_max"])
            x0[2] = float(wrap_angle(x0[2]))
            return x0

        def watchdog(self, x):
            if self.timeout_mode == "level":
                return level_command(x, self.p)
            return list(self.u_idle)

        def step(self, x, u, dt):
            return quadcopter_step(x, u, dt, self.p)

    return QuadcopterPlant.run(argv)


if __name__ == "__main__":
    sys.exit(main())
