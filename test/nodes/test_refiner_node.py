"""The ``refiner`` lifecycle node, as a real process over loopback DDS.

Every test starts ``python -m march_ros.nodes.refiner_node`` with the session's
loopback env (``launch_node``) and talks to it from this process with rclpy:
latched topic, ``/refiner/refine`` service and action, parameter and lifecycle
services. Assertions are on codes, counts and hashes, never on wall time
(times are only printed, see ``-s``).
"""
from __future__ import annotations

import itertools
import os
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from ros_harness import REPO_ROOT, assert_loopback, matched_client, proc_environ

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("march_ros.msg")

from action_msgs.msg import GoalStatus  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from march_ros.action import Refine as RefineAction  # noqa: E402
from march_ros.msg import ValueGrid as ValueGridMsg  # noqa: E402
from march_ros.problem import RefineProblem  # noqa: E402
from march_ros.srv import Refine as RefineSrv  # noqa: E402
from march_ros.value_grid import ValueGrid  # noqa: E402

MODULE = "march_ros.nodes.refiner_node"
CRUISE = REPO_ROOT / "config" / "cruise.yaml"
#: Kernel cells of the 75x75 cruise march (config/cruise.yaml); matches the exact kernel.
CRUISE_KERNEL_75 = 667
R = RefineSrv.Response
LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
_topic_ids = itertools.count()


def _topic() -> str:
    return f"/refiner_test_{os.getpid()}_{next(_topic_ids)}"


def _start(launch_node, out_dir: Path, topic: str, *extra: str, config: Path | None = None):
    args = ["-p", f"output_dir:={out_dir}", "-p", f"publish_topic:={topic}"]
    if config is not None:
        args += ["-p", f"config_file:={config}"]
    for e in extra:
        args += ["-p", e]
    return launch_node(MODULE, ros_args=args, name="refiner")


def _wait(executor, fut, proc, timeout=60.0):
    deadline = time.monotonic() + timeout
    while not fut.done():
        executor.spin_once(timeout_sec=0.05)
        assert proc.alive(), f"refiner died:\n{proc.log_text()[-4000:]}"
        assert time.monotonic() < deadline, f"no answer within {timeout} s; log:\n{proc.log_text()[-4000:]}"
    return fut.result()


def _query(executor, client, request, proc, timeout=60.0, resend_every=5.0):
    """Call an idempotent service (get_state, list/get_parameters), sending the request again when no answer came
    within ``resend_every`` s: a request sent while the server's endpoints are still matching (a server that just
    replaced one of the same name) is dropped by DDS, and waiting on it alone would wait forever."""
    deadline = time.monotonic() + timeout
    while True:
        fut = client.call_async(request)
        resend_at = time.monotonic() + resend_every
        while not fut.done() and time.monotonic() < min(resend_at, deadline):
            executor.spin_once(timeout_sec=0.05)
            assert proc.alive(), f"refiner died:\n{proc.log_text()[-4000:]}"
        if fut.done():
            return fut.result()
        client.remove_pending_request(fut)
        assert time.monotonic() < deadline, f"no answer within {timeout} s; log:\n{proc.log_text()[-4000:]}"


def _latest_grid(node, executor, topic, proc, timeout=30.0) -> ValueGridMsg:
    """Subscribe now (a late joiner) and return the latched grid."""
    got = []
    sub = node.create_subscription(ValueGridMsg, topic, got.append, LATCHED)
    try:
        deadline = time.monotonic() + timeout
        while not got:
            executor.spin_once(timeout_sec=0.05)
            assert proc.alive(), proc.log_text()[-4000:]
            assert time.monotonic() < deadline, f"no grid on {topic}; log:\n{proc.log_text()[-4000:]}"
        return got[-1]
    finally:
        node.destroy_subscription(sub)


def _request(shape=(), scheme="", solver="", eps=0.0, force=False, cls=RefineSrv.Request):
    req = cls()
    req.grid_shape = [int(v) for v in shape]
    req.scheme, req.solver, req.eps, req.force = scheme, solver, float(eps), bool(force)
    return req


