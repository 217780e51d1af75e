"""The filter's grid receiver child: an exit that is not a shutdown is reaped, logged with its code,
counted, and a new child subscribes to the same topic (a review killed the child: no log line in 15
of 20 kills, /diagnostics said OK, new grids were never taken, the child stayed a zombie).

The children here are real processes that read the receiver's commands on stdin like
:mod:`march_ros.nodes.grid_receiver` and die by SIGKILL; no ROS traffic is involved.
"""
from __future__ import annotations

import subprocess
import sys
import time

import pytest

pytest.importorskip("rclpy")

from march_ros.nodes.filter_node import GridReceiver  # noqa: E402

#: a child that records every command it reads, and kills itself on "DIE"
CHILD = """
import os, signal, sys
log = open(sys.argv[1], "a", buffering=1)
for line in sys.stdin:
    log.write(line)
    if line.strip() == "DIE":
        os.kill(os.getpid(), signal.SIGKILL)
"""


class _Log:
    def __init__(self):
        self.lines = []

    def error(self, msg):
        self.lines.append(("error", msg))

    def warning(self, msg):
        self.lines.append(("warning", msg))

    def info(self, msg):
        self.lines.append(("info", msg))


def _wait(cond, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def test_a_killed_receiver_is_reported_and_restarted_on_the_same_topic(tmp_path):
    record = tmp_path / "commands.txt"

    def spawn():
        return subprocess.Popen([sys.executable, "-c", CHILD, str(record)], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, text=True, bufsize=1)

    log = _Log()
    first = spawn()
    rx = GridReceiver(first, log, spawn=spawn)
    rx.RESPAWN_DELAY = 0.1
    try:
        rx.subscribe("/value_grid", lambda vg, err: None)
        assert _wait(lambda: "SUB /value_grid" in record.read_text() if record.exists() else False)
        rx._send("DIE")
        assert _wait(lambda: rx.exits == 1)
        assert first.poll() == -9  # reaped: no zombie left
        assert rx.last_exit == -9
        assert any(kind == "error" and "exited with -9" in msg for kind, msg in log.lines)
        assert _wait(lambda: not rx.down and rx.proc is not first)
        assert _wait(lambda: record.read_text().count("SUB /value_grid") == 2)  # the new child subscribed again
        assert any(kind == "warning" and "restarted" in msg for kind, msg in log.lines)
    finally:
        rx.close()
    assert rx.proc.poll() is not None


def test_a_close_is_not_an_exit():
    log = _Log()
    proc = subprocess.Popen([sys.executable, "-c", "import sys\nfor _ in sys.stdin: pass"], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, bufsize=1)
    rx = GridReceiver(proc, log, spawn=lambda: pytest.fail("a closed receiver is not restarted"))
    rx.close()
    rx.thread.join(timeout=10)
    assert not rx.thread.is_alive()
    assert rx.exits == 0 and not rx.down and not log.lines
