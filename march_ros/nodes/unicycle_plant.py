"""Node ``unicycle_plant``: a simulated unicycle ground robot with standard ROS interfaces.

State ``(x, y, theta)``: ``x' = v cos(theta)``, ``y' = v sin(theta)``,
``theta' = omega`` (:class:`march_ros.systems.Unicycle`). Each timer tick
(``rate`` Hz, step ``dt = 1 / rate`` of simulated time) integrates **exactly**
over the step with the held control (a constant ``(v, omega)`` drives an arc of
a circle, or a straight line for ``omega = 0``: :func:`unicycle_step`), then
publishes ``nav_msgs/Odometry`` on ``odom_topic`` (pose with the heading as a
quaternion about z, twist = the applied ``(v, omega)`` in the body frame,
``header.frame_id`` = ``frame_id``, ``child_frame_id`` = ``child_frame_id``,
stamped with the node clock).

The system parameters (speed and turn-rate bounds, walls) and the obstacles
(circles and boxes) come from the problem file ``config`` (default
``unicycle.yaml``, looked up as given, then next to the shipped configs).

Commands: ``geometry_msgs/Twist`` on ``cmd_vel_topic`` (``TwistStamped`` with
``stamped: true``); ``linear.x`` is ``v`` and ``angular.z`` is ``omega``, each
clipped to the system's bounds ``v_min <= v <= v_max``, ``|omega| <=
omega_max`` (a clip is counted); non-finite commands are ignored and counted.
Zero-order hold of the last command.

**Watchdog**: before the first command and whenever the last one was received
more than ``command_timeout`` s ago (wall time of receipt), the plant holds the
safe action of a Dubins car: the least forward speed and the full turn rate
(``(v_min, watchdog_turn * omega_max)``, the tightest circle, radius
``v_min / omega_max``). Each timeout episode is logged (start and end) and
counted.

**Collisions**: the failure margin ``min(distance to the walls, signed distance
to the obstacles)`` is evaluated at every step; a step with margin < 0 is a
collision. The count is published on ``collisions_topic`` (std_msgs/UInt64)
every step, and each collision episode is logged.

With ``wait_for_command`` true the plant republishes the initial state without
integrating until the first command arrives. After ``duration`` s of simulated
time (0 = forever) it stops integrating, prints ``PLANT_SUMMARY {json}``
(steps, collisions, collision episodes, least margin, timeouts, clips, final
state) and writes the trajectory to ``log_file`` (CSV t,x,y,theta,v,omega,margin)
when set.

Parameters (each has a description, ``ros2 param describe``; a value of the
wrong type, a bad value or an unknown parameter name stops the node at start
with a message naming it):

``rate`` (Hz, 50), ``initial_state`` ([x m, y m, theta rad], [-1.2, 0.0, 0.0]),
``command_timeout`` (s, 0.5), ``duration`` (s, 0 = forever), ``wait_for_command``
(false), ``log_file`` (''), ``config`` ('unicycle.yaml'), ``watchdog_turn`` (+1 =
left, -1 = right), ``odom_topic`` ('odom'), ``cmd_vel_topic`` ('cmd_vel'),
``stamped`` (false), ``collisions_topic`` ('collisions'), ``frame_id`` ('odom'),
``extra_obstacles`` ('[]': a JSON list of more obstacles for the collision count),
``child_frame_id`` ('base_link'), ``executor`` ('single').
"""
from __future__ import annotations

import json
import math
import sys
import time

from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from std_msgs.msg import UInt64

from march_ros.nodes.executors import run_node
from march_ros.nodes.parameter_schema import EXECUTOR, Parameter, ParameterSchema
from march_ros.nodes.params import declare_checked
from march_ros.nodes.simulated_plant import accept_command, finish_run
from march_ros.nodes.standard_messages import quaternion_from_yaw
from march_ros.plants.unicycle import UnicycleModel, unicycle_step, watchdog_action

__all__ = ["UnicyclePlant", "SCHEMA", "main"]


def _extra_obstacles(text: str) -> None:
    try:
        json.loads(text or "[]")
    except json.JSONDecodeError as exc:
        raise ValueError(f"not JSON ({exc}); give a list like [{{\"name\": \"crate\", \"box\": ...}}]") from None


