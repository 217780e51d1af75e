"""The ROS side shared by the nominal controller nodes (``nominal_controller``, ``quadcopter_nominal``).

:class:`NominalNode` declares the law's parameters, subscribes ``state``
(march_ros/State) and publishes one ``nominal_command`` (march_ros/Control,
stamp copied from the state) per state; ``t`` is the time from the state
stamps since the plant started moving (the clock is re-anchored while the
received state still equals the first one). A subclass gives the parameter
check (:meth:`NominalNode.check`) and the ROS-free control law
(:meth:`NominalNode.control`).

Like :mod:`march_ros.nodes.simulated_plant`, this module needs rclpy when
imported, so only node entry points (``main()``) import it.
"""
from __future__ import annotations

import math

import numpy as np
from rclpy.node import Node

from march_ros.msg import Control, State
from march_ros.nodes.executors import run_node
from march_ros.nodes.parameter_schema import EXECUTOR, Parameter, ParameterSchema
from march_ros.nodes.params import declare_checked

__all__ = ["NominalNode"]


class NominalNode(Node):
    """A nominal controller node; subclasses set the class attributes and implement check and control."""

    #: node name (also the prefix of the log line ``<name> ready: ...``)
    NODE_NAME: str = ""
    #: the law's parameters and their defaults (each declared as a float ROS parameter)
    DEFAULTS: dict = {}
    #: names of the state entries, for the warning about a malformed state
    STATE_NAMES: tuple = ()
    #: where the law is documented (its ROS-free module)
    LAW: str = ""
    #: law parameters that must be > 0
    POSITIVE: tuple = ()

    @classmethod
    def schema(cls) -> ParameterSchema:
        """The node's parameters: the law's (:attr:`DEFAULTS`, floats), the two topics, the executor."""
        return ParameterSchema(cls.NODE_NAME, [
            *(Parameter(key, float(default), f"Nominal law parameter {key} ({cls.LAW})",
                        exclusive_minimum=0.0 if key in cls.POSITIVE else None)
              for key, default in cls.DEFAULTS.items()),
            Parameter("state_topic", "state", "march_ros/State input", nonempty=True),
            Parameter("command_topic", "nominal_command", "march_ros/Control output (the unsafe nominal)",
                      nonempty=True),
            EXECUTOR,
        ], applies="at start")

    def __init__(self):
        super().__init__(self.NODE_NAME)
        values = declare_checked(self, self.schema())
        self.p = {key: values[key] for key in self.DEFAULTS}
        self.check(self.p)
        state_topic, cmd_topic = values["state_topic"], values["command_topic"]
        self.t0 = None
        self.x_first = None
        self.pub = self.create_publisher(Control, cmd_topic, 10)
        self.create_subscription(State, state_topic, self.on_state, 10)
        self.get_logger().info(f"{self.NODE_NAME} ready: {state_topic} -> {cmd_topic}, {self.p}")

    def check(self, p: dict) -> None:
        """Raise ValueError (naming the parameters) if the law's parameters ``p`` do not fit together (each one
        on its own is checked by the schema)."""

    def control(self, x: list, t: float):
        """The command (a number or a sequence) at state ``x`` and law time ``t`` (the ROS-free law)."""
        raise NotImplementedError

    def on_state(self, msg):
        x = list(msg.x)
        n = len(self.STATE_NAMES)
        if len(x) != n or not all(math.isfinite(v) for v in x):
            self.get_logger().warning(f"state.x must be {n} finite numbers ({', '.join(self.STATE_NAMES)}), "
                                   f"got {x}", throttle_duration_sec=5.0)
            return
        t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        if self.t0 is None or x == self.x_first:
            self.t0, self.x_first = t, x
        out = Control()
        out.header.stamp = msg.header.stamp
        out.u = [float(v) for v in np.atleast_1d(self.control(x, t - self.t0))]
        self.pub.publish(out)

    @classmethod
    def run(cls, argv: list[str] | None = None) -> int:
        """Run this controller as a node process (see :func:`march_ros.nodes.executors.run_node`)."""
        return run_node(cls.NODE_NAME, cls, argv)
