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
filter), zero-order hold; **before the first command and when the last one is
older than ``command_timeout`` s the plant applies ``timeout_command``**
(``hover``, the default: ``T1 = T2 = m g / 2`` clamped to the bounds, or
``zero``: both thrusts 0); commands are clamped to the bounds (counted);
malformed commands (not 2 finite entries) are ignored and counted. With
``wait_for_command`` the initial state is held until the first command. After
``duration`` s of simulated time it prints ``PLANT_SUMMARY {json}`` (steps,
min/max z, violations of ``z_min <= z <= z_max`` counted per step, first
violation time, latency) and writes ``log_file`` (CSV t,z,v_z,phi,omega,T1,T2).
The violation count is published on ``violations`` (std_msgs/UInt64).
"""
from __future__ import annotations

import json
import math
import sys
import time

import numpy as np

from ..systems.quadcopter import Quadcopter

__all__ = ["QUAD_DEFAULTS", "quadcopter_step", "quadcopter_step_batch", "hover_thrust", "wrap_angle", "main"]

QUAD_DEFAULTS = dict(Quadcopter.default_params)


def wrap_angle(phi):
    """Wrap angle(s) into ``[-pi, pi)``."""
    return (np.asarray(phi, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi


def hover_thrust(params: dict | None = None) -> float:
    """Per-rotor thrust that balances gravity at phi = 0, clamped to [T_min, T_max]."""
    p = QUAD_DEFAULTS if params is None else {**QUAD_DEFAULTS, **params}
    return float(min(max(0.5 * p["mass"] * p["gravity"], p["T_min"]), p["T_max"]))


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
    from march_ros.ros_env import apply_loopback_env

    apply_loopback_env()
    import rclpy
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.node import Node
    from std_msgs.msg import UInt64

    from march_ros.msg import Control, State
    from march_ros.nodes.executors import run_node

    class QuadcopterPlant(Node):
        def __init__(self):
            super().__init__("quadcopter_plant")

            def dp(name, default, desc):
                return self.declare_parameter(name, default, ParameterDescriptor(description=desc)).value

            self.rate = float(dp("rate", 100.0, "integration and publishing rate (Hz); dt = 1/rate"))
            x0 = [float(v) for v in dp("initial_state", [5.0, 0.0, 0.0, 0.0],
                                       "initial (z [m], v_z [m/s], phi [rad], omega [rad/s])")]
            self.p = {}
            for key, default in QUAD_DEFAULTS.items():
                self.p[key] = float(dp(key, float(default), f"quadcopter parameter {key}"))
            self.timeout = float(dp("command_timeout", 0.2, "timeout_command if the last command is older (s)"))
            self.timeout_mode = str(dp("timeout_command", "hover", "'hover' (T = m g / 2 each) or 'zero'"))
            self.duration = float(dp("duration", 0.0, "simulated seconds to run (0 = forever)"))
            self.wait = bool(dp("wait_for_command", False, "hold the initial state until a command arrives"))
            self.log_file = str(dp("log_file", "", "CSV trajectory file written at the end ('' = none)"))
            cmd_topic = dp("command_topic", "safe_command", "command topic (remap to run without filter)")
            state_topic = dp("state_topic", "state", "state topic")
            if not (math.isfinite(self.rate) and self.rate > 0):
                raise ValueError(f"rate: must be > 0 Hz, got {self.rate}")
            if len(x0) != 4 or not all(math.isfinite(v) for v in x0):
                raise ValueError(f"initial_state: need 4 finite numbers [z, v_z, phi, omega], got {x0}")
            if self.timeout_mode not in ("hover", "zero"):
                raise ValueError(f"timeout_command: must be 'hover' or 'zero', got {self.timeout_mode!r}")
            if not (math.isfinite(self.timeout) and self.timeout > 0):
                raise ValueError(f"command_timeout: must be > 0 s, got {self.timeout}")
            Quadcopter(**self.p).validate()  # ValueError names the bad parameter
            self.lo, self.hi = self.p["T_min"], self.p["T_max"]
            self.u_idle = ([hover_thrust(self.p)] * 2 if self.timeout_mode == "hover"
                           else [min(max(0.0, self.lo), self.hi)] * 2)
            self.dt = 1.0 / self.rate
            x0[2] = float(wrap_angle(x0[2]))
            self.x = tuple(x0)
            self.t = 0.0
            self.steps = 0
            self.u_cmd = None
            self.t_cmd = -math.inf
            self.started = not self.wait
            self.done = False
            self.stats = {"violations": 0, "first_violation_t": None, "clamped": 0, "bad_commands": 0,
                          "timeouts": 0, "commands": 0}
            self.zmin = self.zmax = x0[0]
            self.traj = [(0.0, *x0, *self.u_idle)]
            self.latency_ns = []
            self.wall_start = None
            self.pub = self.create_publisher(State, state_topic, 10)
            self.pub_v = self.create_publisher(UInt64, "violations", 10)
            self.create_subscription(Control, cmd_topic, self.on_cmd, 10)
            self.timer = self.create_timer(self.dt, self.tick)
            self.get_logger().info(f"quadcopter_plant: x0={x0} rate={self.rate} Hz command={cmd_topic} "
                                   f"wait_for_command={self.wait} duration={self.duration}")
            self.publish_state()

        def on_cmd(self, msg):
            u = list(msg.u)
            if len(u) != 2 or not all(math.isfinite(v) for v in u):
                self.stats["bad_commands"] += 1
                self.get_logger().warn(f"ignoring command u={u}: need 2 finite entries (T1, T2)",
                                       throttle_duration_sec=5.0)
                return
            self.u_cmd = u
            self.t_cmd = time.monotonic()
            st = msg.header.stamp
            if st.sec or st.nanosec:
                now = self.get_clock().now().nanoseconds
                self.latency_ns.append(now - (st.sec * 1_000_000_000 + st.nanosec))
            self.stats["commands"] += 1
            if not self.started:
                self.started = True
                self.get_logger().info("first command received: starting the simulation")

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
                u = self.u_idle
            uc = [min(max(v, self.lo), self.hi) for v in u]
            if uc != list(u):
                self.stats["clamped"] += 1
            self.x = quadcopter_step(self.x, uc, self.dt, self.p)
            self.t += self.dt
            self.steps += 1
            z = self.x[0]
            self.zmin, self.zmax = min(self.zmin, z), max(self.zmax, z)
            if z < self.p["z_min"] or z > self.p["z_max"]:
                self.stats["violations"] += 1
                if self.stats["first_violation_t"] is None:
                    self.stats["first_violation_t"] = round(self.t, 4)
                    self.get_logger().warn(f"VIOLATION at t={self.t:.2f} s: z={z:.3f} outside "
                                           f"[{self.p['z_min']}, {self.p['z_max']}]")
            self.traj.append((self.t, *self.x, *uc))
            self.publish_state()
            self.pub_v.publish(UInt64(data=self.stats["violations"]))
            if self.duration > 0 and self.t >= self.duration - 1e-9:
                self.finish()

        def summary(self) -> dict:
            wall = time.monotonic() - self.wall_start if self.wall_start is not None else 0.0
            lat = np.array(self.latency_ns, dtype=float) * 1e-6
            return {"steps": self.steps, "sim_time": round(self.t, 6), "min_z": self.zmin, "max_z": self.zmax,
                    "final_state": list(self.x), **self.stats,
                    "wall_time": round(wall, 4), "achieved_rate_hz": round(self.steps / wall, 2) if wall else 0.0,
                    "latency_ms_p50": round(float(np.percentile(lat, 50)), 4) if lat.size else None,
                    "latency_ms_p99": round(float(np.percentile(lat, 99)), 4) if lat.size else None,
                    "latency_samples": int(lat.size)}

        def finish(self):
            self.done = True
            if self.log_file:
                with open(self.log_file, "w") as fh:
                    fh.write("t,z,v_z,phi,omega,T1,T2\n")
                    for row in self.traj:
                        fh.write(",".join(f"{v:.9g}" for v in row) + "\n")
            print("PLANT_SUMMARY " + json.dumps(self.summary()), flush=True)

    def _finish(node):
        if not node.done:
            node.finish()

    return run_node("quadcopter_plant", QuadcopterPlant, argv, on_exit=_finish)


if __name__ == "__main__":
    sys.exit(main())
