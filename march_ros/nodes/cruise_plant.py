"""Node ``cruise_plant``: simulates the cruise (ACC) double integrator.

State ``x = (v, r)``: ``v' = u / m``, ``r' = -v``. Each timer tick (``rate``
Hz, step ``dt = 1 / rate`` of simulated time, so simulated time runs at wall
speed) integrates **exactly** over the step with the held control (the
double integrator under a constant force has a closed form, see
:func:`cruise_step`), then publishes ``state`` (march_ros/State, stamped with
the node clock).

Command handling (subscribes ``command_topic``, default ``safe_command``; remap
it to ``nominal_command`` to run without the filter): zero-order hold of the
last command; **u = 0 before the first command and when the last command was
received more than ``command_timeout`` s ago** (wall time of receipt, so
pipeline latency does not count); commands are clamped to ``|u| <= u_max``
(a clamp is counted). Malformed commands (wrong length, NaN) are ignored and
counted.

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

import json
import math
import sys
import time

import numpy as np
from march_ros.nodes.executors import run_node

__all__ = ["cruise_step", "cruise_step_batch", "PLANT_DEFAULTS", "main"]

PLANT_DEFAULTS = {"mass": 1650.0, "u_max": 4855.95, "r_min": 40.0, "r_max": 60.0}


def cruise_step(x, u: float, dt: float, mass: float = 1650.0) -> tuple[float, float]:
    """Exact step of ``v' = u/m, r' = -v`` over ``dt`` with constant ``u``."""
    a = u / mass
    v, r = float(x[0]), float(x[1])
    return v + a * dt, r - v * dt - 0.5 * a * dt * dt


def cruise_step_batch(x: np.ndarray, u: np.ndarray, dt: float, mass: float = 1650.0) -> np.ndarray:
    """Vectorised :func:`cruise_step` for states (k, 2) and controls (k,)."""
    a = np.asarray(u, dtype=float) / mass
    v, r = x[:, 0], x[:, 1]
    return np.column_stack([v + a * dt, r - v * dt - 0.5 * a * dt * dt])


def main(argv: list[str] | None = None) -> int:
    from march_ros.ros_env import apply_loopback_env

    apply_loopback_env()
    import rclpy
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.node import Node
    from std_msgs.msg import UInt64

    from march_ros.msg import Control, State

    class CruisePlant(Node):
        def __init__(self):
            super().__init__("cruise_plant")

            def dp(name, default, desc):
                return self.declare_parameter(name, default, ParameterDescriptor(description=desc)).value

            self.rate = float(dp("rate", 100.0, "integration and publishing rate (Hz); dt = 1/rate"))
            x0 = [float(v) for v in dp("initial_state", [0.0, 50.0], "initial (v [m/s], r [m])")]
            self.mass = float(dp("mass", PLANT_DEFAULTS["mass"], "vehicle mass (kg)"))
            self.u_max = float(dp("u_max", PLANT_DEFAULTS["u_max"], "force bound |u| <= u_max (N)"))
            self.r_min = float(dp("r_min", PLANT_DEFAULTS["r_min"], "safe band lower gap (m)"))
            self.r_max = float(dp("r_max", PLANT_DEFAULTS["r_max"], "safe band upper gap (m)"))
            self.timeout = float(dp("command_timeout", 0.2, "u = 0 if the last command is older (s)"))
            self.duration = float(dp("duration", 0.0, "simulated seconds to run (0 = forever)"))
            self.wait = bool(dp("wait_for_command", False, "hold the initial state until a command arrives"))
            self.log_file = str(dp("log_file", "", "CSV trajectory file written at the end ('' = none)"))
            cmd_topic = dp("command_topic", "safe_command", "command topic (remap to run without filter)")
            state_topic = dp("state_topic", "state", "state topic")
            if self.rate <= 0 or self.mass <= 0 or self.u_max <= 0 or len(x0) != 2 \
                    or not all(math.isfinite(v) for v in x0):
                raise ValueError("cruise_plant: need rate > 0, mass > 0, u_max > 0 and "
                                 "initial_state = [v, r] finite")
            self.dt = 1.0 / self.rate
            self.x = (x0[0], x0[1])
            self.t = 0.0
            self.steps = 0
            self.u_cmd = None
            self.t_cmd = -math.inf
            self.started = not self.wait
            self.done = False
            self.stats = {"violations": 0, "first_violation_t": None, "clamped": 0, "bad_commands": 0,
                          "timeouts": 0, "commands": 0}
            self.rmin = self.rmax = x0[1]
            self.traj = [(0.0, x0[0], x0[1], 0.0)]
            self.latency_ns = []
            self.wall_start = None
            self.pub = self.create_publisher(State, state_topic, 10)
            self.pub_v = self.create_publisher(UInt64, "violations", 10)
            self.create_subscription(Control, cmd_topic, self.on_cmd, 10)
            self.timer = self.create_timer(self.dt, self.tick)
            self.get_logger().info(f"cruise_plant: x0={x0} rate={self.rate} Hz command={cmd_topic} "
                                   f"wait_for_command={self.wait} duration={self.duration}")
            self.publish_state()

        def on_cmd(self, msg):
            u = list(msg.u)
            if len(u) != 1 or not math.isfinite(u[0]):
                self.stats["bad_commands"] += 1
                self.get_logger().warn(f"ignoring command u={u}: need 1 finite entry",
                                       throttle_duration_sec=5.0)
                return
            self.u_cmd = u[0]
            self.t_cmd = time.monotonic()
            st = msg.header.stamp
            if st.sec or st.nanosec:  # state stamp copied by the filter -> loop latency
                now = self.get_clock().now().nanoseconds
                self.latency_ns.append(now - (st.sec * 1_000_000_000 + st.nanosec))
            self.stats["commands"] += 1
            if not self.started:
                self.started = True
                self.get_logger().info("first command received: starting the simulation")

        def publish_state(self):
            m = State()
            m.header.stamp = self.get_clock().now().to_msg()
            m.x = [float(self.x[0]), float(self.x[1])]
            self.pub.publish(m)

        def tick(self):
            if self.done:
                return
            if not self.started:
                self.publish_state()
                return
            if self.wall_start is None:
                self.wall_start = time.monotonic()
                self.latency_ns.clear()
            u = self.u_cmd
            if u is None or time.monotonic() - self.t_cmd > self.timeout:
                if u is not None:
                    self.stats["timeouts"] += 1
                u = 0.0
            if abs(u) > self.u_max:
                self.stats["clamped"] += 1
                u = math.copysign(self.u_max, u)
            self.x = cruise_step(self.x, u, self.dt, self.mass)
            self.t += self.dt
            self.steps += 1
            r = self.x[1]
            self.rmin, self.rmax = min(self.rmin, r), max(self.rmax, r)
            if r < self.r_min or r > self.r_max:
                self.stats["violations"] += 1
                if self.stats["first_violation_t"] is None:
                    self.stats["first_violation_t"] = round(self.t, 4)
                    self.get_logger().warn(f"VIOLATION at t={self.t:.2f} s: r={r:.3f} outside "
                                           f"[{self.r_min}, {self.r_max}]")
            self.traj.append((self.t, self.x[0], r, u))
            self.publish_state()
            self.pub_v.publish(UInt64(data=self.stats["violations"]))
            if self.duration > 0 and self.t >= self.duration - 1e-9:
                self.finish()

        def summary(self) -> dict:
            wall = time.monotonic() - self.wall_start if self.wall_start is not None else 0.0
            lat = np.array(self.latency_ns, dtype=float) * 1e-6
            return {"steps": self.steps, "sim_time": round(self.t, 6), "min_r": self.rmin, "max_r": self.rmax,
                    "final_state": list(self.x), **self.stats,
                    "wall_time": round(wall, 4), "achieved_rate_hz": round(self.steps / wall, 2) if wall else 0.0,
                    "latency_ms_p50": round(float(np.percentile(lat, 50)), 4) if lat.size else None,
                    "latency_ms_p99": round(float(np.percentile(lat, 99)), 4) if lat.size else None,
                    "latency_samples": int(lat.size)}

        def finish(self):
            self.done = True
            if self.log_file:
                with open(self.log_file, "w") as fh:
                    fh.write("t,v,r,u\n")
                    for row in self.traj:
                        fh.write(",".join(f"{v:.9g}" for v in row) + "\n")
            print("PLANT_SUMMARY " + json.dumps(self.summary()), flush=True)

    def _finish(node):
        if not node.done:
            node.finish()

    return run_node("cruise_plant", CruisePlant, argv, on_exit=_finish)


if __name__ == "__main__":
    sys.exit(main())