def _action_client(node, executor, proc, timeout=60.0):
    """An ActionClient of ``/refiner/refine`` whose goal requests are known to reach the server and be answered:
    ``wait_for_server`` only says the client discovered the server, and a goal sent while the server's side is
    still matching the client is dropped by DDS (no answer, ever). An invalid goal (answered at once with
    INVALID_REQUEST, no state) is sent until one answer arrives."""
    ac = ActionClient(node, RefineAction, "/refiner/refine")
    assert ac.wait_for_server(timeout_sec=30), proc.log_text()[-3000:]
    deadline = time.monotonic() + timeout
    while True:
        fut = ac.send_goal_async(_request(scheme="bogus", cls=RefineAction.Goal))
        resend = time.monotonic() + 5.0
        while not fut.done() and time.monotonic() < resend:
            executor.spin_once(timeout_sec=0.05)
            assert proc.alive(), f"refiner died:\n{proc.log_text()[-4000:]}"
        if fut.done():
            gh = fut.result()
            if gh.accepted:
                res = _wait(executor, gh.get_result_async(), proc)
                assert res.result.error_code == R.INVALID_REQUEST, res.result.error_msg
            return ac
        assert time.monotonic() < deadline, f"no goal answered within {timeout} s:\n{proc.log_text()[-3000:]}"


def _refine_client(node, executor, proc):
    """A ``~/refine`` client whose answers arrive (:func:`ros_harness.matched_client`); the probe, an unknown
    scheme, is answered at once with INVALID_REQUEST (or BUSY / not configured) and changes nothing."""
    return matched_client(node, executor, RefineSrv, "/refiner/refine", _request(scheme="bogus"), proc)


def _call(node, executor, proc, req, timeout=60.0):
    cli = _refine_client(node, executor, proc)
    try:
        return _wait(executor, cli.call_async(req), proc, timeout)
    finally:
        node.destroy_client(cli)


def _set_param(node, executor, proc, param: Parameter):
    cli = node.create_client(SetParameters, "/refiner/set_parameters")
    try:
        assert cli.wait_for_service(timeout_sec=30)
        req = SetParameters.Request()
        req.parameters = [param.to_parameter_msg()]
        return _query(executor, cli, req, proc).results[0]  # setting a value twice is harmless
    finally:
        node.destroy_client(cli)


def _values(msg) -> np.ndarray:
    return np.frombuffer(memoryview(msg.values), dtype=np.float64).reshape(tuple(msg.shape))


def _stamp(msg) -> tuple:
    return (msg.header.stamp.sec, msg.header.stamp.nanosec)


# --------------------------------------------------------------------------- tests

def test_startup_refine_publishes_latched_grid(launch_node, rclpy_node, ros_env, tmp_path):
    """refine_on_startup: the 75x75 cruise grid reaches a late subscriber, certified, 667 cells."""
    topic = _topic()
    proc = _start(launch_node, tmp_path / "grids", topic)
    proc.wait_for_log(r"published value grid", timeout=60)
    assert_loopback(proc_environ(proc.pid), ros_env.domain_id, "refiner")
    time.sleep(0.3)  # clearly after the publish
    node, executor = rclpy_node
    msg = _latest_grid(node, executor, topic, proc)
    want_hash = RefineProblem.from_file(str(CRUISE)).problem_hash()
    assert msg.problem_hash == want_hash
    assert list(msg.shape) == [75, 75] and msg.system == "cruise"
    assert msg.kernel_cells == CRUISE_KERNEL_75
    assert int(np.count_nonzero(_values(msg) >= 0)) == CRUISE_KERNEL_75
    assert msg.certified and msg.certificate_leaky_cells == 0
    assert msg.stop_reason in ("no_leaks", "converged") and msg.iterations > 0 and msg.hamiltonians > 0
    # written atomically to <output_dir>/<hash>.npz, the same values
    vg = ValueGrid.load(str(tmp_path / "grids" / f"{want_hash}.npz"))
    assert vg.meta["problem_hash"] == want_hash
    np.testing.assert_array_equal(vg.values, _values(msg))
    assert not list((tmp_path / "grids").glob(".tmp-*"))
    m = proc.wait_for_log(r"refinement done: .* wall_time=([0-9.]+) s")
    print(f"\nstartup refine 75x75 through the node: {float(m.group(1)):.3f} s")


