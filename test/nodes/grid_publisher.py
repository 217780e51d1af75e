"""Test node: publish one known ValueGrid latched, then spin until SIGINT.

Run as ``python -m grid_publisher --ros-args -p topic:=/value_grid`` with
test/nodes on PYTHONPATH. Prints ``ENV ROS_AUTOMATIC_DISCOVERY_RANGE=...`` and,
after publishing, ``PUBLISHED <n values>`` to stdout. QoS: reliable,
transient_local, keep_last depth 1.
"""

from __future__ import annotations

import json
import math
import os
import sys

from march_ros.ros_env import apply_loopback_env

SHAPE = (41, 31, 21)


def expected_values() -> list[float]:
    """Deterministic values covering signs, zero, -0.0, tiny and huge magnitudes."""
    n = math.prod(SHAPE)
    vals = [math.sin(0.001 * i) * (1.0 + i) - 0.5 for i in range(n)]
    vals[0] = -0.0
    vals[1] = 5e-324
    vals[2] = -1.7976931348623157e308
    vals[3] = 0.1
    vals[-1] = 1.0 / 3.0
    return vals


def make_grid(stamp=None):
    """Build the ValueGrid message the test expects (every field non-default)."""
    from march_ros.msg import ValueGrid

    msg = ValueGrid()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = "state"
    msg.system = "cruise"
    msg.system_params_json = json.dumps({"m": 1650.0, "f0": 0.1, "v0": 13.89, "name": "üñí"},
                                        sort_keys=True)
    msg.axis_names = ["v", "h", "theta"]
    msg.axis_units = ["m/s", "m", "rad"]
    msg.lo = [0.0, -10.5, -math.pi]
    msg.hi = [30.0, 100.25, math.pi]
    msg.shape = list(SHAPE)
    msg.periodic = [False, False, True]
    msg.data_order = "C"
    msg.values = expected_values()
    msg.control_lo = [-4.0]
    msg.control_hi = [2.5]
    msg.kernel_cells = 2**40 + 7
    msg.certified = True
    msg.certificate_leaky_cells = 3
    msg.problem_hash = "sha256:" + "ab" * 32
    msg.solver = "hj"
    msg.scheme = "lax_friedrichs"
    msg.iterations = 4_000_000_000
    msg.hamiltonians = 2**63 + 11
    msg.wall_time = 12.345
    msg.stop_reason = "converged"
    return msg


def main(argv: list[str] | None = None) -> int:
    apply_loopback_env()
    print("ENV ROS_AUTOMATIC_DISCOVERY_RANGE=%s ROS_DOMAIN_ID=%s"
          % (os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE"), os.environ.get("ROS_DOMAIN_ID")),
          flush=True)
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from march_ros.msg import ValueGrid

    rclpy.init(args=sys.argv if argv is None else argv)
    node = rclpy.create_node("grid_publisher")
    topic = node.declare_parameter("topic", "/value_grid").value
    qos = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pub = node.create_publisher(ValueGrid, topic, qos)
    msg = make_grid(node.get_clock().now().to_msg())
    pub.publish(msg)
    print(f"PUBLISHED {len(msg.values)} on {topic}", flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print("STOPPED", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
