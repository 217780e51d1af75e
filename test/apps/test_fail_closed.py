"""Fault injection over loopback DDS: kill -9 of a node in the running cruise loop.

Real processes (march_ros.launcher: grid publisher, cbf_filter, nominal_controller,
cruise_plant); this process listens to safe_command / filter_status. Each test
asserts what is published and that the plant saw 0 violations of 40 <= r <= 60.
"""
from __future__ import annotations

import os
import re
import signal
import time

import numpy as np

import pytest

from ros_harness import assert_loopback, proc_environ

pytest.importorskip("rclpy")
pytest.importorskip("march_ros.msg")

from march_ros.launcher import FILTER_MODULE, ChildProcess, ClosedLoop, LoopConfig  # noqa: E402

U_MAX = 4855.95
DURATION = 8.0
COMMAND_TIMEOUT = 0.2


class Listener:
    """safe_command and filter_status of the running loop, with receipt times (monotonic)."""

    def __init__(self, node, executor):
        from march_ros.msg import Control, FilterStatus

        self.node, self.executor = node, executor
        self.cmds, self.status = [], []
        node.create_subscription(Control, "/safe_command",
                                 lambda m: self.cmds.append((time.monotonic(), list(m.u),
                                                             m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec)),
                                 200)
        node.create_subscription(FilterStatus, "/filter_status",
                                 lambda m: self.status.append((time.monotonic(), m)), 200)

    def spin_until(self, pred, timeout, loop=None):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)
            if pred():
                return True
            if loop is not None:
                plant = loop.child(loop.plant_name)
                assert plant.alive(), plant.log_text()[-2000:]
        return False


def _run_loop(tmp_path, ros_env, duration=DURATION, **cfg_kw):
    cfg = LoopConfig(duration=duration, initial_state=(0.0, 50.0), use_filter=True,
                     command_timeout=COMMAND_TIMEOUT, grid_cache_dir=str(tmp_path / "grids"), **cfg_kw)
    return ClosedLoop(cfg, log_dir=str(tmp_path / "loop"), domain_id=ros_env.domain_id)


def _kill9(child):
    os.kill(child.pid, signal.SIGKILL)
    child.popen.wait(timeout=10)


def test_kill_nominal_filter_keeps_answering(ros_env, tmp_path, rclpy_node):
    """kill -9 of the nominal controller: the filter answers every state with the fallback command
    filtered (stale_nominal), never the stale nominal; no command gap reaches the plant's timeout."""
    node, executor = rclpy_node
    lis = Listener(node, executor)
    loop = _run_loop(tmp_path, ros_env)
    try:
        loop.start(timeout=90)
        envs = {c.name: proc_environ(c.pid) for c in loop.children}
        # kill once the loop filters normally (DDS discovery of the nominal may take a few seconds)
        assert lis.spin_until(lambda: sum(s.reason in ("ok", "inactive") for _, s in lis.status) >= 100, 60,
                              loop), "loop did not start"
        t_kill, t_kill_wall = time.monotonic(), time.time()
        _kill9(loop.child("nominal_controller"))
        plant = loop.child("cruise_plant")
        while not plant.wait_for_or_none(r"^PLANT_SUMMARY ", 0.0):
            executor.spin_once(timeout_sec=0.01)
            assert plant.alive(), plant.log_text()[-2000:]
        summary = loop.wait_done(timeout=60)
        lis.spin_until(lambda: False, 0.3)
        flt_log = loop.child("cbf_filter").log_text()
        plant_log = plant.log_text()
        assert loop.child("cbf_filter").alive()
    finally:
        loop.stop()
    # gaps between the states the filter answered (each command carries its state's stamp), so this
    # test process's own receive delays under load do not count
    gaps = np.diff(sorted(stamp for t, _, stamp in lis.cmds if t >= t_kill))
    print(f"\nsummary {summary}\nlargest command gap after the kill: {gaps.max():.3f} s")
    assert summary["violations"] == 0 and 40.0 <= summary["min_r"] and summary["max_r"] <= 60.0, summary
    # commands kept coming: no gap reached the plant's command timeout after the kill, and the plant's
    # watchdog never had to act from then on
    assert gaps.max() < COMMAND_TIMEOUT, gaps.max()
    late = [float(m) for m in re.findall(r"\[WARN\] \[(\d+\.\d+)\] \[cruise_plant\]: WATCHDOG: no command",
                                         plant_log)]
    assert not [t for t in late if t > t_kill_wall], plant_log[-2000:]
    after = [s for t, s in lis.status if t > t_kill + 0.5]
    assert len(after) > 100, len(after)
    assert {s.reason for s in after} <= {"stale_nominal"}, {s.reason for s in after}
    nominals = {tuple(s.u_nominal) for s in after}
    assert len(nominals) == 1  # the last nominal received before the kill, never updated again
    for s in after:
        assert s.fallback and -U_MAX <= s.u_safe[0] <= U_MAX
        # the published control is the QP-filtered fallback command (0 N here), checked against
        # the constraint; the bang-bang planner's answers (QP infeasible) carry no slack guarantee
        if s.qp_status.startswith("solved") or s.qp_status == "inactive":
            assert s.constraint_slack >= -1e-6
    counts = dict(zip(after[-1].fault_names, after[-1].fault_counts))
    assert counts["stale_nominal"] >= len(after)
    assert "FAIL-CLOSED stale_nominal" in flt_log and "Traceback" not in flt_log
    for name, env in envs.items():
        assert_loopback(env, ros_env.domain_id, who=name)


