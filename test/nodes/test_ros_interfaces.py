"""Cross-process test of the generated interfaces over loopback DDS.

A separate process (test/nodes/grid_publisher.py) publishes a ValueGrid
latched (reliable, transient_local, depth 1); this process subscribes only
after the message was published and must still receive it, all fields intact.
"""

from __future__ import annotations

import json
import math
import os
import struct
import sys
import time

import pytest

from ros_harness import NODES_DIR, REPO_ROOT, assert_loopback

rclpy = pytest.importorskip("rclpy")
msgs = pytest.importorskip("march_ros.msg")

sys.path.insert(0, str(NODES_DIR))
import grid_publisher  # noqa: E402


def _bits(values) -> bytes:
    return struct.pack(f"<{len(values)}d", *values)


def test_imports_resolve_source_tree_and_installed_interfaces():
    """march_ros comes from the source tree, march_ros.msg from the install."""
    import march_ros
    import march_ros.ros_env

    assert os.path.dirname(march_ros.ros_env.__file__) == str(REPO_ROOT / "march_ros")
    assert len(march_ros.__path__) >= 2, march_ros.__path__
    from march_ros.action import Refine as RefineAction
    from march_ros.msg import Control, FilterStatus, State, ValueGrid  # noqa: F401
    from march_ros.srv import Refine as RefineSrv

    for cls in (RefineSrv.Response, RefineAction.Result):
        assert (cls.OK, cls.BUSY, cls.INVALID_REQUEST, cls.NO_VALID_CBF,
                cls.CANCELED, cls.FAILED) == (0, 1, 2, 3, 4, 5)
    assert set(RefineSrv.Request.get_fields_and_field_types()) == {
        "solver", "scheme", "grid_shape", "eps", "force"}
    assert set(RefineAction.Goal.get_fields_and_field_types()) == {
        "solver", "scheme", "grid_shape", "eps", "force"}
    assert list(RefineAction.Feedback.get_fields_and_field_types()) == [
        "iteration", "active_cells", "leaky_cells", "kernel_cells", "hamiltonians", "elapsed"]
    assert list(FilterStatus.get_fields_and_field_types())[-2:] == ["problem_hash", "state_age"]


def test_latched_value_grid_across_processes(launch_node, rclpy_node, ros_env):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from march_ros.msg import ValueGrid

    topic = f"/test_value_grid_{os.getpid()}"
    pub = launch_node("grid_publisher", ros_args=["-p", f"topic:={topic}"],
                      python_path=[NODES_DIR])
    pub.wait_for_log(r"^PUBLISHED \d+", timeout=60)
    time.sleep(0.5)  # subscribe clearly after the publish: a late joiner

    node, executor = rclpy_node
    qos = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    got = []
    node.create_subscription(ValueGrid, topic, got.append, qos)
    deadline = time.monotonic() + 30
    while not got and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.1)
        assert pub.alive(), pub.log_text()
    assert got, f"no ValueGrid received; publisher log:\n{pub.log_text()}"
    m = got[0]

    want = grid_publisher.make_grid()
    for name in ValueGrid.get_fields_and_field_types():
        if name in ("header", "values"):
            continue
        a, b = getattr(m, name), getattr(want, name)
        assert list(a) == list(b) if not isinstance(a, (str, int, float, bool)) else a == b, name
    assert m.header.frame_id == "state"
    assert m.header.stamp.sec > 0
    assert len(m.values) == math.prod(grid_publisher.SHAPE) == math.prod(m.shape)
    assert _bits(m.values) == _bits(grid_publisher.expected_values())  # bit-exact, incl. -0.0
    assert math.copysign(1.0, m.values[0]) == -1.0
    # literal spot checks, independent of the publisher's helper
    assert m.system == "cruise" and m.data_order == "C"
    assert json.loads(m.system_params_json)["name"] == "üñí"
    assert list(m.shape) == [41, 31, 21] and list(m.periodic) == [False, False, True]
    assert m.hi[2] == math.pi and m.lo[1] == -10.5
    assert m.kernel_cells == 2**40 + 7 and m.hamiltonians == 2**63 + 11
    assert m.iterations == 4_000_000_000 and m.certified is True
    assert m.values[1] == 5e-324 and m.values[2] == -1.7976931348623157e308

    # every process of this test kept DDS on loopback
    assert_loopback(dict(os.environ), ros_env.domain_id, who="test process")
    env = pub.snapshot_environ()
    assert_loopback(env, ros_env.domain_id, who="grid_publisher")
    assert f"ENV ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID={ros_env.domain_id}" \
        in pub.log_text()
    # the loopback-only Fast DDS profile parses (a profile Fast DDS rejects is dropped whole, guard included)
    assert "XMLPARSER" not in pub.log_text(), pub.log_text()

    code = pub.stop()
    assert code == 0, f"publisher exit {code}; log:\n{pub.log_text()}"
    assert "STOPPED" in pub.log_text()
    for proc in launch_node.launcher.processes:
        assert proc.exec_env is not None
        assert_loopback(proc.exec_env, ros_env.domain_id, who=proc.module)
