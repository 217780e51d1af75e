"""The cbf_filter lifecycle node as a real process over loopback DDS.

This process publishes states, nominal commands and value grids and listens to
safe_command / filter_status / diagnostics, like a plant and a refiner would.
"""
from __future__ import annotations

import math
import os
import time

import pytest

from ros_harness import assert_loopback, matched_client

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("march_ros.msg")

U_MAX = 4855.95
BLIND = -123.0  # configured fallback_command, distinguishable from every bang-bang value
FILTER = "march_ros.nodes.filter_node"


def _latched():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


@pytest.fixture(scope="module")
def grid_msg():
    from march_ros.nodes.conversions import value_grid_to_msg
    from march_ros.problem import RefineProblem

    problem = RefineProblem.from_file("config/cruise.yaml")
    return value_grid_to_msg(problem.value_grid(problem.solve()))


class Peer:
    """Test-side endpoints: publishes state/nominal/grid, records safe_command/status/diagnostics."""

    def __init__(self, node, executor, prefix):
        from diagnostic_msgs.msg import DiagnosticArray

        from march_ros.msg import Control, FilterStatus, State, ValueGrid

        self.node, self.executor = node, executor
        self.State, self.Control = State, Control
        self.pub_state = node.create_publisher(State, f"{prefix}/state", 10)
        self.pub_nom = node.create_publisher(Control, f"{prefix}/nominal", 10)
        self.pub_grid = node.create_publisher(ValueGrid, f"{prefix}/grid", _latched())
        self.cmds, self.status, self.diags = [], [], []
        self.sent_stamps = set()
        node.create_subscription(Control, f"{prefix}/safe", self.cmds.append, 50)
        node.create_subscription(FilterStatus, f"{prefix}/status", self.status.append, 50)
        node.create_subscription(DiagnosticArray, "/diagnostics", self.diags.append, 10)

    def spin(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def send(self, x, u, age=0.0):
        st = self.State()
        t = self.node.get_clock().now().nanoseconds * 1e-9 - age
        st.header.stamp.sec = int(math.floor(t))
        st.header.stamp.nanosec = int((t - math.floor(t)) * 1e9)
        st.x = [float(v) for v in x]
        self.sent_stamps.add((st.header.stamp.sec, st.header.stamp.nanosec))
        self.pub_state.publish(st)
        self.spin(0.01)
        c = self.Control()
        c.u = [float(v) for v in u]
        self.pub_nom.publish(c)
        return st

    def send_nominal(self, u):
        c = self.Control()
        c.u = [float(v) for v in u]
        self.pub_nom.publish(c)

    def exchange(self, x, u, pred, age=0.0, timeout=15.0, proc=None):
        """Send (x, u) every 50 ms until a FilterStatus satisfying pred arrives; return (status, command)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.status.clear()
            self.cmds.clear()
            st = self.send(x, u, age)
            self.spin(0.05)
            for s, c in zip(list(self.status), list(self.cmds)):
                if pred(s):
                    return s, c, st
            if proc is not None:
                assert proc.alive(), proc.log_text()[-3000:]
        raise AssertionError(f"no matching FilterStatus for x={x} u={u}; last: "
                             f"{[(s.reason, list(s.u_safe)) for s in self.status[-3:]]}\n"
                             f"{proc.log_text()[-3000:] if proc else ''}")


def _filter_args(prefix, *extra):
    return ["-p", f"state_topic:={prefix}/state", "-p", f"nominal_topic:={prefix}/nominal",
            "-p", f"value_grid_topic:={prefix}/grid", "-p", f"command_topic:={prefix}/safe",
            "-p", f"status_topic:={prefix}/status", "-p", f"fallback_command:=[{BLIND}]",
            "-p", "state_timeout:=0.5", "-p", "diagnostics_period:=0.3",
            # this peer sends nominals sporadically (not at a loop rate): a long nominal timeout keeps
            # them fresh between exchanges (stale nominals: test/apps/test_fail_closed.py)
            "-p", "nominal_timeout:=5.0",
            # the peer's states are not driven by the filter's commands: nothing to carry forward
            "-p", "predict_state:=false", *extra]


def test_filter_node_fail_closed_over_dds(launch_node, rclpy_node, ros_env, grid_msg):
    prefix = f"/tfn{os.getpid()}"
    proc = launch_node(FILTER, ros_args=_filter_args(prefix), name="cbf_filter")
    proc.wait_for_log(r"activated: filtering", timeout=60)
    node, executor = rclpy_node
    peer = Peer(node, executor, prefix)

    # 1. before any grid: the configured fallback, reason no_grid (never the nominal)
    # (a state arriving before its nominal is answered too: wait for the answer to the nominal)
    s, c, st = peer.exchange([0.0, 50.0], [1000.0], lambda s: s.reason == "no_grid" and s.state_age >= 0
                             and list(s.u_nominal) == [1000.0], proc=proc)
    assert s.fallback and list(c.u) == [BLIND] and list(s.u_safe) == [BLIND] and s.problem_hash == ""
    assert list(s.u_nominal) == [1000.0]
    # the command carries the stamp of a state we sent (latency measurable end to end)
    assert (c.header.stamp.sec, c.header.stamp.nanosec) in peer.sent_stamps

    # 2. a latched grid published late (after the node started) is picked up
    grid_msg.header.stamp = node.get_clock().now().to_msg()
    peer.pub_grid.publish(grid_msg)
    proc.wait_for_log(r"accepted ValueGrid", timeout=30)
    s, c, _ = peer.exchange([0.0, 50.0], [1000.0], lambda s: s.reason != "no_grid", proc=proc)
    assert (s.reason, s.fallback, s.intervened, list(c.u)) == ("inactive", False, False, [1000.0])
    assert s.problem_hash == grid_msg.problem_hash and s.value > 0
    assert "no_grid" in proc.log_text() and "recovered" in proc.log_text()

    # 3. aggressive nominal near the boundary: the QP cuts the force
    s, c, _ = peer.exchange([5.0, 46.0], [U_MAX], lambda s: s.reason == "ok", proc=proc)
    assert s.intervened and not s.fallback and -U_MAX <= c.u[0] < U_MAX - 1.0
    # the QP's answer, or a control between it and the safest that the hold check (default hold_time 0.23 s)
    # passes; either satisfies the constraint
    assert s.constraint_slack >= -1e-6 and (s.qp_status.startswith("solved") or s.qp_status == "hold_check")

    # 4. stale state -> bang-bang brake from the grid (safest control), reason stale_state
    s, c, _ = peer.exchange([5.0, 46.0], [U_MAX], lambda s: s.reason == "stale_state", age=2.0, proc=proc)
    assert s.fallback and list(c.u) == [-U_MAX] and s.state_age > 1.5
    # more nominal commands while the state stays stale: each one a fallback, logged only once
    peer.spin(0.3)
    n_logged = proc.log_text().count("FAIL-CLOSED stale_state")
    assert n_logged >= 1
    peer.status.clear()
    for _ in range(5):
        peer.send_nominal([U_MAX])
        peer.spin(0.05)
    peer.spin(0.3)
    assert [m.reason for m in peer.status] == ["stale_state"] * 5
    assert all(list(m.u_safe) == [-U_MAX] for m in peer.status)
    assert proc.log_text().count("FAIL-CLOSED stale_state") == n_logged

    # 5. state outside the grid (r = 90 > 80), nominal opening the gap further: fallback; the
    #    lookahead fallback (default) closes the gap again (r' = -v, v' = u/m), never the nominal
    s, c, _ = peer.exchange([0.0, 90.0], [-U_MAX], lambda s: s.reason == "state_outside_grid", proc=proc)
    assert s.fallback and list(c.u) == [U_MAX]

    # 6. NaN state -> the blind fallback; NaN nominal at a good state -> the safest control.
    #    (state and nominal travel on two topics: a status may pair the new nominal with the
    #    previous state, so wait for the status of this pair: reason + nominal length + fallback)
    def bad(n_u, want):
        return lambda s: s.reason == "bad_input" and len(s.u_nominal) == n_u and list(s.u_safe) == want

    s, c, _ = peer.exchange([float("nan"), 50.0], [0.0], bad(1, [BLIND]), proc=proc)
    assert s.fallback and list(c.u) == [BLIND]
    s, c, _ = peer.exchange([5.0, 46.0], [float("nan")], bad(1, [-U_MAX]), proc=proc)
    assert s.fallback and list(c.u) == [-U_MAX] and math.isnan(s.u_nominal[0])
    s, c, _ = peer.exchange([5.0, 46.0, 1.0], [0.0], bad(1, [BLIND]), proc=proc)
    assert list(c.u) == [BLIND]
    s, c, _ = peer.exchange([5.0, 46.0], [0.0, 1.0], bad(2, [-U_MAX]), proc=proc)
    assert list(c.u) == [-U_MAX] and s.fallback

    # 7. a broken grid message is rejected, the last good grid stays
    from march_ros.msg import ValueGrid

    broken = ValueGrid()
    broken.system = "cruise"
    broken.shape = [75, 75]
    broken.lo, broken.hi, broken.periodic = [-20.0, 20.0], [20.0, 80.0], [False, False]
    broken.values = [0.0] * 10
    broken.problem_hash = "broken"
    peer.pub_grid.publish(broken)
    proc.wait_for_log(r"rejected ValueGrid message: ValueGrid\.values: has 10 entries", timeout=30)
    wrong_sys = ValueGrid()
    for f in ("shape", "lo", "hi", "periodic", "values", "control_lo", "control_hi", "system_params_json"):
        setattr(wrong_sys, f, getattr(grid_msg, f))
    wrong_sys.system = "quadcopter"
    wrong_sys.problem_hash = "wrong"
    peer.pub_grid.publish(wrong_sys)
    proc.wait_for_log(r"rejected ValueGrid message: ValueGrid\.system", timeout=30)
    s, c, _ = peer.exchange([0.0, 50.0], [500.0], lambda s: s.reason == "inactive", proc=proc)
    assert s.problem_hash == grid_msg.problem_hash and list(c.u) == [500.0]

    # 8. counters in FilterStatus and /diagnostics; each fault logged once per episode
    names = list(s.fault_names)
    counts = dict(zip(names, s.fault_counts))
    assert counts["no_grid"] >= 1 and counts["stale_state"] >= 1 and counts["state_outside_grid"] >= 1
    rejected = counts.pop("grid_rejected")  # a rejected grid is a fault but publishes no fallback
    assert rejected == 2
    assert counts["bad_input"] >= 4 and s.fallbacks >= sum(counts.values()) - 1
    peer.diags.clear()
    deadline = time.monotonic() + 10
    diag = None
    while time.monotonic() < deadline and diag is None:
        peer.spin(0.1)
        for arr in peer.diags:
            for st_ in arr.status:
                kv = {k.key: k.value for k in st_.values}
                if st_.name == "march_ros: cbf_filter" and int(kv.get("grid_rejections", 0)) >= 2:
                    diag = (st_, kv)
    assert diag is not None, "no /diagnostics with the fault counts"
    assert int(diag[1]["stale_state"]) >= 1 and int(diag[1]["grid_rejections"]) == 2
    assert int(diag[1]["bad_input"]) >= 4 and int(diag[1]["no_grid"]) >= 1
    assert diag[1]["problem_hash"] == grid_msg.problem_hash
    log = proc.log_text()
    assert "Traceback" not in log
    assert proc.alive()
    assert_loopback(proc.snapshot_environ(), ros_env.domain_id, who="cbf_filter")
    assert proc.stop() == 0


def test_bad_parameters_fail_configure_and_node_stays_alive(launch_node, rclpy_node):
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    prefix = f"/tfb{os.getpid()}"
    proc = launch_node(FILTER, ros_args=_filter_args(prefix, "-p", "gamma:=-1.0", "-p", "R_diag:=[0.0]",
                                                       "-r", "__node:=cbf_filter_bad"), name="cbf_filter_bad")
    proc.wait_for_log(r"configure failed: parameter gamma: must be >= 0", timeout=60)
    proc.wait_for_log(r"staying unconfigured", timeout=10)
    node, executor = rclpy_node

    probes = {GetState: GetState.Request(), SetParameters: SetParameters.Request(parameters=[]),
              ChangeState: ChangeState.Request(transition=Transition(label="no_such_transition"))}
    clients = {}

    def call(srv_type, name, req):
        if name not in clients:  # answers known to arrive (see matched_client); the probes change nothing
            clients[name] = matched_client(node, executor, srv_type, name, probes[srv_type], proc)
        fut = clients[name].call_async(req)
        end = time.monotonic() + 20
        while not fut.done() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        assert fut.done(), name
        return fut.result()

    assert call(GetState, "/cbf_filter_bad/get_state", GetState.Request()).current_state.label == "unconfigured"

    def set_param(name, value):
        p = Parameter(name=name)
        if isinstance(value, float):
            p.value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
        elif isinstance(value, str):
            p.value = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
        else:
            p.value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=value)
        return call(SetParameters, "/cbf_filter_bad/set_parameters", SetParameters.Request(parameters=[p])).results[0]

    # configure again without fixing: still fails with the clear message, node alive
    res = call(ChangeState, "/cbf_filter_bad/change_state",
               ChangeState.Request(transition=Transition(id=Transition.TRANSITION_CONFIGURE)))
    assert res.success is False and proc.alive()
    assert proc.log_text().count("configure failed: parameter gamma") >= 2
    assert call(GetState, "/cbf_filter_bad/get_state", GetState.Request()).current_state.label == "unconfigured"
    # bad runtime values are refused with the parameter named; good ones accepted one at a time
    r = set_param("trigger", "sometimes")
    assert not r.successful and "trigger" in r.reason
    r = set_param("gamma", -2.0)
    assert not r.successful and "gamma" in r.reason
    proc.wait_for_log(r"refused parameter change: parameter trigger", timeout=10)
    assert set_param("gamma", 1.0).successful
    res = call(ChangeState, "/cbf_filter_bad/change_state",
               ChangeState.Request(transition=Transition(id=Transition.TRANSITION_CONFIGURE)))
    assert res.success is False  # R_diag is still bad
    proc.wait_for_log(r"configure failed: parameter R_diag", timeout=10)
    assert set_param("R_diag", [2.0]).successful
    for tid in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
        res = call(ChangeState, "/cbf_filter_bad/change_state",
                   ChangeState.Request(transition=Transition(id=tid)))
        assert res.success, proc.log_text()[-2000:]
    assert call(GetState, "/cbf_filter_bad/get_state", GetState.Request()).current_state.label == "active"
    # and it now filters (no grid yet -> the configured fallback)
    peer = Peer(node, executor, prefix)
    s, c, _ = peer.exchange([0.0, 50.0], [10.0], lambda s: s.reason == "no_grid", proc=proc)
    assert list(c.u) == [BLIND]
    assert "Traceback" not in proc.log_text()

    # a wrong-typed value also fails configure cleanly (not a crash)
    proc2 = launch_node(FILTER, ros_args=_filter_args(prefix + "b", "-p", "gamma:=fast",
                                                        "-r", "__node:=cbf_filter_bad2"), name="cbf_filter_bad2")
    proc2.wait_for_log(r"configure failed: parameter gamma: must be a number, got 'fast'", timeout=60)
    time.sleep(0.5)
    assert proc2.alive() and "Traceback" not in proc2.log_text()


def test_timer_and_state_triggers(launch_node, rclpy_node, grid_msg):
    node, executor = rclpy_node
    # timer trigger: commands are published with no input at all (fail-closed: the fallback)
    prefix = f"/tft{os.getpid()}"
    proc = launch_node(FILTER, ros_args=_filter_args(prefix, "-p", "trigger:=timer", "-p", "rate:=50.0",
                                                      "-r", "__node:=cbf_filter_timer"), name="cbf_filter_timer")
    proc.wait_for_log(r"activated: filtering", timeout=60)
    peer = Peer(node, executor, prefix)
    deadline = time.monotonic() + 20
    while len(peer.status) < 5 and time.monotonic() < deadline:
        peer.spin(0.05)
    assert len(peer.status) >= 5, proc.log_text()[-2000:]
    assert {s.reason for s in peer.status} == {"no_grid"}
    assert all(list(c.u) == [BLIND] for c in peer.cmds)
    # with a grid but no state yet: stale_state (never the nominal)
    peer.pub_grid.publish(grid_msg)
    proc.wait_for_log(r"accepted ValueGrid", timeout=30)
    peer.status.clear()
    deadline = time.monotonic() + 20
    while not any(s.reason == "stale_state" for s in peer.status) and time.monotonic() < deadline:
        peer.spin(0.05)
    assert any(s.reason == "stale_state" and list(s.u_safe) == [BLIND] for s in peer.status)
    assert "no state received yet" in proc.log_text()
    assert proc.stop() == 0

    # state trigger: one command per state; without any nominal command -> bad_input, safest control
    prefix = f"/tfs{os.getpid()}"
    proc = launch_node(FILTER, ros_args=_filter_args(prefix, "-p", "trigger:=state",
                                                      "-r", "__node:=cbf_filter_state"), name="cbf_filter_state")
    proc.wait_for_log(r"activated: filtering", timeout=60)
    peer = Peer(node, executor, prefix)
    peer.pub_grid.publish(grid_msg)
    proc.wait_for_log(r"accepted ValueGrid", timeout=30)
    deadline = time.monotonic() + 20
    while not peer.status and time.monotonic() < deadline:
        st = peer.State()
        st.header.stamp = node.get_clock().now().to_msg()
        st.x = [5.0, 46.0]
        peer.pub_state.publish(st)
        peer.spin(0.05)
    assert peer.status, proc.log_text()[-2000:]
    s = peer.status[0]
    assert s.reason == "bad_input" and list(s.u_safe) == [-U_MAX]
    assert "no nominal command received yet" in proc.log_text()
    assert proc.stop() == 0