def test_kill_filter_plant_watchdog_and_restart(ros_env, tmp_path, rclpy_node):
    """kill -9 of the filter: the plant's watchdog brakes (0 violations); a filter restarted 1 s later
    commands again (time measured and printed) without shared-memory transport errors."""
    node, executor = rclpy_node
    lis = Listener(node, executor)
    # 30 s of simulation: the plant must still run when the restarted filter has its grid (a new process
    # imports rclpy and numba and its receiver recomputes the grid's certificate: seconds on a loaded machine)
    loop = _run_loop(tmp_path, ros_env, duration=30.0)
    try:
        loop.start(timeout=90)
        assert lis.spin_until(lambda: len(lis.cmds) >= 200, 60, loop), "loop did not start"
        flt = loop.child("cbf_filter")
        ros_args = flt.cmd[flt.cmd.index("--ros-args") + 1:]
        t_kill = time.monotonic()
        _kill9(flt)
        lis.spin_until(lambda: False, 1.0, loop)
        n_before = len(lis.cmds)
        t_restart = time.monotonic()
        new = ChildProcess("cbf_filter_restarted", FILTER_MODULE, ros_args, loop.env, loop.log_dir)
        loop.children.append(new)
        assert lis.spin_until(lambda: len(lis.cmds) > n_before, 60, loop), new.log_text()[-3000:]
        t_first = lis.cmds[n_before][0]
        # first command computed from a received state and the grid (not a blind fallback)
        assert lis.spin_until(lambda: any(t > t_restart and s.reason in ("ok", "inactive", "qp_infeasible")
                                          for t, s in lis.status), 30, loop)
        t_normal = next(t for t, s in lis.status if t > t_restart and s.reason in ("ok", "inactive",
                                                                                   "qp_infeasible"))
        plant = loop.child("cruise_plant")
        while not plant.wait_for_or_none(r"^PLANT_SUMMARY ", 0.0):
            executor.spin_once(timeout_sec=0.01)
            assert plant.alive(), plant.log_text()[-2000:]
        summary = loop.wait_done(timeout=60)
        new_log, plant_log = new.log_text(), plant.log_text()
    finally:
        loop.stop()
    print(f"\nsummary {summary}")
    print(f"restart -> first command {t_first - t_restart:.3f} s, -> first filtered command "
          f"{t_normal - t_restart:.3f} s; kill -> first command {t_first - t_kill:.3f} s")
    assert summary["violations"] == 0 and 40.0 <= summary["min_r"] and summary["max_r"] <= 60.0, summary
    assert summary["timeouts"] > 0 and summary["timeout_episodes"] >= 1, summary  # the watchdog ran
    assert "WATCHDOG: no command" in plant_log and "WATCHDOG: commands again" in plant_log
    for text in (new_log, plant_log):
        assert "RTPS_TRANSPORT_SHM" not in text and "Traceback" not in text, text[-3000:]
    # what the restarted filter published before its first state: the blind fallback, then filtered
    first = [s for t, s in lis.status if t > t_restart][:5]
    assert all(s.fallback or s.reason in ("ok", "inactive") for s in first)