def test_service_overrides_and_busy(launch_node, rclpy_node, tmp_path):
    """Override request returns OK with stats and publishes; a concurrent request is BUSY."""
    topic = _topic()
    proc = _start(launch_node, tmp_path / "grids", topic)
    proc.wait_for_log(r"published value grid", timeout=60)
    node, executor = rclpy_node
    cli = _refine_client(node, executor, proc)

    # cached default problem: OK from_cache, measure the round trip
    t0 = time.perf_counter()
    cached = _wait(executor, cli.call_async(_request()), proc)
    rtt = time.perf_counter() - t0
    assert cached.error_code == R.OK, cached.error_msg
    assert cached.from_cache and cached.kernel_cells == CRUISE_KERNEL_75
    print(f"\nservice round trip (cached answer): {1000 * rtt:.1f} ms")

    # 51x51 first-order: several seconds of solver time; a second request meanwhile -> BUSY
    want = RefineProblem.from_file(str(CRUISE)).with_overrides(grid_shape=[51, 51], scheme="first")
    t0 = time.perf_counter()
    fut = cli.call_async(_request(shape=(51, 51), scheme="first"))
    deadline = time.monotonic() + 30
    while "service: refinement started" not in proc.log_text():
        executor.spin_once(timeout_sec=0.02)
        assert time.monotonic() < deadline and not fut.done(), proc.log_text()[-3000:]
    busy = _wait(executor, cli.call_async(_request(force=True)), proc)
    assert not fut.done(), "the override refinement finished before the BUSY probe; test is void"
    assert busy.error_code == R.BUSY and "busy" in busy.error_msg
    resp = _wait(executor, fut, proc, timeout=120)
    elapsed = time.perf_counter() - t0
    assert resp.error_code == R.OK, resp.error_msg
    assert not resp.from_cache and resp.error_msg == ""
    assert resp.problem_hash == want.problem_hash()
    assert resp.kernel_cells > 0 and resp.iterations > 0 and resp.hamiltonians > 0 and resp.wall_time > 0
    assert Path(resp.output_path) == tmp_path / "grids" / f"{want.problem_hash()}.npz"
    assert ValueGrid.load(resp.output_path).kernel_cells == resp.kernel_cells
    msg = _latest_grid(node, executor, topic, proc)
    assert msg.problem_hash == want.problem_hash() and list(msg.shape) == [51, 51]
    assert msg.scheme == "first" and msg.kernel_cells == resp.kernel_cells and msg.certified
    print(f"service refine 51x51 first: solver {resp.wall_time:.2f} s, round trip {elapsed:.2f} s, "
          f"{resp.iterations} iterations, kernel {resp.kernel_cells}")

    # the same request again: served from the cache, not recomputed
    again = _wait(executor, cli.call_async(_request(shape=(51, 51), scheme="first")), proc)
    assert again.error_code == R.OK and again.from_cache and again.kernel_cells == resp.kernel_cells
    assert proc.log_text().count("service: refinement started") == 1


def test_bad_requests_and_parameters_are_rejected(launch_node, rclpy_node, tmp_path):
    """INVALID_REQUEST names the field; set_parameters rejects with a reason; node survives."""
    topic = _topic()
    proc = _start(launch_node, tmp_path / "grids", topic)
    proc.wait_for_log(r"published value grid", timeout=60)
    node, executor = rclpy_node
    cases = [(_request(scheme="bogus"), "request.scheme"),
             (_request(solver="nope"), "request.solver"),
             (_request(eps=-1.0), "request.eps"),
             (_request(eps=float("nan")), "request.eps"),
             (_request(shape=(51, 51, 51)), "request.grid_shape"),
             (_request(shape=(51, 1)), "request.grid_shape[1]"),
             (_request(shape=(100000, 100000)), "coarser grid")]
    for req, field in cases:
        resp = _call(node, executor, proc, req)
        assert resp.error_code == R.INVALID_REQUEST, (field, resp.error_msg)
        assert field in resp.error_msg, resp.error_msg
    assert "bogus" in _call(node, executor, proc, _request(scheme="bogus")).error_msg
    for name, ptype, value in [("scheme", Parameter.Type.STRING, "bogus"),
                               ("eps", Parameter.Type.DOUBLE, -1.0),
                               ("grid_shape", Parameter.Type.INTEGER_ARRAY, [51, 0]),
                               ("config_file", Parameter.Type.STRING, str(tmp_path / "missing.yaml")),
                               ("publish_topic", Parameter.Type.STRING, "/elsewhere")]:
        res = _set_param(node, executor, proc, Parameter(name, ptype, value))
        assert not res.successful, name
        assert name in res.reason, res.reason
    assert proc.alive()
    good = _call(node, executor, proc, _request(shape=(51, 51), scheme="eno2"))
    assert good.error_code == R.OK, good.error_msg
    assert good.kernel_cells > 0 and not good.from_cache
    msg = _latest_grid(node, executor, topic, proc)
    assert list(msg.shape) == [51, 51] and msg.scheme == "eno2"


