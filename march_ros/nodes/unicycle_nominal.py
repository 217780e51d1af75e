"""Node ``unicycle_nominal``: a goal-seeking unicycle controller that ignores obstacles.

It drives toward the waypoints ``waypoints`` (a flat list ``[x1, y1, x2, y2,
...]`` in m) one after another: with the bearing error
``e = wrap(atan2(y_g - y, x_g - x) - theta)`` it commands::

    v     = speed
    omega = clip(k_heading * e, -max_turn_rate, max_turn_rate)

A waypoint counts as reached within ``goal_tolerance`` m; then the next one is
the target (after the last: the first again if ``loop`` is true, else the last
stays the target and the robot circles it, a unicycle with a least forward
speed cannot stop). Obstacles and walls are ignored: keeping off them is the
safety filter's job.

The law is the pure function :func:`goal_seeking_control` (no ROS).
Subscribes ``odom_topic`` (nav_msgs/Odometry, heading from the quaternion) and
publishes one command per odometry message on ``cmd_vel_topic`` (default
``cmd_vel_nominal``; geometry_msgs/Twist, or TwistStamped with ``stamped``
true, stamp copied from the odometry).

Parameters (each has a description; a wrong type, a bad value or an unknown
name stops the node at start with a message naming it): ``waypoints`` ([1.6,
0.0]), ``goal_tolerance`` (m, 0.15), ``speed`` (m/s, 0.22), ``k_heading``
(1/s, 1.5), ``max_turn_rate`` (rad/s, 0.4), ``loop`` (false), ``odom_topic``
('odom'), ``cmd_vel_topic`` ('cmd_vel_nominal'), ``stamped`` (false),
``executor`` ('single').
"""
from __future__ import annotations

import math
import sys

from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node

from march_ros.nodes.executors import run_node
from march_ros.nodes.standard_messages import control_to_twist, odometry_to_state
from march_ros.nodes.parameter_schema import EXECUTOR, Parameter, ParameterSchema
from march_ros.nodes.params import declare_checked
from march_ros.nominal_controllers.unicycle import goal_seeking_control

__all__ = ["UnicycleNominal", "SCHEMA", "WaypointFollower", "parse_waypoints", "main"]

def _waypoints(flat: list) -> None:
    if not flat or len(flat) % 2:
        raise ValueError(f"give [x1, y1, x2, y2, ...] (an even, non-zero count), got {flat}")


#: the parameters of the ``unicycle_nominal`` node
SCHEMA = ParameterSchema("unicycle_nominal", [
    Parameter("waypoints", [1.6, 0.0], "Goals [x1, y1, x2, y2, ...], driven to in order", unit="m",
              check=_waypoints),
    Parameter("goal_tolerance", 0.15, "A waypoint is reached within this distance", unit="m",
              exclusive_minimum=0.0),
    Parameter("speed", 0.22, "Forward speed command", unit="m/s"),
    Parameter("k_heading", 1.5, "Turn-rate gain on the bearing error", unit="1/s", exclusive_minimum=0.0),
    Parameter("max_turn_rate", 0.4, "Turn-rate command bound", unit="rad/s", exclusive_minimum=0.0),
    Parameter("loop", False, "After the last waypoint start again at the first"),
    Parameter("odom_topic", "odom", "nav_msgs/Odometry input", nonempty=True),
    Parameter("cmd_vel_topic", "cmd_vel_nominal", "Command output (geometry_msgs/Twist or TwistStamped)",
              nonempty=True),
    Parameter("stamped", False, "Publish geometry_msgs/TwistStamped instead of Twist"),
    EXECUTOR,
], applies="at start")


def parse_waypoints(flat) -> list[tuple[float, float]]:
    """``[x1, y1, x2, y2, ...]`` as a list of points; ValueError names the parameter."""
    flat = list(flat)
    if not flat or len(flat) % 2:
        raise ValueError(f"parameter waypoints: give [x1, y1, x2, y2, ...] (an even, non-zero count), got {flat}")
    return [(float(flat[i]), float(flat[i + 1])) for i in range(0, len(flat), 2)]


class WaypointFollower:
    """The waypoint sequence and the law (ROS-free): ``command(state)`` advances past reached waypoints."""

    def __init__(self, waypoints, goal_tolerance: float = 0.15, speed: float = 0.22, k_heading: float = 1.5,
                 max_turn_rate: float = 0.4, loop: bool = False):
        self.waypoints = list(waypoints)
        self.tol, self.speed, self.k, self.wmax, self.loop = goal_tolerance, speed, k_heading, max_turn_rate, loop
        self.index = 0
        self.reached = 0

    @property
    def goal(self) -> tuple[float, float]:
        return self.waypoints[self.index]

    def command(self, state) -> tuple[float, float]:
        g = self.goal
        if math.hypot(g[0] - state[0], g[1] - state[1]) <= self.tol:
            if self.index + 1 < len(self.waypoints) or self.loop:
                self.reached += 1
                self.index = (self.index + 1) % len(self.waypoints)
            elif self.reached == self.index:
                self.reached += 1  # the last one: counted once, stays the target
        return goal_seeking_control(state, self.goal, self.speed, self.k, self.wmax)


class UnicycleNominal(Node):
    """The ``unicycle_nominal`` node: drives to its waypoints from Odometry, publishes Twist."""

    def __init__(self):
        super().__init__("unicycle_nominal")
        p = declare_checked(self, SCHEMA)
        self.law = WaypointFollower(parse_waypoints(p["waypoints"]), p["goal_tolerance"], p["speed"],
                                    p["k_heading"], p["max_turn_rate"], p["loop"])
        self.stamped = p["stamped"]
        self.msg_type = TwistStamped if self.stamped else Twist
        self.pub = self.create_publisher(self.msg_type, p["cmd_vel_topic"], 10)
        self.create_subscription(Odometry, p["odom_topic"], self.on_odom, 10)
        self.logged = 0
        self.get_logger().info(f"unicycle_nominal ready: {p['odom_topic']} -> {p['cmd_vel_topic']} "
                               f"waypoints={self.law.waypoints} speed={p['speed']}")

    def on_odom(self, msg):
        try:
            x = odometry_to_state(msg)
        except ValueError as exc:
            self.get_logger().warning(f"ignoring odometry: {exc}", throttle_duration_sec=5.0)
            return
        if not all(math.isfinite(v) for v in x):
            self.get_logger().warning(f"ignoring odometry: state {x} is not finite", throttle_duration_sec=5.0)
            return
        u = self.law.command(x)
        if self.law.reached > self.logged:
            self.logged = self.law.reached
            self.get_logger().info(f"waypoint reached at ({x[0]:.3f}, {x[1]:.3f}); next {self.law.goal}")
        out = control_to_twist(u, self.msg_type())
        if self.stamped:
            out.header.stamp = msg.header.stamp
            out.header.frame_id = msg.child_frame_id
        self.pub.publish(out)


def main(argv: list[str] | None = None) -> int:
    """Run the node (``ros2 run march_ros unicycle_nominal``); returns the exit code."""
    return run_node("unicycle_nominal", UnicycleNominal, argv)


if __name__ == "__main__":
    sys.exit(main())
