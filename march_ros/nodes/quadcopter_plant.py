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

import sys


from ..systems.quadcopter import Quadcopter
from ..plants.quadcopter import QUAD_DEFAULTS, level_command, quadcopter_step, hover_thrust, wrap_angle  # the node's ROS-free part
from march_ros.nodes.parameter_schema import Parameter
from march_ros.nodes.simulated_plant import SimulatedPlant

__all__ = ["QuadcopterPlant", "main"]


class QuadcopterPlant(SimulatedPlant):
    """The ``quadcopter_plant`` node: the vertical quadcopter simulated at ``rate`` Hz (module docstring)."""

    NODE_NAME = "quadcopter_plant"
    INITIAL_STATE = [5.0, 0.0, 0.0, 0.0]
    INITIAL_STATE_DESC = "Initial (z [m], v_z [m/s], phi [rad], omega [rad/s])"
    TIMEOUT_DESC = "The watchdog (timeout_command) acts when the last command is older than this"
    COMMAND_HINT = "2 finite entries (T1, T2)"
    CSV_HEADER = "t,z,v_z,phi,omega,T1,T2"
    WATCHED = ("z", 0)
    MODEL_PARAMETERS = (
        *(Parameter(key, float(default), f"Quadcopter parameter {key} (march_ros.systems.quadcopter)")
          for key, default in QUAD_DEFAULTS.items()),
        Parameter("timeout_command", "level", "Watchdog on a command timeout: level (the level law), hover "
                  "(T = m g / 2 each) or zero", choices=("level", "hover", "zero")),
    )

    def configure(self, x0):
        self.p = {key: self.params[key] for key in QUAD_DEFAULTS}
        self.timeout_mode = self.params["timeout_command"]
        self.WATCHDOG_DESC = {"level": "level law", "hover": "hover thrust", "zero": "zero thrust"}[
            self.timeout_mode]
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


def main(argv: list[str] | None = None) -> int:
    """Run the node (``ros2 run march_ros quadcopter_plant``); returns the exit code."""
    return QuadcopterPlant.run(argv)


if __name__ == "__main__":
    sys.exit(main())