def test_action_feedback_cancel_and_busy_goal(launch_node, rclpy_node, tmp_path):
    """Action: feedback per iteration, OK result; a long goal is canceled -> CANCELED,
    a goal sent meanwhile is rejected, and the latched grid stays the last good one."""
    topic = _topic()
    proc = _start(launch_node, tmp_path / "grids", topic)
    proc.wait_for_log(r"published value grid", timeout=60)
    node, executor = rclpy_node
    ac = _action_client(node, executor, proc)

    feedback = []
    goal = _request(force=True, cls=RefineAction.Goal)
    gh = _wait(executor, ac.send_goal_async(goal, feedback_callback=lambda f: feedback.append(f.feedback)),
               proc)
    assert gh.accepted
    res = _wait(executor, gh.get_result_async(), proc)
    assert res.status == GoalStatus.STATUS_SUCCEEDED
    assert res.result.error_code == R.OK and res.result.kernel_cells == CRUISE_KERNEL_75
    assert not res.result.from_cache
    assert feedback, "no feedback received"
    assert feedback[0].iteration == 0
    its = [f.iteration for f in feedback]
    assert its == sorted(its) and max(its) < res.result.iterations
    hams = [f.hamiltonians for f in feedback]
    assert hams == sorted(hams) and hams[-1] <= res.result.hamiltonians
    assert all(f.active_cells > 0 for f in feedback)
    good_hash = res.result.problem_hash

    # a long goal (global on 201x201: ~200 steps of the whole grid, seconds), canceled after three feedbacks
    fb2 = []
    big = _request(shape=(201, 201), solver="global", force=True, cls=RefineAction.Goal)
    gh2 = _wait(executor, ac.send_goal_async(big, feedback_callback=lambda f: fb2.append(f.feedback)), proc)
    assert gh2.accepted
    deadline = time.monotonic() + 30
    while len(fb2) < 3:
        executor.spin_once(timeout_sec=0.02)
        assert time.monotonic() < deadline, proc.log_text()[-3000:]
    # meanwhile: another goal is rejected, a service call answers BUSY
    gh3 = _wait(executor, ac.send_goal_async(_request(cls=RefineAction.Goal)), proc)
    assert not gh3.accepted
    busy = _call(node, executor, proc, _request())
    assert busy.error_code == R.BUSY
    _wait(executor, gh2.cancel_goal_async(), proc)
    res2 = _wait(executor, gh2.get_result_async(), proc)
    assert res2.status == GoalStatus.STATUS_CANCELED
    assert res2.result.error_code == R.CANCELED and "canceled" in res2.result.error_msg
    assert 0 < res2.result.iterations
    assert res2.result.output_path == ""
    # feedback is throttled to <= 10 Hz (gaps measured on the node's own clock)
    gaps = [b.elapsed - a.elapsed for a, b in zip(fb2, fb2[1:])]
    assert all(g >= 0.099 for g in gaps), gaps
    msg = _latest_grid(node, executor, topic, proc)
    assert msg.problem_hash == good_hash and msg.kernel_cells == CRUISE_KERNEL_75
    big_hash = RefineProblem.from_file(str(CRUISE)).with_overrides(solver="global", grid_shape=[201, 201]).problem_hash()
    assert res2.result.problem_hash == big_hash
    assert not (tmp_path / "grids" / f"{big_hash}.npz").exists()
    # the node is free again
    res3 = _wait(executor, _wait(executor, ac.send_goal_async(_request(cls=RefineAction.Goal)), proc)
                 .get_result_async(), proc)
    assert res3.result.error_code == R.OK and res3.result.from_cache
    ac.destroy()


