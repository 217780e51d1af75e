"""The unicycle plant and the goal-seeking nominal: ROS-free cores, and both as real processes over DDS.

Unit tests: the exact arc step (against RK4 with tiny steps and a full circle),
the watchdog action, the failure margin, the goal-seeking law and waypoints.
DDS test: ``unicycle_plant`` and ``unicycle_nominal`` as separate processes
(the nominal publishes straight on the plant's ``cmd_vel``); Odometry arrives
and the robot closes in on the goal; once the nominal is stopped, the plant's
watchdog drives the tightest circle (v_min, omega_max). Bad parameters exit 2
with a message naming the parameter.
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from march_ros.nodes.unicycle_nominal import WaypointFollower, parse_waypoints
from march_ros.nominal_controllers.unicycle import goal_seeking_control
from march_ros.plants.unicycle import UnicycleModel, unicycle_step, watchdog_action
from ros_harness import REPO_ROOT, assert_loopback

CONFIG = str(REPO_ROOT / "config" / "unicycle.yaml")


def _rk4(x, u, dt, n=2000):
    x = np.array(x, dtype=float)
    h = dt / n

    def f(s):
        return np.array([u[0] * math.cos(s[2]), u[0] * math.sin(s[2]), u[1]])

    for _ in range(n):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@pytest.mark.parametrize("u", [(0.2, 0.4), (0.1, -2.84), (0.22, 0.0), (0.15, 1e-12)])
def test_unicycle_step_is_the_exact_arc(u):
    x0 = (0.3, -0.7, 2.9)
    x1 = unicycle_step(x0, u, 0.8)
    ref = _rk4(x0, u, 0.8)
    assert x1[0] == pytest.approx(ref[0], abs=1e-9) and x1[1] == pytest.approx(ref[1], abs=1e-9)
    assert abs(math.remainder(x1[2] - ref[2], 2 * math.pi)) < 1e-9 and -math.pi <= x1[2] < math.pi


def test_full_circle_and_watchdog_action():
    model = UnicycleModel(CONFIG)
    v, w = watchdog_action(model.system)
    assert (v, w) == (0.1, 0.4)
    assert watchdog_action(model.system, -1.0) == (0.1, -0.4)
    x = (0.0, 0.0, 0.0)
    n = 100
    for _ in range(n):
        x = unicycle_step(x, (v, w), 2 * math.pi / w / n)
    assert x == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    # the circle's radius v/omega: the farthest point is 2 r away
    x = unicycle_step((0.0, 0.0, 0.0), (v, w), math.pi / w)
    assert x[:2] == pytest.approx((0.0, 2 * v / w), abs=1e-12)


def test_margin_and_clip_from_the_problem_file():
    model = UnicycleModel(CONFIG)
    assert [o.name for o in model.obstacles] == ["pillar"]
    assert model.margin((0.6, 0.0, 1.0)) == pytest.approx(-0.3)   # pillar centre
    assert model.margin((1.0, 0.0, 0.0)) == pytest.approx(0.1)    # 0.1 m off the pillar
    assert model.margin((1.9, 1.5, 0.0)) == pytest.approx(0.1)    # 0.1 m off the east wall
    assert model.margin((-2.5, 0.0, 0.0)) == pytest.approx(-0.5)  # behind the west wall
    assert model.clip([0.0, 5.0]) == ([0.1, 0.4], True)
    assert model.clip([0.15, -0.2]) == ([0.15, -0.2], False)
    with pytest.raises(ValueError, match="needs system.name unicycle"):
        UnicycleModel(str(REPO_ROOT / "config" / "cruise.yaml"))
    crate = {"name": "crate", "box": {"lo": [-0.2, -0.15], "hi": [0.0, 0.15]}}
    more = UnicycleModel(CONFIG, [crate])
    assert [o.name for o in more.obstacles] == ["pillar", "crate"]
    assert more.margin((-0.1, 0.0, 0.0)) == pytest.approx(-0.1) and model.margin((-0.1, 0.0, 0.0)) > 0.3
    with pytest.raises(ValueError, match=r"extra_obstacles\[0\].box"):
        UnicycleModel(CONFIG, [{"box": {"lo": [0, 0]}}])


def test_goal_seeking_law_and_waypoints():
    assert goal_seeking_control((0.0, 0.0, 0.0), (1.0, 0.0)) == (0.22, 0.0)
    v, w = goal_seeking_control((0.0, 0.0, 0.0), (0.0, 1.0), speed=0.2, k_heading=0.5, max_turn_rate=1.0)
    assert (v, w) == (0.2, pytest.approx(0.25 * math.pi))
    assert goal_seeking_control((0.0, 0.0, 0.0), (-1.0, -1e-9))[1] == -0.4      # behind: full turn, wrapped
    assert goal_seeking_control((0.0, 0.0, 3.0), (-1.0, 0.1))[1] == pytest.approx(1.5 * (math.pi - 0.0997 - 3.0), abs=2e-3)
    f = WaypointFollower(parse_waypoints([1.0, 0.0, 1.0, 1.0]), goal_tolerance=0.1)
    assert f.command((0.0, 0.0, 0.0)) == (0.22, 0.0) and f.index == 0
    f.command((0.95, 0.0, 0.0))
    assert f.index == 1 and f.reached == 1
    f.command((1.0, 0.95, 0.0))
    assert f.index == 1 and f.reached == 2    # the last stays the target
    with pytest.raises(ValueError, match="waypoints"):
        parse_waypoints([1.0, 2.0, 3.0])


# ---------------------------------------------------------------- over DDS
def _collect_odom(node, executor, topic="odom"):
    from nav_msgs.msg import Odometry

    from march_ros.nodes.standard_messages import odometry_to_state

    got = []

    def cb(m):
        got.append((time.monotonic(), odometry_to_state(m), (m.twist.twist.linear.x, m.twist.twist.angular.z),
                    m.header.frame_id, m.child_frame_id))

    node.create_subscription(Odometry, topic, cb, 50)
    return got


def _spin_until(executor, cond, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
        if cond():
            return True
    return False


def test_plant_and_nominal_over_dds_then_the_watchdog_circles(launch_node, rclpy_node, ros_env):
    node, executor = rclpy_node
    got = _collect_odom(node, executor)
    goal = (-1.2, 1.2)
    plant = launch_node("march_ros.nodes.unicycle_plant", ros_args=[
        "-p", f"config:={CONFIG}", "-p", "initial_state:=[-1.2, 0.0, 0.0]", "-p", "wait_for_command:=true",
        "-p", "rate:=50.0", "-p", "command_timeout:=0.3"])
    nominal = launch_node("march_ros.nodes.unicycle_nominal", ros_args=[
        "-p", f"waypoints:=[{goal[0]}, {goal[1]}]", "-p", "cmd_vel_topic:=cmd_vel", "-p", "speed:=0.22",
        "-p", "max_turn_rate:=0.4", "-p", "goal_tolerance:=0.05"])
    plant.wait_for_log(r"unicycle_plant: x0=", timeout=60)
    nominal.wait_for_log(r"unicycle_nominal ready", timeout=60)
    assert _spin_until(executor, lambda: len(got) > 0, 30), "no Odometry on /odom"
    assert got[0][3:] == ("odom", "base_link")
    plant.wait_for_log(r"first command received", timeout=30)
    # the robot moves toward the goal: the distance shrinks by >= 0.3 m
    d0 = math.dist(got[-1][1][:2], goal)
    assert _spin_until(executor, lambda: math.dist(got[-1][1][:2], goal) < d0 - 0.3, 30), got[-1]
    assert got[-1][1][2] > 0.3   # turned left, toward the goal up there
    for proc in (plant, nominal):
        assert_loopback(proc.snapshot_environ(), ros_env.domain_id, who=proc.module)
    # the nominal stops: the watchdog holds (v_min, omega_max), the tightest circle of radius 0.25 m
    nominal.stop()
    plant.wait_for_log(r"WATCHDOG at t=.*holding the tightest circle", timeout=10)
    n0 = len(got)
    assert _spin_until(executor, lambda: len(got) > n0 + 100 and got[-1][2] == (0.1, 0.4), 30)
    circle = [g for g in got[n0:] if g[2] == (0.1, 0.4)]
    x, y, th = circle[0][1]
    r = 0.1 / 0.4
    cx, cy = x - r * math.sin(th), y + r * math.cos(th)   # centre on the left
    dists = [math.dist(s[1][:2], (cx, cy)) for s in circle]
    assert max(abs(d - r) for d in dists) < 1e-6, (min(dists), max(dists))
    turned = sum(abs(math.remainder(b[1][2] - a[1][2], 2 * math.pi)) for a, b in zip(circle, circle[1:]))
    assert turned > 0.5   # it really went round part of the circle
    assert plant.alive() and "Traceback" not in plant.log_text()


@pytest.mark.parametrize("module, args, match", [
    ("march_ros.nodes.unicycle_plant", ["-p", "rat:=10.0"], r"unknown parameter 'rat' \(did you mean 'rate'\?\)"),
    ("march_ros.nodes.unicycle_plant", ["-p", "rate:=fast"], r"parameter rate: must be a number"),
    ("march_ros.nodes.unicycle_plant", ["-p", "watchdog_turn:=0.5"], r"parameter watchdog_turn"),
    ("march_ros.nodes.unicycle_plant", ["-p", f"config:={REPO_ROOT / 'config' / 'cruise.yaml'}"], r"parameter config"),
    ("march_ros.nodes.unicycle_nominal", ["-p", "waypoints:=[1.0, 2.0, 3.0]"], r"parameter waypoints"),
    ("march_ros.nodes.unicycle_nominal", ["-p", "k_heading:=-1.0"], r"parameter k_heading: must be > 0"),
])
def test_bad_parameters_exit_2_naming_them(launch_node, module, args, match):
    import re

    proc = launch_node(module, ros_args=args)
    proc.popen.wait(timeout=60)
    assert proc.popen.returncode == 2, proc.log_text()
    assert re.search(match, proc.log_text()), proc.log_text()
