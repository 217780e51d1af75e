"""Cruise closed loop for a full ROS 2 install: ``ros2 launch march_ros closed_loop.launch.py``.

Same processes and parameters as ``march_ros.launcher.ClosedLoop`` (the
parameters come from ``march_ros.launcher.node_parameters``, so both stay in
step): grid publisher (refiner node if it imports, else grid_server),
cbf_filter, nominal_controller, cruise_plant. Every process gets
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (DDS stays on loopback) and the
package's loopback Fast DDS profile.

Arguments: use_filter (true), duration (20.0), rate (100.0), v0 (0.0), r0 (50.0),
gamma (1.0), grid_source (refiner | grid_server), cache_dir (/tmp/march_ros_grids).

Unlike the Python launcher this does not wait for the filter to accept the grid
before starting the plant; the plant holds its initial state until the first
command (wait_for_command), and the filter publishes no command until the grid arrives (the plant's watchdog holds its safe action).
"""
import os
import sys

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction


def _bool(s):
    return str(s).lower() in ("1", "true", "yes", "on")


def _ros_args(name, params):
    out = ["--ros-args", "-r", f"__node:={name}"]
    for k, v in params.items():
        if isinstance(v, bool):
            v = "true" if v else "false"
        elif isinstance(v, (list, tuple)):
            v = "[" + ", ".join(repr(float(x)) for x in v) + "]"
        out += ["-p", f"{k}:={v}"]
    return out


def _setup(context):
    from march_ros.launcher import (GRID_SERVER_MODULE, REFINER_MODULE, LoopConfig, grid_publisher_module,
                                    node_parameters)
    from march_ros.ros_env import find_fastdds_profile
    from march_ros.config_files import resolve_config

    arg = lambda n: context.launch_configurations[n]  # noqa: E731
    cfg = LoopConfig(duration=float(arg("duration")), rate=float(arg("rate")),
                     initial_state=(float(arg("v0")), float(arg("r0"))), use_filter=_bool(arg("use_filter")),
                     gamma=float(arg("gamma")), grid_source=arg("grid_source"))
    cache = arg("cache_dir")
    os.makedirs(cache, exist_ok=True)
    params = node_parameters(cfg, resolve_config("config/cruise.yaml"), cache, os.path.join(cache, "trajectory.csv"))
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    profile = find_fastdds_profile()
    if profile is not None:
        env["FASTDDS_DEFAULT_PROFILES_FILE"] = str(profile)
    full_env = dict(os.environ, **env)
    full_env.pop("ROS_STATIC_PEERS", None)
    module = grid_publisher_module(cfg.grid_source)
    gp = "refiner" if module == REFINER_MODULE else "grid_server"
    procs = [(gp, module, params[gp])]
    if cfg.use_filter:
        procs.append(("cbf_filter", "march_ros.nodes.filter_node", params["cbf_filter"]))
    procs += [("nominal_controller", "march_ros.nodes.nominal_controller", params["nominal_controller"]),
              ("cruise_plant", "march_ros.nodes.cruise_plant", params["cruise_plant"])]
    assert GRID_SERVER_MODULE  # imported for readers: the fallback grid publisher
    return [ExecuteProcess(cmd=[sys.executable, "-m", mod, *_ros_args(name, p)], name=name, output="screen",
                           additional_env=env)
            for name, mod, p in procs]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("use_filter", default_value="true"),
        DeclareLaunchArgument("duration", default_value="20.0"),
        DeclareLaunchArgument("rate", default_value="100.0"),
        DeclareLaunchArgument("v0", default_value="0.0"),
        DeclareLaunchArgument("r0", default_value="50.0"),
        DeclareLaunchArgument("gamma", default_value="1.0"),
        DeclareLaunchArgument("grid_source", default_value="refiner"),
        DeclareLaunchArgument("cache_dir", default_value="/tmp/march_ros_grids"),
        OpaqueFunction(function=_setup),
    ])