#: the parameters of the ``unicycle_plant`` node
SCHEMA = ParameterSchema("unicycle_plant", [
    Parameter("rate", 50.0, "Integration and publishing rate; dt = 1/rate of simulated time", unit="Hz",
              exclusive_minimum=0.0),
    Parameter("initial_state", [-1.2, 0.0, 0.0], "Initial (x [m], y [m], theta [rad])", length=3),
    Parameter("command_timeout", 0.5, "Watchdog: the safe action is held if the last command is older",
              unit="s", exclusive_minimum=0.0),
    Parameter("duration", 0.0, "Simulated time to run; 0 = forever", unit="s", minimum=0.0),
    Parameter("wait_for_command", False, "Hold the initial state until a command arrives"),
    Parameter("log_file", "", "CSV trajectory file t,x,y,theta,v,omega,margin written at the end; empty = none"),
    Parameter("config", "unicycle.yaml", "Problem file with the system parameters and the obstacles",
              nonempty=True),
    Parameter("extra_obstacles", "[]", "More obstacles for the collision count, a JSON list in the problem "
              "file's form (e.g. ones a run adds to the refiner later; counted from the start)",
              check=_extra_obstacles),
    Parameter("watchdog_turn", 1.0, "Turn direction of the watchdog's tightest circle: 1 = left, -1 = right",
              choices=(1.0, -1.0)),
    Parameter("odom_topic", "odom", "nav_msgs/Odometry output", nonempty=True),
    Parameter("cmd_vel_topic", "cmd_vel", "Command input (geometry_msgs/Twist, or TwistStamped if stamped)",
              nonempty=True),
    Parameter("stamped", False, "Commands are geometry_msgs/TwistStamped instead of Twist"),
    Parameter("collisions_topic", "collisions", "std_msgs/UInt64 count of steps with failure margin < 0",
              nonempty=True),
    Parameter("frame_id", "odom", "header.frame_id of the odometry (the world frame)"),
    Parameter("child_frame_id", "base_link", "child_frame_id of the odometry (the robot frame)"),
    EXECUTOR,
], applies="at start")


