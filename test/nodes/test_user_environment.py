"""The product nodes honour the user's ROS environment: two nodes started separately, each from a
shell that sourced scripts/env.sh, find each other (the nodes change neither the domain nor the
discovery range; the script keeps discovery on loopback and gives every shell of a user one domain)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import pytest

from ros_harness import REPO_ROOT

pytest.importorskip("rclpy")


def _shell(cmd: str, env: dict) -> subprocess.Popen:
    return subprocess.Popen(["bash", "-c", f"source scripts/env.sh >/dev/null && exec {cmd}"], cwd=str(REPO_ROOT),
                            env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def test_nodes_started_in_two_shells_find_each_other(ros_env, tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "FASTDDS_"))}
    env["ROS_DOMAIN_ID"] = str(ros_env.domain_id)  # the user's choice, kept by env.sh and the nodes
    env["ROS_LOG_DIR"] = str(tmp_path / "log")
    py = sys.executable
    topic = f"/user_env_{os.getpid()}"
    nominal = _shell(f"{py} -m march_ros.nodes.nominal_controller --ros-args -p state_topic:={topic}/state "
                     f"-p command_topic:={topic}/cmd", env)
    plant = _shell(f"{py} -m march_ros.nodes.cruise_plant --ros-args -p duration:=4.0 "
                   f"-p state_topic:={topic}/state -p command_topic:={topic}/cmd", env)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(plant.stdout), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 90
        seen_env: dict = {}
        while not any(x.startswith("PLANT_SUMMARY ") for x in list(lines)) and time.monotonic() < deadline:
            if not seen_env and lines and plant.poll() is None:  # the plant, once bash has exec'd it
                with open(f"/proc/{plant.pid}/environ") as fh:
                    seen_env = dict(e.split("=", 1) for e in fh.read().split("\0") if "=" in e)
            time.sleep(0.1)
    finally:
        for p in (plant, nominal):
            p.terminate()
        for p in (plant, nominal):
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    summaries = [x for x in list(lines) if x.startswith("PLANT_SUMMARY ")]
    assert summaries, "".join(lines)[-3000:]
    summary = json.loads(summaries[-1].split(" ", 1)[1])
    assert summary["commands"] > 100, summary  # the nominal controller in the other shell commanded it
    assert seen_env.get("ROS_AUTOMATIC_DISCOVERY_RANGE") == "LOCALHOST"  # from env.sh, on loopback
    assert seen_env.get("ROS_DOMAIN_ID") == str(ros_env.domain_id)
