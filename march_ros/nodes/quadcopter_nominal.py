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

The control law is ``quadcopter_nominal_control`` in
march_ros/nominal_controllers/quadcopter.py (no ROS), with a vectorised
``quadcopter_nominal_control_batch`` for the in-process Monte Carlo. Subscribes ``state`` (march_ros/State), publishes
``nominal_command`` (march_ros/Control, stamp copied from the state).
"""
from __future__ import annotations

import sys

from ..nominal_controllers.quadcopter import QUAD_NOMINAL_DEFAULTS, quadcopter_nominal_control  # the node's ROS-free part
from march_ros.nodes.nominal_node import NominalNode

__all__ = ["QuadcopterNominal", "main"]


class QuadcopterNominal(NominalNode):
    """The ``quadcopter_nominal`` node: publishes the unsafe height law for each state."""

    NODE_NAME = "quadcopter_nominal"
    DEFAULTS = QUAD_NOMINAL_DEFAULTS
    STATE_NAMES = ("z", "v_z", "phi", "omega")
    LAW = "march_ros.nominal_controllers.quadcopter"
    POSITIVE = ("period", "mass", "Iyy", "arm")

    def check(self, p):
        if not p["T_min"] <= p["T_max"]:
            raise ValueError(f"parameter T_min/T_max: need T_min <= T_max, got {p['T_min']} > {p['T_max']}")

    def control(self, x, t):
        return quadcopter_nominal_control(x, t, self.p)


def main(argv: list[str] | None = None) -> int:
    """Run the node (``ros2 run march_ros quadcopter_nominal``); returns the exit code."""
    return QuadcopterNominal.run(argv)


if __name__ == "__main__":
    sys.exit(main())
