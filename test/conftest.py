"""Shared pytest fixtures.

ROS fixtures (see test/ros_harness.py):
  ros_env      session, autouse: loopback-only ROS env in os.environ for the
               whole test process, with a ROS_DOMAIN_ID unique to this run.
  launch_node  function: start ``python -m <module> --ros-args ...`` node
               processes with that env; all are stopped at teardown.
  rclpy_node   function: an rclpy node (own context) in the test process.
"""

from __future__ import annotations

import pytest

from ros_harness import NodeLauncher, RosTestEnv


def pytest_configure(config: pytest.Config) -> None:
    # lark (used by the ROS wheels' rosidl parser) imports the deprecated sre_* modules
    config.addinivalue_line("filterwarnings", "ignore::DeprecationWarning:lark.*")


@pytest.fixture(scope="session", autouse=True)
def ros_env(tmp_path_factory: pytest.TempPathFactory):
    """Loopback ROS environment for this test run (set in os.environ)."""
    env = RosTestEnv.create(tmp_path_factory.mktemp("ros"))
    env.apply()
    try:
        yield env
    finally:
        env.restore()


@pytest.fixture
def launch_node(ros_env: RosTestEnv, tmp_path):
    """Factory ``launch_node(module, *args, ros_args=(), python_path=(), name=None)``.

    Returns a ros_harness.NodeProcess; the launcher (``launch_node.launcher``)
    keeps every process and stops them all (SIGINT, then SIGKILL) at teardown.
    """
    launcher = NodeLauncher(ros_env, tmp_path / "node_logs")

    def start(module: str, *args: str, **kwargs):
        return launcher.start(module, *args, **kwargs)

    start.launcher = launcher
    try:
        yield start
    finally:
        launcher.stop_all()


@pytest.fixture
def rclpy_node(ros_env: RosTestEnv, request):
    """An rclpy node in the test process with its own context and executor.

    Yields ``(node, executor)``; the executor is a SingleThreadedExecutor on the
    same context. Everything is shut down at teardown.
    """
    rclpy = pytest.importorskip("rclpy")
    from rclpy.executors import SingleThreadedExecutor

    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    name = "test_" + "".join(c if c.isalnum() else "_" for c in request.node.name)[:50]
    node = rclpy.create_node(name, context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        ctx.try_shutdown()
