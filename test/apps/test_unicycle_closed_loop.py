"""The unicycle closed loop over DDS with standard messages, as real processes.

unicycle_plant (nav_msgs/Odometry out, geometry_msgs/Twist in) +
unicycle_nominal (drives straight at the goal behind the pillar of
config/unicycle.yaml, ignoring it) + cbf_filter (state from Odometry, Twist in
on ``cmd_vel_nominal``, Twist out on ``cmd_vel``, the grid refined from
config/unicycle.yaml on 31x31x24 loaded from a file). The filtered loop never
collides and every published command is checked; the same nominal wired
straight to the plant drives into the pillar. The filter also publishes the
kernel slice at the robot's heading as nav_msgs/OccupancyGrid.
"""
from __future__ import annotations

import json
import re
import time

import pytest
import yaml

from march_ros.filter.safety_filter import hold_time_for
from ros_harness import assert_loopback
from unicycle_loop import CONFIG, filter_parameters, start_refiner

pytest.importorskip("rclpy")
pytest.importorskip("nav_msgs.msg")

SHAPE = [31, 31, 24]
DURATION = 14.0          # simulated s: 0.22 m/s reaches the pillar (1.5 m ahead) after about 7 s
X0 = "[-1.2, 0.0, 0.0]"  # heading straight at the pillar centre (0.6, 0)
GOAL = "[1.6, 0.0]"      # behind the pillar
MARGIN = 0.05            # CBF offset (m of V): the grid is coarse (0.147 m cells)
COMMAND_TIMEOUT = 0.5    # the plant's watchdog
#: the filter's sampled-data hold covers the plant's: command_timeout + 3 periods of the 50 Hz plant
HOLD = hold_time_for(COMMAND_TIMEOUT, 50.0)


@pytest.fixture(scope="module")
def grid_file(tmp_path_factory):
    from march_ros.problem import RefineProblem

    problem = RefineProblem.from_file(CONFIG).with_overrides(grid_shape=SHAPE)
    result = problem.solve()
    assert result.certificate.passed
    path = tmp_path_factory.mktemp("grid") / "unicycle_31.npz"
    problem.value_grid(result).save(str(path))
    return str(path), problem.dynamics.params


def _plant(launch_node):
    return launch_node("march_ros.nodes.unicycle_plant", ros_args=[
        "-p", f"config:={CONFIG}", "-p", f"initial_state:={X0}", "-p", "wait_for_command:=true",
        "-p", "rate:=50.0", "-p", f"duration:={DURATION}", "-p", f"command_timeout:={COMMAND_TIMEOUT}"])


def _nominal(launch_node, topic):
    return launch_node("march_ros.nodes.unicycle_nominal", ros_args=[
        "-p", f"waypoints:={GOAL}", "-p", f"cmd_vel_topic:={topic}"])


def _summary(plant, timeout=120):
    m = plant.wait_for_log(r"^PLANT_SUMMARY (.*)$", timeout=timeout)
    return json.loads(m.group(1))


def test_filtered_unicycle_loop_never_collides(grid_file, launch_node, rclpy_node, ros_env, tmp_path):
    from nav_msgs.msg import OccupancyGrid
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from march_ros.msg import FilterStatus

    path, params = grid_file
    node, executor = rclpy_node
    statuses, slices = [], []
    node.create_subscription(FilterStatus, "filter_status", statuses.append, 100)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(OccupancyGrid, "kernel_slice", slices.append, latched)
    pf = tmp_path / "filter.yaml"
    pf.write_text(yaml.safe_dump({"cbf_filter": {"ros__parameters": {
        "system": "unicycle", "system_params_json": json.dumps(params), "grid_file": path,
        "state_message": "odometry", "command_message": "twist", "cmd_vel_in_topic": "cmd_vel_nominal",
        "cmd_vel_out_topic": "cmd_vel", "kernel_slice_topic": "kernel_slice", "kernel_slice_period": 0.5,
        "margin": MARGIN, "hold_time": HOLD}}}))
    flt = launch_node("march_ros.nodes.filter_node", ros_args=["--params-file", str(pf)])
    flt.wait_for_log(r"activated: filtering cmd_vel_nominal -> cmd_vel \(geometry_msgs/Twist", timeout=90)
    assert "state=nav_msgs/Odometry on odom" in flt.log_text()
    plant = _plant(launch_node)
    nominal = _nominal(launch_node, "cmd_vel_nominal")
    deadline = time.monotonic() + 150
    while "PLANT_SUMMARY" not in plant.log_text() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
        assert plant.alive() or "PLANT_SUMMARY" in plant.log_text(), plant.log_text()[-3000:]
    summary = _summary(plant, timeout=5)
    for _ in range(20):
        executor.spin_once(timeout_sec=0.05)
    print(f"\nfiltered unicycle: {summary}")
    reasons = {}
    for s in statuses:
        reasons[s.reason] = reasons.get(s.reason, 0) + 1
    print(f"filter reasons: {reasons}")
    assert summary["steps"] == int(round(DURATION * 50))
    assert summary["collisions"] == 0 and summary["min_margin"] >= 0, summary
    assert summary["commands"] >= 0.9 * summary["steps"] and summary["bad_commands"] == 0, summary
    assert summary["timeout_episodes"] == 0, summary        # the filter answered all along
    assert summary["min_margin"] < 0.5                      # it did get close: the nominal aimed at the pillar
    # every published command was checked; the only withheld ones (no command published, u_safe empty)
    # answer nominals that reached the filter before its first odometry
    published = [s for s in statuses if len(s.u_safe) == 2]
    withheld = [s for s in statuses if len(s.u_safe) == 0]
    assert len(published) + len(withheld) == len(statuses)
    assert all(s.reason == "stale_state" and s.state_age == -1.0 for s in withheld), \
        {(s.reason, s.state_age) for s in withheld}
    assert len(published) >= 0.9 * summary["steps"]
    assert reasons.get("ok", 0) > 10, reasons               # the QP changed the nominal
    # (bad_input: odometry before the first nominal; answered with the checked fallback)
    assert not set(reasons) & {"no_grid", "state_outside_grid"}, reasons
    # the kernel slice at the robot's heading
    assert slices, "no kernel slice"
    m = slices[-1]
    assert (m.info.width, m.info.height) == (31, 31) and m.header.frame_id == "odom"
    assert m.info.resolution == pytest.approx(4.4 / 30)
    assert set(m.data) == {0, 100}
    for proc in (flt, plant, nominal):
        assert_loopback(proc.snapshot_environ(), ros_env.domain_id, who=proc.module)
    assert "Traceback" not in flt.log_text()


