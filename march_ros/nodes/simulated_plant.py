"""The ROS side shared by the simulated plant nodes (``cruise_plant``, ``quadcopter_plant``).

:class:`SimulatedPlant` holds the parameters, command handling (zero-order
hold, timeout, clamping, malformed commands), the timer step, the violation
count, the ``PLANT_SUMMARY`` line and the CSV log; a subclass gives the model:
its own parameters (:meth:`SimulatedPlant.configure`), one step of its ROS-free
core (:meth:`SimulatedPlant.step`) and the safe band of one coordinate
(:meth:`SimulatedPlant.violation`). The behaviour is described in the plant
modules' docstrings.

This module imports rclpy at module level: import it only from a node's
``main()`` (never from the
numerical core, which must import without ROS).
"""
from __future__ import annotations

import json
import math
import time

import numpy as np
from rclpy.node import Node
from std_msgs.msg import UInt64

from march_ros.msg import Control, State
from march_ros.nodes.executors import run_node
from march_ros.nodes.parameter_schema import EXECUTOR, Parameter, ParameterSchema
from march_ros.nodes.params import declare_checked

__all__ = ["SimulatedPlant", "accept_command", "finish_run"]


def accept_command(plant, u: list) -> None:
    """Take a checked command ``u`` into ``plant`` (a plant node): held from now, counted, and the first one
    starts the simulation (the plants' common command bookkeeping: ``u_cmd``, ``t_cmd``, ``stats``,
    ``started``)."""
    plant.u_cmd = u
    plant.t_cmd = time.monotonic()
    plant.stats["commands"] += 1
    if not plant.started:
        plant.started = True
        plant.get_logger().info("first command received: starting the simulation")


def finish_run(plant, log_file: str, csv_header: str) -> None:
    """End ``plant``'s run: no more steps, the trajectory ``plant.traj`` written to ``log_file`` (if set) under
    ``csv_header``, and the ``PLANT_SUMMARY {json}`` line the launcher waits for."""
    plant.done = True
    if log_file:
        with open(log_file, "w") as fh:
            fh.write(csv_header + "\n")
            for row in plant.traj:
                fh.write(",".join(f"{v:.9g}" for v in row) + "\n")
    print("PLANT_SUMMARY " + json.dumps(plant.summary()), flush=True)