def test_failed_refinements_keep_last_good_grid(launch_node, rclpy_node, tmp_path):
    """Empty kernel (cruise, quadcopter) or failed certificate -> NO_VALID_CBF, no
    convergence -> FAILED; nothing written or published, the latched grid is unchanged."""
    topic = _topic()
    proc = _start(launch_node, tmp_path / "grids", topic)
    proc.wait_for_log(r"published value grid", timeout=60)
    node, executor = rclpy_node
    good = _latest_grid(node, executor, topic, proc)
    assert good.kernel_cells == CRUISE_KERNEL_75

    # 40.3 <= r <= 40.6: narrower than the grid spacing (0.81 m): no node is ever safe
    cfg = yaml.safe_load(CRUISE.read_text())
    cfg["system"]["params"].update(r_min=40.3, r_max=40.6)
    empty = tmp_path / "empty.yaml"
    empty.write_text(yaml.safe_dump(cfg))
    res = _set_param(node, executor, proc, Parameter("config_file", Parameter.Type.STRING, str(empty)))
    assert res.successful, res.reason
    resp = _call(node, executor, proc, _request(force=True))
    assert resp.error_code == R.NO_VALID_CBF, resp.error_msg
    assert resp.error_msg == "no valid CBF: the viability kernel is empty"
    assert resp.kernel_cells == 0 and resp.output_path == ""
    assert resp.problem_hash == RefineProblem.from_file(str(empty)).problem_hash()
    assert not (tmp_path / "grids" / f"{resp.problem_hash}.npz").exists()
    # the action says the same
    ac = _action_client(node, executor, proc)
    gh = _wait(executor, ac.send_goal_async(_request(cls=RefineAction.Goal)), proc)
    res = _wait(executor, gh.get_result_async(), proc)
    assert res.status == GoalStatus.STATUS_ABORTED and res.result.error_code == R.NO_VALID_CBF
    ac.destroy()
    # certificate with zero tolerance: the march's own tol (1e-3) leaves cells it rejects
    strict = tmp_path / "strict.yaml"
    strict.write_text(yaml.safe_dump(dict(yaml.safe_load(CRUISE.read_text()), certificate={"tol": 0.0})))
    assert _set_param(node, executor, proc, Parameter("config_file", Parameter.Type.STRING, str(strict))).successful
    resp = _call(node, executor, proc, _request())
    assert resp.error_code == R.NO_VALID_CBF, resp.error_msg
    assert "certificate failed" in resp.error_msg and resp.kernel_cells == CRUISE_KERNEL_75
    assert not (tmp_path / "grids" / f"{resp.problem_hash}.npz").exists()
    # stopped by max_iterations: FAILED, naming the setting to raise
    short = yaml.safe_load(CRUISE.read_text())
    short["solver"]["max_iterations"] = 5
    (tmp_path / "short.yaml").write_text(yaml.safe_dump(short))
    assert _set_param(node, executor, proc,
                      Parameter("config_file", Parameter.Type.STRING, str(tmp_path / "short.yaml"))).successful
    resp = _call(node, executor, proc, _request())
    assert resp.error_code == R.FAILED and "max_iterations" in resp.error_msg, resp.error_msg
    assert resp.iterations == 5 and resp.output_path == ""
    # quadcopter whose two rotors together cannot lift it (2 T_max = 20 N < m g = 24.5 N)
    qcfg = yaml.safe_load((REPO_ROOT / "config" / "quadcopter.yaml").read_text())
    qcfg["system"]["params"]["T_max"] = 10.0
    weak = tmp_path / "weak_quad.yaml"
    weak.write_text(yaml.safe_dump(qcfg))
    assert _set_param(node, executor, proc, Parameter("config_file", Parameter.Type.STRING, str(weak))).successful
    resp = _call(node, executor, proc, _request(shape=(11, 9, 11, 9)), timeout=120)
    assert resp.error_code == R.NO_VALID_CBF, resp.error_msg
    assert "viability kernel is empty" in resp.error_msg and resp.kernel_cells == 0
    time.sleep(0.3)
    still = _latest_grid(node, executor, topic, proc)
    assert still.problem_hash == good.problem_hash and still.kernel_cells == CRUISE_KERNEL_75
    assert _stamp(still) == _stamp(good)
    assert proc.log_text().count("published value grid") == 1
    assert proc.alive()
    # back to a good problem: works again
    assert _set_param(node, executor, proc, Parameter("config_file", Parameter.Type.STRING, str(CRUISE))).successful
    ok = _call(node, executor, proc, _request(shape=(41, 41)))
    assert ok.error_code == R.OK and ok.kernel_cells > 0


