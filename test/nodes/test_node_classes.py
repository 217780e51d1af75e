"""Every node class is importable and runs in-process: built, spun with an executor, talking over topics.

The nodes are built in this test process in rclpy's default context (the loopback domain of the test run),
with their default parameters; a probe node of the same context publishes their inputs and reads their
outputs.
"""
from __future__ import annotations

import time

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("march_ros.msg")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402

from march_ros.msg import Control, FilterStatus, State  # noqa: E402


def _release(node) -> None:
    """Stop what a node runs beside rclpy: the filter's grid receiver process, the refiner's worker."""
    receiver = getattr(node, "_grid_rx", None)
    if receiver is not None:
        receiver.close()
    if hasattr(node, "stop"):  # RefinerNode
        node.stop()


@pytest.fixture
def context(ros_env):
    """The nodes a test appends are released and destroyed at its end, then rclpy shuts down."""
    rclpy.init()
    nodes = []
    try:
        yield nodes
    finally:
        for n in nodes:
            _release(n)
            n.destroy_node()
        rclpy.try_shutdown()


def _activate(node) -> None:
    from rclpy.lifecycle import TransitionCallbackReturn

    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS


def _spin(nodes, cond, timeout=20.0):
    ex = SingleThreadedExecutor()
    for n in nodes:
        ex.add_node(n)
    deadline = time.monotonic() + timeout
    try:
        while not cond():
            assert time.monotonic() < deadline, "no answer"
            ex.spin_once(timeout_sec=0.02)
    finally:
        ex.shutdown()


def _probe(context):
    node = rclpy.create_node("probe")
    context.append(node)
    return node


@pytest.mark.parametrize("module,cls,n", [("cruise_plant", "CruisePlant", 2),
                                          ("quadcopter_plant", "QuadcopterPlant", 4)])
def test_a_plant_publishes_its_state(context, module, cls, n):
    import importlib

    node_cls = getattr(importlib.import_module(f"march_ros.nodes.{module}"), cls)
    plant = node_cls()
    context.append(plant)
    probe = _probe(context)
    got = []
    probe.create_subscription(State, "state", got.append, 10)
    _spin([plant, probe], lambda: got)
    assert len(got[0].x) == n and plant.get_name() == module


def test_the_cruise_nominal_answers_a_state_with_its_law(context):
    from march_ros.nodes.nominal_controller import NominalController
    from march_ros.nominal_controllers.cruise import nominal_control

    nominal = NominalController()
    context.append(nominal)
    probe = _probe(context)
    got = []
    probe.create_subscription(Control, "nominal_command", got.append, 10)
    pub = probe.create_publisher(State, "state", 10)
    msg = State()
    msg.header.stamp = probe.get_clock().now().to_msg()
    msg.x = [0.0, 50.0]

    def sent():
        pub.publish(msg)
        return bool(got)

    _spin([nominal, probe], sent)
    assert list(got[0].u) == pytest.approx([nominal_control([0.0, 50.0], 0.0)])


def test_the_unicycle_nodes_talk_odometry_and_twist(context):
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry

    from march_ros.nodes.unicycle_nominal import UnicycleNominal
    from march_ros.nodes.unicycle_plant import UnicyclePlant

    plant, nominal = UnicyclePlant(), UnicycleNominal()
    context.extend([plant, nominal])
    probe = _probe(context)
    odom, twist = [], []
    probe.create_subscription(Odometry, "odom", odom.append, 10)
    probe.create_subscription(Twist, "cmd_vel_nominal", twist.append, 10)
    _spin([plant, nominal, probe], lambda: odom and twist)
    assert odom[0].pose.pose.position.x == pytest.approx(-1.2, abs=0.05)   # near config/unicycle.yaml's start
    assert twist[0].linear.x > 0


def test_the_filter_node_configures_and_answers_without_a_grid(context):
    from march_ros.nodes.filter_node import FilterNode

    flt = FilterNode()
    context.append(flt)
    _activate(flt)
    probe = _probe(context)
    status = []
    probe.create_subscription(FilterStatus, "filter_status", status.append, 10)
    pub_x = probe.create_publisher(State, "state", 10)
    pub_u = probe.create_publisher(Control, "nominal_command", 10)
    x, u = State(), Control()
    x.header.stamp = probe.get_clock().now().to_msg()
    x.x, u.u = [0.0, 50.0], [100.0]

    def sent():
        x.header.stamp = probe.get_clock().now().to_msg()
        pub_x.publish(x)
        pub_u.publish(u)
        return bool(status)

    _spin([flt, probe], sent)
    assert status[0].reason == "no_grid" and status[0].fallback   # no grid: never the nominal