def test_unfiltered_unicycle_loop_collides(launch_node):
    plant = _plant(launch_node)
    _nominal(launch_node, "cmd_vel")
    summary = _summary(plant)
    print(f"\nunfiltered unicycle: {summary}")
    assert summary["collisions"] > 0 and summary["collision_episodes"] >= 1, summary
    assert re.search(r"COLLISION at t=", plant.log_text())


def test_filter_refuses_a_mapping_of_the_wrong_length(launch_node):
    flt = launch_node("march_ros.nodes.filter_node", ros_args=[
        "-p", "system:=unicycle", "-p", "state_message:=odometry", "-p", "state_fields:=[position.x, yaw]"])
    flt.wait_for_log(r"configure failed: parameter state_fields: system unicycle has 3 state axes", timeout=60)
    flt2 = launch_node("march_ros.nodes.filter_node", ros_args=[
        "-p", "system:=unicycle", "-p", "command_message:=twist", "-p", "control_fields:=[linear.x, heading]"],
        name="filter_bad_field")
    flt2.wait_for_log(r"configure failed: parameter control_fields: unknown field\(s\) \['heading'\]", timeout=60)


CRATE = {"name": "crate", "box": {"lo": [-0.2, -0.15], "hi": [0.0, 0.15]}}  # on the straight path, before the pillar


def test_obstacle_appearing_in_the_path_is_avoided(launch_node, rclpy_node, ros_env, tmp_path):
    """refiner (config/unicycle.yaml, 31x31x24) -> filter; once the robot moves, a box appears on its
    straight path (~1 m ahead, ~4.5 s of driving): the refiner re-refines warm-started, the filter
    swaps the grid in and the robot hits neither the box nor the pillar."""
    from nav_msgs.msg import Odometry
    from std_msgs.msg import String

    from march_ros.nodes.standard_messages import odometry_to_state

    node, executor = rclpy_node
    refiner = start_refiner(launch_node, SHAPE, tmp_path / "grids")
    pf = tmp_path / "params.yaml"
    pf.write_text(yaml.safe_dump({
        "cbf_filter": {"ros__parameters": filter_parameters(MARGIN, HOLD)},
        "unicycle_plant": {"ros__parameters": {
            "config": CONFIG, "initial_state": [-1.2, 0.0, 0.0], "wait_for_command": True, "rate": 50.0,
            "duration": 20.0, "extra_obstacles": json.dumps([CRATE])}}}))
    flt = launch_node("march_ros.nodes.filter_node", ros_args=["--params-file", str(pf)])
    first = flt.wait_for_log(r"accepted ValueGrid: .*problem_hash=(\w+)", timeout=240).group(1)
    odom = []
    node.create_subscription(Odometry, "odom", lambda m: odom.append(odometry_to_state(m)), 50)
    pub = node.create_publisher(String, "/refiner/obstacles", 10)
    plant = launch_node("march_ros.nodes.unicycle_plant", ros_args=["--params-file", str(pf)])
    launch_node("march_ros.nodes.unicycle_nominal", ros_args=["-p", f"waypoints:={GOAL}"])
    deadline = time.monotonic() + 120
    while not (odom and odom[-1][0] > -1.15):   # the robot moves
        executor.spin_once(timeout_sec=0.02)
        assert time.monotonic() < deadline and plant.alive(), plant.log_text()[-3000:]
    assert pub.get_subscription_count() > 0
    pub.publish(String(data=json.dumps({"add": [CRATE]})))
    x_added = odom[-1][0]
    m = flt.wait_for_log(r"accepted ValueGrid: .*problem_hash=(?!" + first + r")(\w+)", timeout=60)
    t_end = time.monotonic() + 0.5   # drain the queued odometry: an upper bound of x at the swap
    while time.monotonic() < t_end:
        executor.spin_once(timeout_sec=0.01)
    x_swapped = max(s[0] for s in odom)
    refiner.wait_for_log(r"obstacles add \(warm-started from " + first, timeout=5)
    summary = _summary(plant, timeout=120)
    print(f"\nobstacle appears at x={x_added:.3f}, grid {m.group(1)} in the filter at x={x_swapped:.3f}: {summary}")
    assert x_swapped < -0.4      # swapped in while the robot was still well before the box (x >= -0.2)
    assert summary["collisions"] == 0 and summary["min_margin"] >= 0, summary
    assert summary["timeout_episodes"] == 0, summary
    assert summary["final_state"][0] > 0.0   # it got past the box (x <= 0) on its way to the goal
    assert "Traceback" not in flt.log_text() + refiner.log_text()
