"""Run-time obstacles on the refiner (``~/obstacles``), as a real process over loopback DDS.

The refiner serves config/unicycle.yaml on 31x31x24. An added box refines
warm-started from the served grid: the next latched grid is certified, has the
new problem hash and is negative inside the box at every heading. Removing the
box gives back the first problem (the same hash and kernel).
Malformed changes are logged and ignored; the node keeps serving. The
``~/obstacles`` service answers with the outcome and the obstacle names.
"""
from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest

from ros_harness import REPO_ROOT, matched_client

pytest.importorskip("rclpy")
pytest.importorskip("march_ros.msg")

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from march_ros.grid import Grid  # noqa: E402
from march_ros.msg import ValueGrid as ValueGridMsg  # noqa: E402

CONFIG = REPO_ROOT / "config" / "unicycle.yaml"
LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
CRATE = {"name": "crate", "box": {"lo": [-1.0, -0.6], "hi": [-0.6, 0.2]}}


def _next_grid(executor, got, n, proc, timeout=240.0):
    deadline = time.monotonic() + timeout
    while len(got) < n:
        executor.spin_once(timeout_sec=0.05)
        assert proc.alive(), proc.log_text()[-4000:]
        assert time.monotonic() < deadline, f"no grid #{n}; log:\n{proc.log_text()[-4000:]}"
    return got[n - 1]


def test_add_and_remove_an_obstacle_at_run_time(launch_node, rclpy_node, tmp_path):
    node, executor = rclpy_node
    topic = f"/refiner_obst_{os.getpid()}"
    proc = launch_node("march_ros.nodes.refiner_node", ros_args=[
        "-p", f"config_file:={CONFIG}", "-p", "grid_shape:=[31, 31, 24]", "-p", f"output_dir:={tmp_path}",
        "-p", f"publish_topic:={topic}"], name="refiner")
    got = []
    node.create_subscription(ValueGridMsg, topic, got.append, LATCHED)
    pub = node.create_publisher(String, "/refiner/obstacles", 10)
    first = _next_grid(executor, got, 1, proc)
    assert first.certified and list(first.shape) == [31, 31, 24]
    deadline = time.monotonic() + 30
    while pub.get_subscription_count() == 0:
        executor.spin_once(timeout_sec=0.05)
        assert time.monotonic() < deadline
    # malformed changes: logged, ignored
    pub.publish(String(data="not json"))
    pub.publish(String(data=json.dumps({"remove": ["nothing"]})))
    proc.wait_for_log(r"obstacles: ignoring a message: not JSON", timeout=20)
    proc.wait_for_log(r"obstacles remove: no obstacle named \['nothing'\]", timeout=20)
    # add a box: warm-started, certified, negative inside the box
    pub.publish(String(data=json.dumps({"add": [CRATE]})))
    second = _next_grid(executor, got, 2, proc)
    assert second.certified and second.problem_hash != first.problem_hash
    assert "obstacles add (warm-started from " + first.problem_hash in proc.log_text()
    grid = Grid(list(second.lo), list(second.hi), list(second.shape), list(second.periodic))
    v1 = np.frombuffer(memoryview(second.values), dtype=np.float64).reshape(grid.shape)
    v0 = np.frombuffer(memoryview(first.values), dtype=np.float64).reshape(grid.shape)
    x, y = grid.axes[0], grid.axes[1]
    inside = ((x >= -0.95) & (x <= -0.65))[:, None] & ((y >= -0.55) & (y <= 0.15))[None, :]
    assert inside.sum() >= 4
    assert (v1[inside] < 0).all() and (v0[inside] >= 0).any()
    assert second.kernel_cells < first.kernel_cells
    assert (v1 <= v0 + 1e-9).all()   # an added obstacle only shrinks the kernel's values
    proc.wait_for_log(r"obstacles add: now \['pillar', 'crate'\]", timeout=20)
    # remove it again: the first problem (its hash), from the failure margin or the cache
    pub.publish(String(data=json.dumps({"remove": ["crate"]})))
    third = _next_grid(executor, got, 3, proc)
    assert third.problem_hash == first.problem_hash and third.certified
    assert third.kernel_cells == first.kernel_cells
    proc.wait_for_log(r"obstacles remove: now \['pillar'\]; grid " + first.problem_hash, timeout=20)
    # the service: a malformed change and an unknown name are INVALID_REQUEST; an addition answers with
    # the new grid once it is certified and published
    from march_ros.srv import Obstacles

    # answers known to arrive (see matched_client); the probe, a malformed change, is refused and changes nothing
    cli = matched_client(node, executor, Obstacles, "/refiner/obstacles", Obstacles.Request(change_json="{}"), proc)

    def call(change):
        fut = cli.call_async(Obstacles.Request(change_json=change))
        deadline = time.monotonic() + 120
        while not fut.done():
            executor.spin_once(timeout_sec=0.05)
            assert time.monotonic() < deadline and proc.alive(), proc.log_text()[-3000:]
        return fut.result()

    R = Obstacles.Response
    bad = call("{\"move\": []}")
    assert bad.error_code == R.INVALID_REQUEST and "exactly one of" in bad.error_msg
    unknown = call(json.dumps({"remove": ["nothing"]}))
    assert unknown.error_code == R.INVALID_REQUEST and "no obstacle named ['nothing']" in unknown.error_msg
    assert list(unknown.obstacles) == ["pillar"]
    added = call(json.dumps({"add": [CRATE]}))
    assert added.error_code == R.OK and added.problem_hash == second.problem_hash, added.error_msg
    assert list(added.obstacles) == ["pillar", "crate"] and added.kernel_cells == second.kernel_cells
    fourth = _next_grid(executor, got, 4, proc)
    assert fourth.problem_hash == second.problem_hash
    assert proc.alive() and "Traceback" not in proc.log_text()