@pytest.mark.parametrize("which", ["filter", "refiner"])
def test_diagnostics_after_shutdown_say_so(context, which):
    """After the lifecycle shutdown transition /diagnostics says the node is finalized (not "unconfigured",
    not still serving), at WARN."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.lifecycle import TransitionCallbackReturn

    if which == "filter":
        from march_ros.nodes.filter_node import FilterNode

        node = FilterNode()
    else:
        from march_ros.nodes.refiner_node import RefinerNode

        node = RefinerNode()
    context.append(node)
    _activate(node)
    assert node.trigger_shutdown() == TransitionCallbackReturn.SUCCESS
    probe = _probe(context)
    got = []
    probe.create_subscription(DiagnosticArray, "/diagnostics",
                              lambda m: got.extend(s for s in m.status if which in s.name), 10)
    _spin([node, probe], lambda: got)
    def level(x):  # the byte field comes as bytes
        return x[0] if isinstance(x, (bytes, bytearray)) else int(x)

    assert level(got[0].level) == level(DiagnosticStatus.WARN), got[0]
    assert "shut down (finalized)" in got[0].message, got[0].message


_RCLPY_OWN = {"use_sim_time", "start_type_description_service", "start_parameter_event_publisher"}


@pytest.mark.parametrize("exe", ["refiner_node", "filter_node", "grid_server", "cruise_plant", "quadcopter_plant",
                                 "nominal_controller", "quadcopter_nominal", "unicycle_plant", "unicycle_nominal"])
def test_every_node_declares_exactly_its_schema(context, exe):
    """The parameters a node declares are its schema's (the one source of the params files and docs)."""
    from march_ros.nodes.parameter_docs import node_schemas
    from march_ros.nodes.filter_node import FilterNode
    from march_ros.nodes.grid_server import GridServer
    from march_ros.nodes.refiner_node import RefinerNode
    from march_ros.nodes.cruise_plant import CruisePlant
    from march_ros.nodes.nominal_controller import NominalController
    from march_ros.nodes.quadcopter_nominal import QuadcopterNominal
    from march_ros.nodes.quadcopter_plant import QuadcopterPlant
    from march_ros.nodes.unicycle_nominal import UnicycleNominal
    from march_ros.nodes.unicycle_plant import UnicyclePlant

    classes = {"refiner_node": RefinerNode, "filter_node": FilterNode, "grid_server": GridServer,
               "cruise_plant": CruisePlant,
               "quadcopter_plant": QuadcopterPlant, "nominal_controller": NominalController,
               "quadcopter_nominal": QuadcopterNominal, "unicycle_plant": UnicyclePlant,
               "unicycle_nominal": UnicycleNominal}
    schema = dict(node_schemas())[exe]
    node = classes[exe]()
    context.append(node)
    declared = set(node._parameters) - _RCLPY_OWN
    assert node.get_name() == schema.node_name
    assert declared == set(schema.names), declared ^ set(schema.names)
    for p in schema:
        if p.default is not None:
            assert node.get_parameter(p.name).value == p.default, p.name


def test_the_refiner_node_refines_and_publishes_a_certified_grid(context, tmp_path):
    """In-process: configure starts the refinement in its worker; the certified grid arrives latched."""
    from rclpy.parameter import Parameter

    from march_ros.msg import ValueGrid
    from march_ros.nodes.qos import LATCHED_QOS
    from march_ros.nodes.refiner_node import RefinerNode

    refiner = RefinerNode(parameter_overrides=[Parameter("output_dir", value=str(tmp_path)),
                                               Parameter("grid_shape", value=[31, 31])])
    context.append(refiner)
    _activate(refiner)
    probe = _probe(context)
    got = []
    probe.create_subscription(ValueGrid, "value_grid", got.append, LATCHED_QOS)
    _spin([refiner, probe], lambda: got, timeout=120.0)
    assert list(got[0].shape) == [31, 31] and got[0].certified and got[0].system == "cruise"
    assert list(tmp_path.glob("*.npz")), "the result file is written before it is published"


def test_runtime_parameter_changes_are_refused_or_checked_against_the_current_set(context):
    """A plant reads its parameters once: every change is refused (not accepted and ignored). The filter checks
    a change against its current parameters: an R_diag of the configured unicycle's length is accepted, one of
    another length refused; a retired parameter (backend) in the overrides is a warning, configure succeeds."""
    from rclpy.lifecycle import TransitionCallbackReturn
    from rclpy.parameter import Parameter

    from march_ros.nodes.cruise_plant import CruisePlant
    from march_ros.nodes.filter_node import FilterNode

    plant = CruisePlant()
    context.append(plant)
    res = plant.set_parameters([Parameter("rate", value=50.0)])[0]
    assert not res.successful and "apply at start only" in res.reason and plant.rate == 100.0

    flt = FilterNode(parameter_overrides=[Parameter("system", value="unicycle"),
                                          Parameter("backend", value="osqp_cached")])
    context.append(flt)
    assert flt.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert flt.set_parameters([Parameter("R_diag", value=[1.0, 2.0])])[0].successful
    res = flt.set_parameters([Parameter("R_diag", value=[1.0])])[0]
    assert not res.successful and "R" in res.reason, res.reason
    res = flt.set_parameters([Parameter("gamma", value=-1.0)])[0]
    assert not res.successful and res.reason == "parameter gamma: must be >= 0, got -1"