class UnicyclePlant(Node):
    """The ``unicycle_plant`` node: the Dubins car simulated exactly, Odometry out, Twist in."""

    def __init__(self):
        super().__init__("unicycle_plant")
        p = declare_checked(self, SCHEMA)
        self.p = p
        extra = json.loads(p["extra_obstacles"] or "[]")
        try:
            self.model = UnicycleModel(p["config"], extra if isinstance(extra, list) else [extra])
        except (OSError, ValueError) as exc:
            raise ValueError(f"parameter config/extra_obstacles: {exc}") from None
        self.dt = 1.0 / p["rate"]
        self.u_safe = watchdog_action(self.model.system, p["watchdog_turn"])
        x0 = p["initial_state"]
        self.x = (x0[0], x0[1], (x0[2] + math.pi) % (2 * math.pi) - math.pi)
        self.u_applied = list(self.u_safe)
        self.t = 0.0
        self.steps = 0
        self.u_cmd = None
        self.t_cmd = -math.inf
        self.started = not p["wait_for_command"]
        self.done = False
        self.in_timeout = False
        self.colliding = False
        self.margin = self.model.margin(self.x)
        self.min_margin = self.margin
        self.stats = {"collisions": 0, "collision_episodes": 0, "first_collision_t": None, "clipped": 0,
                      "bad_commands": 0, "timeouts": 0, "timeout_episodes": 0, "commands": 0}
        self.traj = [(0.0, *self.x, *self.u_applied, self.margin)]
        self.wall_start = None
        self.stamped = p["stamped"]
        self.pub = self.create_publisher(Odometry, p["odom_topic"], 10)
        self.pub_c = self.create_publisher(UInt64, p["collisions_topic"], 10)
        self.create_subscription(TwistStamped if self.stamped else Twist, p["cmd_vel_topic"], self.on_cmd, 10)
        self.timer = self.create_timer(self.dt, self.tick)
        sysp = self.model.system.params
        self.get_logger().info(
            f"unicycle_plant: x0={list(self.x)} rate={p['rate']} Hz cmd_vel={p['cmd_vel_topic']} "
            f"({'TwistStamped' if self.stamped else 'Twist'}) odom={p['odom_topic']} "
            f"v in [{sysp['v_min']}, {sysp['v_max']}] |omega| <= {sysp['omega_max']} "
            f"obstacles={[o.name for o in self.model.obstacles]} watchdog={list(self.u_safe)} "
            f"wait_for_command={p['wait_for_command']} duration={p['duration']}")
        self.publish_odom()

    def on_cmd(self, msg):
        tw = msg.twist if self.stamped else msg
        u = [tw.linear.x, tw.angular.z]
        if not all(math.isfinite(v) for v in u):
            self.stats["bad_commands"] += 1
            self.get_logger().warning(f"ignoring command (v, omega)={u}: must be finite", throttle_duration_sec=5.0)
            return
        accept_command(self, u)

    def publish_odom(self):
        m = Odometry()
        m.header.stamp = self.get_clock().now().to_msg()
        m.header.frame_id = self.p["frame_id"]
        m.child_frame_id = self.p["child_frame_id"]
        pose = m.pose.pose
        pose.position.x, pose.position.y = float(self.x[0]), float(self.x[1])
        q = quaternion_from_yaw(self.x[2])
        pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = q
        m.twist.twist.linear.x = float(self.u_applied[0])
        m.twist.twist.angular.z = float(self.u_applied[1])
        self.pub.publish(m)

    def tick(self):
        if self.done:
            return
        if not self.started:
            self.publish_odom()
            return
        if self.wall_start is None:
            self.wall_start = time.monotonic()
        stale = self.u_cmd is None or time.monotonic() - self.t_cmd > self.p["command_timeout"]
        if stale:
            u = list(self.u_safe)
            if self.u_cmd is not None:
                self.stats["timeouts"] += 1
            if not self.in_timeout:
                self.in_timeout = True
                self.stats["timeout_episodes"] += 1
                why = "no command yet" if self.u_cmd is None else \
                    f"last command {time.monotonic() - self.t_cmd:.2f} s old"
                self.get_logger().warning(f"WATCHDOG at t={self.t:.2f} s ({why}): holding the tightest circle "
                                       f"(v, omega)={list(self.u_safe)}")
        else:
            if self.in_timeout:
                self.in_timeout = False
                self.get_logger().info(f"WATCHDOG end at t={self.t:.2f} s: commands again")
            u, clipped = self.model.clip(self.u_cmd)
            if clipped:
                self.stats["clipped"] += 1
        self.u_applied = u
        self.x = unicycle_step(self.x, u, self.dt)
        self.t += self.dt
        self.steps += 1
        self.margin = self.model.margin(self.x)
        self.min_margin = min(self.min_margin, self.margin)
        if self.margin < 0:
            self.stats["collisions"] += 1
            if not self.colliding:
                self.colliding = True
                self.stats["collision_episodes"] += 1
                if self.stats["first_collision_t"] is None:
                    self.stats["first_collision_t"] = round(self.t, 4)
                self.get_logger().warning(f"COLLISION at t={self.t:.2f} s: (x, y, theta)="
                                       f"({self.x[0]:.3f}, {self.x[1]:.3f}, {self.x[2]:.3f}) "
                                       f"margin={self.margin:.4f} m")
        elif self.colliding:
            self.colliding = False
            self.get_logger().info(f"collision episode ends at t={self.t:.2f} s")
        self.traj.append((self.t, *self.x, *u, self.margin))
        self.publish_odom()
        self.pub_c.publish(UInt64(data=self.stats["collisions"]))
        if self.p["duration"] > 0 and self.t >= self.p["duration"] - 1e-9:
            self.finish()

    def summary(self) -> dict:
        wall = time.monotonic() - self.wall_start if self.wall_start is not None else 0.0
        return {"steps": self.steps, "sim_time": round(self.t, 6), "final_state": list(self.x),
                "min_margin": self.min_margin, **self.stats, "wall_time": round(wall, 4),
                "achieved_rate_hz": round(self.steps / wall, 2) if wall else 0.0}

    def finish(self):
        finish_run(self, self.p["log_file"], "t,x,y,theta,v,omega,margin")

    def finish_once(self):
        if not self.done:
            self.finish()


def main(argv: list[str] | None = None) -> int:
    """Run the node (``ros2 run march_ros unicycle_plant``); returns the exit code."""
    return run_node("unicycle_plant", UnicyclePlant, argv, on_exit=UnicyclePlant.finish_once)


if __name__ == "__main__":
    sys.exit(main())