class SimulatedPlant(Node):
    """A plant node; subclasses set the class attributes and implement configure and step."""

    #: node name (also the prefix of the start log line ``<name>: x0=...``)
    NODE_NAME: str = ""
    #: default and description of the parameter ``initial_state``
    INITIAL_STATE: list = []
    INITIAL_STATE_DESC: str = ""
    #: description of the parameter ``command_timeout``
    TIMEOUT_DESC: str = ""
    #: what a command must hold, for the warning about a malformed one
    COMMAND_HINT: str = ""
    #: what the watchdog applies (for the log line of a command timeout)
    WATCHDOG_DESC: str = "u_idle"
    #: first line of the CSV log (t, the state, the applied control)
    CSV_HEADER: str = ""
    #: name and index of the coordinate kept in ``self.band`` (summary ``min_<name>``/``max_<name>``)
    WATCHED: tuple = ("", 0)
    #: the model's own parameters (after the common ones of :meth:`schema`)
    MODEL_PARAMETERS: tuple = ()

    @classmethod
    def schema(cls) -> ParameterSchema:
        """The node's parameters: the plants' common ones, then :attr:`MODEL_PARAMETERS`, then the executor."""
        return ParameterSchema(cls.NODE_NAME, [
            Parameter("rate", 100.0, "Integration and publishing rate; dt = 1/rate of simulated time", unit="Hz",
                      exclusive_minimum=0.0),
            Parameter("initial_state", list(cls.INITIAL_STATE), cls.INITIAL_STATE_DESC,
                      length=len(cls.INITIAL_STATE)),
            Parameter("command_timeout", 0.2, cls.TIMEOUT_DESC, unit="s", exclusive_minimum=0.0),
            Parameter("duration", 0.0, "Simulated time to run; 0 = forever", unit="s", minimum=0.0),
            Parameter("wait_for_command", False, "Hold the initial state until a command arrives"),
            Parameter("log_file", "", "CSV trajectory file written at the end; empty = none"),
            Parameter("command_topic", "safe_command", "march_ros/Control input (remap to nominal_command to run "
                      "without the filter)", nonempty=True),
            Parameter("state_topic", "state", "march_ros/State output", nonempty=True),
            *cls.MODEL_PARAMETERS,
            EXECUTOR,
        ], applies="at start")

    def __init__(self):
        super().__init__(self.NODE_NAME)
        self.params = p = declare_checked(self, self.schema())
        self.rate, self.timeout, self.duration = p["rate"], p["command_timeout"], p["duration"]
        self.wait, self.log_file = p["wait_for_command"], p["log_file"]
        cmd_topic, state_topic = p["command_topic"], p["state_topic"]
        x0 = self.configure(list(p["initial_state"]))
        self.dt = 1.0 / self.rate
        self.x = tuple(x0)
        self.t = 0.0
        self.steps = 0
        self.u_cmd = None
        self.t_cmd = -math.inf
        self.started = not self.wait
        self.done = False
        self.stats = {"violations": 0, "first_violation_t": None, "clamped": 0, "bad_commands": 0,
                      "timeouts": 0, "timeout_episodes": 0, "commands": 0}
        self._in_timeout = False
        self._violating = False
        self.wmin = self.wmax = x0[self.WATCHED[1]]
        self.traj = [(0.0, *x0, *self.u_idle)]
        self.latency_ns = []
        self.wall_start = None
        self.pub = self.create_publisher(State, state_topic, 10)
        self.pub_v = self.create_publisher(UInt64, "violations", 10)
        self.create_subscription(Control, cmd_topic, self.on_cmd, 10)
        self.timer = self.create_timer(self.dt, self.tick)
        self.get_logger().info(f"{self.NODE_NAME}: x0={x0} rate={self.rate} Hz command={cmd_topic} "
                               f"wait_for_command={self.wait} duration={self.duration}")
        self.publish_state()

    # ------------------------------------------------------------ the model (subclass)
    def configure(self, x0: list) -> list:
        """Check the model's parameters ``self.params`` together (ValueError names a bad one); return x0.

        Must set ``self.u_idle`` (a control of the right length, the watchdog's
        default; its length is the control dimension), ``self.u_lo`` /
        ``self.u_hi`` (clamp bounds of every control entry) and ``self.band``
        (``(lo, hi)`` of the coordinate ``WATCHED``).
        """
        raise NotImplementedError

    def watchdog(self, x: tuple) -> list:
        """The plant's watchdog: the safe action held before the first command and whenever the last
        command is older than ``command_timeout`` (a state feedback of the plant's own; default u_idle)."""
        return list(self.u_idle)

    def step(self, x: tuple, u: list, dt: float) -> tuple:
        """State after ``dt`` s from ``x`` under the held control ``u`` (the ROS-free core)."""
        raise NotImplementedError

    def violation(self, x: tuple) -> bool:
        """True if ``x`` is outside the safe band ``self.band`` of coordinate ``WATCHED``."""
        w = x[self.WATCHED[1]]
        return w < self.band[0] or w > self.band[1]

    # ------------------------------------------------------------ ROS side
    def on_cmd(self, msg):
        u = list(msg.u)
        if len(u) != len(self.u_idle) or not all(math.isfinite(v) for v in u):
            self.stats["bad_commands"] += 1
            self.get_logger().warning(f"ignoring command u={u}: need {self.COMMAND_HINT}",
                                   throttle_duration_sec=5.0)
            return
        st = msg.header.stamp
        if st.sec or st.nanosec:  # state stamp copied by the filter -> loop latency
            now = self.get_clock().now().nanoseconds
            self.latency_ns.append(now - (st.sec * 1_000_000_000 + st.nanosec))
        accept_command(self, u)

    def publish_state(self):
        m = State()
        m.header.stamp = self.get_clock().now().to_msg()
        m.x = [float(v) for v in self.x]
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
                if not self._in_timeout:
                    self._in_timeout = True
                    self.stats["timeout_episodes"] += 1
                    self.get_logger().warning(
                        f"WATCHDOG: no command for {time.monotonic() - self.t_cmd:.3f} s (command_timeout "
                        f"{self.timeout} s): holding the plant's safe action ({self.WATCHDOG_DESC})")
            u = self.watchdog(self.x)
        elif self._in_timeout:
            self._in_timeout = False
            self.get_logger().info(f"WATCHDOG: commands again after {self.stats['timeouts']} timeout step(s) "
                                   "in total")
        uc = [min(max(v, self.u_lo), self.u_hi) for v in u]
        if uc != list(u):
            self.stats["clamped"] += 1
        self.x = tuple(self.step(self.x, uc, self.dt))
        self.t += self.dt
        self.steps += 1
        name, i = self.WATCHED
        w = self.x[i]
        self.wmin, self.wmax = min(self.wmin, w), max(self.wmax, w)
        if self.violation(self.x):
            self.stats["violations"] += 1
            if self.stats["first_violation_t"] is None:
                self.stats["first_violation_t"] = round(self.t, 4)
            if not self._violating:  # every violation episode is logged
                self._violating = True
                self.get_logger().warning(f"VIOLATION at t={self.t:.2f} s: {name}={w:.3f} outside "
                                       f"[{self.band[0]}, {self.band[1]}]")
        elif self._violating:
            self._violating = False
            self.get_logger().info(f"back inside [{self.band[0]}, {self.band[1]}] at t={self.t:.2f} s "
                                   f"({self.stats['violations']} violation step(s) in total)")
        self.traj.append((self.t, *self.x, *uc))
        self.publish_state()
        self.pub_v.publish(UInt64(data=self.stats["violations"]))
        if self.duration > 0 and self.t >= self.duration - 1e-9:
            self.finish()

    def summary(self) -> dict:
        wall = time.monotonic() - self.wall_start if self.wall_start is not None else 0.0
        lat = np.array(self.latency_ns, dtype=float) * 1e-6
        name = self.WATCHED[0]
        return {"steps": self.steps, "sim_time": round(self.t, 6),
                f"min_{name}": self.wmin, f"max_{name}": self.wmax,
                "final_state": list(self.x), **self.stats,
                "wall_time": round(wall, 4), "achieved_rate_hz": round(self.steps / wall, 2) if wall else 0.0,
                "latency_ms_p50": round(float(np.percentile(lat, 50)), 4) if lat.size else None,
                "latency_ms_p99": round(float(np.percentile(lat, 99)), 4) if lat.size else None,
                "latency_samples": int(lat.size)}

    def finish(self):
        finish_run(self, self.log_file, self.CSV_HEADER)

    def finish_once(self):
        """Print the summary (and write the log) unless the duration already did."""
        if not self.done:
            self.finish()

    @classmethod
    def run(cls, argv: list[str] | None = None) -> int:
        """Run this plant as a node process (see :func:`march_ros.nodes.executors.run_node`)."""
        return run_node(cls.NODE_NAME, cls, argv, on_exit=cls.finish_once)
