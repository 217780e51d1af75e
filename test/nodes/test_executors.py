"""march_ros.nodes.executors.run_node, the one run and shutdown path of every node process: how a signal
that lands inside rclpy's native code ends the spin.

rclpy converts a message taken from DDS into a Python object by calling back into Python; the
StopSignal that the node's SIGINT handler raises there comes out of ``spin_once`` as pybind11's
``RuntimeError: Unable to convert call argument '0' to Python object`` (a closed-loop plant that is
stopped while commands still arrive meets it). Each case runs ``run_node`` in a process of its own, with a real rclpy node
and an executor whose ``spin_once`` stands in for that native call.
"""
from __future__ import annotations

import subprocess
import sys

from ros_harness import REPO_ROOT

PROBE = r"""
import os, signal, sys, time
sys.path.insert(0, sys.argv[2])
from rclpy.node import Node
from march_ros.nodes.executors import run_node

class Executor:
    # spin_once stands in for rclpy's: the signal lands while native code runs Python, which wraps the
    # StopSignal into a RuntimeError as pybind11 does
    def __init__(self):
        self.calls = 0
        if sys.argv[1] == "build":  # the signal lands while the executor is being built
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5.0)
            raise AssertionError("the signal did not interrupt")
    def add_node(self, node):
        pass
    def spin_once(self, timeout_sec=None):
        self.calls += 1
        if sys.argv[1] == "bug":
            raise RuntimeError("a bug in a callback")
        if self.calls == 3:
            try:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(5.0)
            except BaseException:
                raise RuntimeError("Unable to convert call argument '0' to Python object")
            raise AssertionError("the signal did not interrupt")
        time.sleep(0.01)
    def shutdown(self):
        print("executor shut down", flush=True)

def on_exit(node):
    print("on_exit ran", flush=True)

sys.exit(run_node("probe", lambda: Node("probe"), argv=[], on_exit=on_exit, executor_factory=Executor))
"""


def _run(mode: str, ros_env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", PROBE, mode, str(REPO_ROOT)], env=ros_env.env, timeout=60,
                          capture_output=True, text=True)


def test_a_signal_that_interrupts_rclpy_inside_a_take_is_a_clean_stop(ros_env):
    """The wrapped interrupt after a signal is the stop: exit 0, the shutdown steps run, one line says why."""
    out = _run("signal", ros_env)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "on_exit ran" in out.stdout and "executor shut down" in out.stdout
    assert "probe: stopping on a signal (it interrupted rclpy: RuntimeError: Unable to convert" in out.stderr
    assert "Traceback" not in out.stderr


def test_an_exception_of_the_spin_without_a_signal_is_not_swallowed(ros_env):
    """Without a signal, an exception out of the spin is a failure: it propagates (exit 1, traceback), after
    the shutdown steps."""
    out = _run("bug", ros_env)
    assert out.returncode == 1, out.stdout + out.stderr
    assert "RuntimeError: a bug in a callback" in out.stderr and "Traceback" in out.stderr
    assert "on_exit ran" in out.stdout and "executor shut down" in out.stdout


def test_a_signal_while_the_executor_is_built_is_a_clean_stop(ros_env):
    """Exit 0 without a traceback; the node's shutdown steps run (there is no executor to shut down)."""
    out = _run("build", ros_env)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "on_exit ran" in out.stdout and "executor shut down" not in out.stdout
    assert "Traceback" not in out.stderr
