"""Node ``cruise_plant``: simulates the cruise (ACC) double integrator.

State ``x = (v, r)``: ``v' = u / m``, ``r' = -v``. Each timer tick (``rate``
Hz, step ``dt = 1 / rate`` of simulated time, so simulated time runs at wall
speed) integrates **exactly** over the step with the held control (the
double integrator under a constant force has a closed form, see
:func:`cruise_step`), then publishes ``state`` (march_ros/State, stamped with
the node clock).

Command handling (subscribes ``command_topic``, default ``safe_command``; remap
it to ``nominal_command`` to run without the filter): zero-order hold of the
last command; commands are clamped to ``|u| <= u_max`` (a clamp is counted).
Malformed commands (wrong length, NaN) are ignored and counted.

**Watchdog.** Before the first command and whenever the last command was
received more than ``command_timeout`` s ago (wall time of receipt, so pipeline
latency does not count) the plant applies its own safe action,
``timeout_action``: ``brake`` (default) brakes toward zero closing speed,
``u = -clip(m v / dt, -b, b)`` with ``b = brake_fraction * u_max``
(:func:`brake_command`): full braking until the step that reaches ``v = 0``
exactly, then ``u = 0``, no overshoot. For a double integrator whose only
constraint is the gap, full braking is the viability strategy: from every
state of the viability kernel of ``r_min <= r <= r_max`` it keeps the gap in
the band (``brake_fraction < 1`` gives that up for comfort). ``zero`` coasts
(u = 0, the behaviour without a watchdog). Timeouts are counted per step
(``timeouts``) and per episode (``timeout_episodes``), and every episode is
logged (``WATCHDOG: ...``).

With ``wait_for_command`` true the plant republishes the initial state without
integrating until the first command arrives (so a test or demo starts once the
loop is connected). After ``duration`` s of simulated time (0 = forever) it
stops integrating, prints ``PLANT_SUMMARY {json}`` (steps, min/max r,
violations of r_min <= r <= r_max, achieved rate, and the p50/p99 latency
from the state stamp carried by each received command to its receipt) and writes the trajectory to
``log_file`` (CSV t,v,r,u) when set. The violation count is also published on
``violations`` (std_msgs/UInt64) every step.
"""
from __future__ import annotations

import sys

from ..plants.cruise import PLANT_DEFAULTS, cruise_step, brake_command  # the node's ROS-free part
from march_ros.nodes.parameter_schema import Parameter
from march_ros.nodes.simulated_plant import SimulatedPlant

__all__ = ["CruisePlant", "main"]


class CruisePlant(SimulatedPlant):
    """The ``cruise_plant`` node: the cruise plant simulated at ``rate`` Hz (module docstring)."""

    NODE_NAME = "cruise_plant"
    INITIAL_STATE = [0.0, 50.0]
    INITIAL_STATE_DESC = "Initial (v [m/s], r [m])"
    TIMEOUT_DESC = "The watchdog (timeout_action) acts when the last command is older than this"
    COMMAND_HINT = "1 finite entry"
    CSV_HEADER = "t,v,r,u"
    WATCHED = ("r", 1)
    MODEL_PARAMETERS = (
        Parameter("mass", PLANT_DEFAULTS["mass"], "Vehicle mass", unit="kg", exclusive_minimum=0.0),
        Parameter("u_max", PLANT_DEFAULTS["u_max"], "Force bound |u| <= u_max", unit="N", exclusive_minimum=0.0),
        Parameter("r_min", PLANT_DEFAULTS["r_min"], "Lower gap of the safe band (counted as violations below)",
                  unit="m"),
        Parameter("r_max", PLANT_DEFAULTS["r_max"], "Upper gap of the safe band", unit="m"),
        Parameter("timeout_action", "brake", "Watchdog on a command timeout: brake (toward zero closing speed) "
                  "or zero (coast)", choices=("brake", "zero")),
        Parameter("brake_fraction", 1.0, "Watchdog brake force as a fraction of u_max", exclusive_minimum=0.0,
                  maximum=1.0),
    )

    def configure(self, x0):
        p = self.params
        self.mass, self.u_max, self.r_min, self.r_max = p["mass"], p["u_max"], p["r_min"], p["r_max"]
        if not self.r_min < self.r_max:
            raise ValueError(f"parameter r_min/r_max: need r_min < r_max, got {self.r_min} >= {self.r_max}")
        self.timeout_action, self.brake_fraction = p["timeout_action"], p["brake_fraction"]
        self.WATCHDOG_DESC = (f"brake toward v = 0 with up to {self.brake_fraction * self.u_max:.6g} N"
                              if self.timeout_action == "brake" else "u = 0")
        self.u_idle, self.u_lo, self.u_hi = [0.0], -self.u_max, self.u_max
        self.band = (self.r_min, self.r_max)
        return x0

    def watchdog(self, x):
        if self.timeout_action == "zero":
            return [0.0]
        return [brake_command(x[0], self.dt, self.mass, self.brake_fraction * self.u_max)]

    def step(self, x, u, dt):
        return cruise_step(x, u[0], dt, self.mass)


def main(argv: list[str] | None = None) -> int:
    """Run the node (``ros2 run march_ros cruise_plant``); returns the exit code."""
    return CruisePlant.run(argv)


if __name__ == "__main__":
    sys.exit(main())
