"""Node ``nominal_controller``: an aggressive cruise controller that ignores safety.

It tracks a target gap that jumps between ``target_low`` (35 m) and
``target_high`` (65 m) every ``period`` seconds (both targets are outside the
safe band 40..60 m) with a high-gain PD law saturated at the force bound::

    u = clip(mass * (kp * (r - r_target(t)) - kd * v), -u_max, u_max)

(``r'' = -u/m``, so this drives ``r`` to the target with natural frequency
sqrt(kp)). Without the safety filter the loop leaves 40 <= r <= 60 within a
few seconds from any start. ``t`` is the time (from the state stamps) since
the plant started moving, plus ``phase``: while the received state still
equals the first one (a plant holding its initial state until the loop is
connected) the clock is re-anchored, so the target schedule starts with the
simulation and not with discovery.

The control law is :func:`~march_ros.nominal_controllers.cruise.nominal_control`
(march_ros/nominal_controllers/cruise.py, no ROS), which the simulations use too. Subscribes ``state``
(march_ros/State), publishes ``nominal_command`` (march_ros/Control, stamp
copied from the state) once per state.
"""
from __future__ import annotations

import sys

from ..nominal_controllers.cruise import NOMINAL_DEFAULTS, nominal_control  # the node's ROS-free part
from march_ros.nodes.nominal_node import NominalNode

__all__ = ["NominalController", "main"]


class NominalController(NominalNode):
    """The ``nominal_controller`` node: publishes the unsafe cruise law for each state."""

    NODE_NAME = "nominal_controller"
    DEFAULTS = NOMINAL_DEFAULTS
    STATE_NAMES = ("v", "r")
    LAW = "march_ros.nominal_controllers.cruise"
    POSITIVE = ("period", "mass", "u_max")

    def control(self, x, t):
        return nominal_control(x, t, self.p)


def main(argv: list[str] | None = None) -> int:
    """Run the node (``ros2 run march_ros nominal_controller``); returns the exit code."""
    return NominalController.run(argv)


if __name__ == "__main__":
    sys.exit(main())
