"""Launch the ``refiner`` lifecycle node (needs a full ROS 2 install with launch_ros).

    ros2 launch march_ros refiner.launch.py
    ros2 launch march_ros refiner.launch.py config_file:=/abs/quadcopter.yaml output_dir:=/tmp/grids
    ros2 launch march_ros refiner.launch.py params_file:=/abs/my_refiner.yaml autostart:=false

Arguments:
  params_file  parameters file (default: share/march_ros/config/refiner.yaml, every
               parameter documented there)
  config_file  problem YAML; overrides the params file when given
  output_dir   folder of the <problem_hash>.npz results / cache; overrides when given
  autostart    true: the node configures and activates itself; false: it waits in
               'unconfigured' for a lifecycle manager (/refiner/change_state)
  namespace    node namespace (default: none)

DDS stays on loopback: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and the loopback-only
Fast DDS profile are set for the node here (and the node enforces the first itself).
Set ROS_DOMAIN_ID / ROS_LOG_DIR in your shell to choose the domain and the log folder.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import LifecycleNode
from launch_ros.substitutions import FindPackageShare


def _refiner(context, *args, **kwargs):
    params = [LaunchConfiguration("params_file").perform(context)]
    overrides = {}
    for name in ("config_file", "output_dir"):
        value = LaunchConfiguration(name).perform(context)
        if value:
            overrides[name] = value
    autostart = LaunchConfiguration("autostart").perform(context).strip().lower()
    overrides["autostart"] = autostart in ("1", "true", "yes", "on")
    params.append(overrides)
    return [LifecycleNode(
        package="march_ros",
        executable="refiner_node",  # see executables.txt
        name="refiner",
        namespace=LaunchConfiguration("namespace").perform(context),
        parameters=params,
        output="screen",
        emulate_tty=True,
    )]


def generate_launch_description() -> LaunchDescription:
    share = FindPackageShare("march_ros")
    return LaunchDescription([
        DeclareLaunchArgument("params_file",
                              default_value=PathJoinSubstitution([share, "config", "refiner.yaml"]),
                              description="refiner parameters file"),
        DeclareLaunchArgument("config_file", default_value="",
                              description="problem YAML ('' = the params file's / package default)"),
        DeclareLaunchArgument("output_dir", default_value="",
                              description="result/cache folder ('' = the params file's / default)"),
        DeclareLaunchArgument("autostart", default_value="true",
                              description="configure and activate the node on start"),
        DeclareLaunchArgument("namespace", default_value="", description="node namespace"),
        SetEnvironmentVariable("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"),
        SetEnvironmentVariable("FASTDDS_DEFAULT_PROFILES_FILE",
                               PathJoinSubstitution([share, "config", "fastdds_localhost.xml"])),
        OpaqueFunction(function=_refiner),
    ])