def test_sigint_during_refinement_exits_cleanly(launch_node, tmp_path):
    """SIGINT while the startup refinement runs: the solver is canceled, exit code 0."""
    proc = _start(launch_node, tmp_path / "grids", _topic(), "grid_shape:=[401,401]")  # ~10-20 s
    proc.wait_for_log(r"startup: refinement started", timeout=60)
    time.sleep(0.3)
    assert proc.alive()
    assert proc.stop(timeout=20) == 0, proc.log_text()[-3000:]
    log = proc.log_text()
    assert "Traceback" not in log and "context is invalid" not in log, log[-3000:]
    assert "startup refinement: CANCELED canceled at iteration" in log, log[-3000:]
    assert not list((tmp_path / "grids").glob("*.npz"))


def test_restart_reloads_cache_and_corrupt_cache_recomputes(launch_node, rclpy_node, tmp_path):
    """Restart with the same config reloads the file (same stamp, no solver run); a file
    edited behind the checksum, or with flipped bytes, is detected, logged and recomputed."""
    out = tmp_path / "grids"
    topic = _topic()
    node, executor = rclpy_node
    first = _start(launch_node, out, topic)
    first.wait_for_log(r"published value grid", timeout=60)
    g1 = _latest_grid(node, executor, topic, first)
    first.stop()
    path = out / f"{g1.problem_hash}.npz"
    assert path.is_file()

    second = _start(launch_node, out, topic)
    m = second.wait_for_log(r"reloaded from cache .* load ([0-9.]+) s\)", timeout=60)
    second.wait_for_log(r"published value grid")
    g2 = _latest_grid(node, executor, topic, second)
    assert "refinement started" not in second.log_text()
    assert _stamp(g2) == _stamp(g1) and g2.problem_hash == g1.problem_hash
    np.testing.assert_array_equal(_values(g2), _values(g1))
    resp = _call(node, executor, second, _request())
    assert resp.error_code == R.OK and resp.from_cache and resp.kernel_cells == CRUISE_KERNEL_75
    print(f"\nreload from cache (75x75): {float(m.group(1)):.3f} s")
    second.stop()

    # values edited, checksum left as it was
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["values"] = arrays["values"] + 1.0
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    with pytest.raises(ValueError, match="checksum"):
        ValueGrid.load(str(path))
    third = _start(launch_node, out, topic)
    third.wait_for_log(r"cache file rejected, recomputing: .*checksum mismatch", timeout=60)
    third.wait_for_log(r"published value grid")
    assert "startup: refinement started" in third.log_text()
    assert "reloaded from cache" not in third.log_text()
    g3 = _latest_grid(node, executor, topic, third)
    assert g3.kernel_cells == CRUISE_KERNEL_75 and g3.certified and _stamp(g3) != _stamp(g1)
    np.testing.assert_array_equal(_values(g3), _values(g1))
    assert ValueGrid.load(str(path)).kernel_cells == CRUISE_KERNEL_75  # rewritten, valid again
    third.stop()

    # bytes flipped in the middle of the file
    raw = bytearray(path.read_bytes())
    mid = len(raw) // 2
    raw[mid:mid + 16] = bytes(b ^ 0xFF for b in raw[mid:mid + 16])
    path.write_bytes(bytes(raw))
    with pytest.raises(ValueError):
        ValueGrid.load(str(path))
    fourth = _start(launch_node, out, topic)
    fourth.wait_for_log(r"cache file rejected, recomputing", timeout=60)
    fourth.wait_for_log(r"published value grid")
    assert "startup: refinement started" in fourth.log_text()
    g4 = _latest_grid(node, executor, topic, fourth)
    assert g4.kernel_cells == CRUISE_KERNEL_75 and g4.certified
    assert ValueGrid.load(str(path)).kernel_cells == CRUISE_KERNEL_75


