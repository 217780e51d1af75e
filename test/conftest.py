"""Shared pytest fixtures.

ROS fixtures (see test/ros_harness.py):
  ros_env      session, autouse: loopback-only ROS env in os.environ for the
               whole test process, with a ROS_DOMAIN_ID unique to this run.
  launch_node  function: start ``python -m <module> --ros-args ...`` node
               processes with that env; all are stopped at teardown.
  rclpy_node   function: an rclpy node (own context) in the test process.

Markers (every test runs in ``make test`` and CI; the markers choose subsets):
  ros   starts ROS nodes or talks over DDS: set on every test that uses ``launch_node`` or
        ``rclpy_node``, asks for ``ros_env`` itself, or whose module uses the harness
        (``ros_harness``) or the launcher.
  slow  a module of SLOW_MODULES (large refinements, Monte Carlo runs, soundness sweeps).
``make test-fast`` runs ``-m "not ros and not slow"`` (the day-to-day tier).
"""

from __future__ import annotations

import pytest

from ros_harness import NodeLauncher, RosTestEnv


#: test modules with long runs that need no ROS (refinements of large grids, Monte Carlo, sweeps)
SLOW_MODULES = {
    "test_monte_carlo", "test_quadcopter_monte_carlo", "test_soundness_sweep", "test_neural_march",
    "test_quadcopter_kernel", "test_threaded_kernels", "test_unicycle", "test_outside_cells",
    "test_unicycle_monte_carlo", "test_planar_quadrotor_witnesses", "test_planar_quadrotor_monte_carlo",
}
_ROS_FIXTURES = {"launch_node", "rclpy_node", "ros_env"}
_ROS_MODULES = {"ros_harness", "march_ros.launcher"}


def pytest_configure(config: pytest.Config) -> None:
    # lark (used by the ROS wheels' rosidl parser) imports the deprecated sre_* modules
    config.addinivalue_line("filterwarnings", "ignore::DeprecationWarning:lark.*")
    config.addinivalue_line("markers", "ros: starts ROS nodes or talks over DDS (see conftest.py)")
    config.addinivalue_line("markers", "slow: long non-ROS run (conftest.SLOW_MODULES)")


def _uses_ros(module) -> bool:
    for value in vars(module).values():
        name = getattr(value, "__module__", None) or getattr(value, "__name__", "")
        if name in _ROS_MODULES:
            return True
    return False


def pytest_collection_modifyitems(config: pytest.Config, items: list) -> None:
    ros_modules: dict = {}
    for item in items:
        mod = item.module
        if mod.__name__ not in ros_modules:
            ros_modules[mod.__name__] = _uses_ros(mod)
        # the test's own arguments (ros_env is autouse: every item has it among its fixturenames)
        info = getattr(item, "_fixtureinfo", None)
        asked = set(info.argnames) if info is not None else set()
        if ros_modules[mod.__name__] or _ROS_FIXTURES & asked or {"launch_node", "rclpy_node"} & set(
                getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.ros)
        if mod.__name__.rsplit(".", 1)[-1] in SLOW_MODULES:
            item.add_marker(pytest.mark.slow)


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


@pytest.fixture(scope="session")
def planar_quadrotor_9(tmp_path_factory):
    """(problem, result, value grid) of config/planar_quadrotor.yaml refined on 9^6 (V4 on 9^4), made once
    per test run for the 6-D witness and Monte Carlo modules (test/planar_quadrotor_grid.py)."""
    from planar_quadrotor_grid import refined_planar_grid

    return refined_planar_grid(tmp_path_factory.mktemp("planar_quadrotor"), 9)