def test_bad_parameter_fails_configure_then_reconfigures(launch_node, rclpy_node, tmp_path):
    """grid_shape with 3 entries for a 2-D system: configure fails with a log naming it;
    the node stays up, answers FAILED, and after a fix configures/activates over the
    lifecycle services and publishes."""
    topic = _topic()
    # a launch value of the wrong type does not kill the node either
    typo = _start(launch_node, tmp_path / "grids", topic, "refine_on_startup:=7")
    typo.wait_for_log(r"configure failed: parameter refine_on_startup: must be true or false, got 7",
                      timeout=60)
    assert typo.alive()
    typo.stop()
    proc = _start(launch_node, tmp_path / "grids", topic, "grid_shape:=[51,51,51]")
    proc.wait_for_log(r"configure failed: parameter grid_shape: must have 2 entries", timeout=60)
    node, executor = rclpy_node
    get_state = node.create_client(GetState, "/refiner/get_state")
    assert get_state.wait_for_service(timeout_sec=30)
    st = _query(executor, get_state, GetState.Request(), proc)
    assert st.current_state.label == "unconfigured"
    resp = _call(node, executor, proc, _request())
    assert resp.error_code == R.FAILED and "not configured" in resp.error_msg

    res = _set_param(node, executor, proc, Parameter("grid_shape", Parameter.Type.INTEGER_ARRAY, [41, 41]))
    assert res.successful, res.reason
    probe = ChangeState.Request()
    probe.transition.label = "no_such_transition"  # answered success=False, the state stays
    change = matched_client(node, executor, ChangeState, "/refiner/change_state", probe, proc)
    for tid in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
        req = ChangeState.Request()
        req.transition.id = tid
        assert _wait(executor, change.call_async(req), proc).success, proc.log_text()[-3000:]
    msg = _latest_grid(node, executor, topic, proc)
    assert list(msg.shape) == [41, 41] and msg.certified and msg.kernel_cells > 0
    want = RefineProblem.from_file(str(CRUISE)).with_overrides(grid_shape=[41, 41]).problem_hash()
    assert msg.problem_hash == want

    # inactive: a refinement is served (and written) but only published on activate
    req = ChangeState.Request()
    req.transition.id = Transition.TRANSITION_DEACTIVATE
    assert _wait(executor, change.call_async(req), proc).success
    resp = _call(node, executor, proc, _request(shape=(31, 31)))
    assert resp.error_code == R.OK and Path(resp.output_path).is_file()
    assert _latest_grid(node, executor, topic, proc).problem_hash == want
    req.transition.id = Transition.TRANSITION_ACTIVATE
    assert _wait(executor, change.call_async(req), proc).success
    deadline = time.monotonic() + 30
    while (msg := _latest_grid(node, executor, topic, proc)).problem_hash != resp.problem_hash:
        assert time.monotonic() < deadline, "grid refined while inactive was not published on activate"
    assert list(msg.shape) == [31, 31]


def test_params_file_runs_node_and_documents_every_parameter(launch_node, rclpy_node, tmp_path):
    """config/refiner.yaml works with --params-file and lists (set or commented) every
    parameter the node declares; values set there arrive in the node."""
    import re

    from rcl_interfaces.srv import GetParameters, ListParameters

    params_file = REPO_ROOT / "config" / "refiner.yaml"
    doc = yaml.safe_load(params_file.read_text())["refiner"]["ros__parameters"]
    commented = set(re.findall(r"^\s*#\s*([a-z_]+):\s", params_file.read_text(), re.M))
    documented = set(doc) | commented
    topic = _topic()
    proc = launch_node(MODULE, ros_args=["--params-file", str(params_file), "-p", f"output_dir:={tmp_path}",
                                         "-p", f"publish_topic:={topic}", "-p", "scheme:=eno2"],
                       name="refiner")
    proc.wait_for_log(r"published value grid", timeout=60)
    node, executor = rclpy_node
    lst = node.create_client(ListParameters, "/refiner/list_parameters")
    assert lst.wait_for_service(timeout_sec=30)
    declared = set(_query(executor, lst, ListParameters.Request(), proc).result.names)
    declared -= {"use_sim_time", "start_type_description_service"}
    assert declared == documented, (declared ^ documented)
    get = node.create_client(GetParameters, "/refiner/get_parameters")
    assert get.wait_for_service(timeout_sec=30)
    req = GetParameters.Request()
    req.names = ["tol", "eps", "refine_on_startup", "scheme"]
    vals = _query(executor, get, req, proc).values
    assert vals[0].double_value == doc["tol"] and vals[1].double_value == doc["eps"]
    assert vals[2].bool_value is True and vals[3].string_value == "eno2"
    msg = _latest_grid(node, executor, topic, proc)
    assert msg.scheme == "eno2" and list(msg.shape) == [75, 75] and msg.certified


def test_thin_eps_request_publishes_a_sound_grid(launch_node, rclpy_node, tmp_path):
    """A ~/refine request with a band far thinner than the kernel must move (the cruise
    l is wrong deep inside at high closing speed) still gives a grid within one cell of
    the exact kernel, certified over the whole superlevel set."""
    from march_ros.systems import cruise_exact_kernel
    from kernel_checks import beyond_one_cell

    topic = _topic()
    proc = _start(launch_node, tmp_path / "grids", topic)
    proc.wait_for_log(r"published value grid", timeout=60)
    node, executor = rclpy_node
    # (the same forced request twice publishes the same grid: it may be sent again)
    resp = _call(node, executor, proc, _request(eps=0.3, force=True), timeout=120)
    assert resp.error_code == R.OK, resp.error_msg
    msg = _latest_grid(node, executor, topic, proc)
    want = RefineProblem.from_file(str(CRUISE)).with_overrides(eps=0.3)
    assert msg.problem_hash == want.problem_hash() and msg.certified and msg.certificate_leaky_cells == 0
    kernel = _values(msg) >= 0
    exact = cruise_exact_kernel(want.dynamics, *want.grid.mesh())
    assert beyond_one_cell(kernel, exact, (False, False)) == 0
    assert abs(int(kernel.sum()) - int(exact.sum())) <= 0.02 * exact.sum()


def test_a_second_signal_during_shutdown_is_ignored(launch_node, tmp_path):
    """Ctrl-C under ros2 launch reaches the node twice (the terminal and launch), then SIGTERM follows: the
    first signal cancels the running solve, the later ones do not interrupt the shutdown (exit 0, no
    traceback)."""
    import signal

    proc = _start(launch_node, tmp_path / "grids", _topic(), "grid_shape:=[401,401]")
    proc.wait_for_log(r"startup: refinement started", timeout=60)
    time.sleep(0.3)
    proc.popen.send_signal(signal.SIGINT)
    time.sleep(0.25)
    proc.popen.send_signal(signal.SIGINT)
    time.sleep(0.25)
    proc.popen.send_signal(signal.SIGTERM)
    assert proc.popen.wait(timeout=30) == 0, proc.log_text()[-3000:]
    assert "Traceback" not in proc.log_text(), proc.log_text()[-3000:]


def test_a_signal_while_a_node_starts_is_a_clean_stop(launch_node, tmp_path):
    """grid_server computes its grid while it is built: SIGTERM then exits 0 with 'stopped while starting'."""
    import signal

    proc = launch_node("march_ros.nodes.grid_server", ros_args=["-p", "grid_shape:=[801, 801]",
                                                                "-p", f"topic:={_topic()}"], name="grid_server")
    proc.wait_for_log("computing the value grid")  # the 801x801 refinement runs inside the constructor
    time.sleep(0.3)   # (it takes 2.8 s on a fast machine)
    assert proc.alive()
    proc.popen.send_signal(signal.SIGTERM)
    assert proc.popen.wait(timeout=30) == 0, proc.log_text()[-3000:]
    assert "stopped while starting" in proc.log_text() and "Traceback" not in proc.log_text()
