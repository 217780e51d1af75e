"""Obstacle -> certified grid swapped in the filter, over loopback DDS, config/unicycle.yaml on 101x101x64.

The refiner serves the grid in use and the filter accepts it (both certify it and keep their certifiers).
A box is then added on ``/refiner/obstacles``. The latency is the time from that message to the filter's
``accepted ValueGrid`` of the new problem, both read on this machine's clock (the test's ``time.time()``
at the publish, the filter's log stamp). It covers the refiner's warm-started march and certificate, the
result file, the publish, the DDS transport, the receiver's certificate, the hand-over and the swap. The
test asserts what happened (the new grid reached the filter, the receiver's certificate was incremental), not
how long it took; the latency is printed and goes to docs/benchmarks.md. With
``MARCH_LATENCY_JSON=path`` the numbers are also written there.
"""
from __future__ import annotations

import json
import os
import re
import time

import pytest
import yaml

from unicycle_loop import filter_parameters, start_refiner

pytest.importorskip("rclpy")

from std_msgs.msg import String  # noqa: E402

SHAPE = [101, 101, 64]
CRATE = {"name": "crate", "box": {"lo": [-1.0, -0.6], "hi": [-0.6, 0.2]}}
STAMP = r"\[INFO\] \[(\d+\.\d+)\] \[[^\]]*\]: "


def test_obstacle_to_the_filter_over_dds(launch_node, rclpy_node, tmp_path):

    node, executor = rclpy_node
    refiner = start_refiner(launch_node, SHAPE, tmp_path / "grids")
    pf = tmp_path / "params.yaml"
    pf.write_text(yaml.safe_dump({"cbf_filter": {"ros__parameters": filter_parameters(0.05, 0.06)}}))
    flt = launch_node("march_ros.nodes.filter_node", ros_args=["--params-file", str(pf)])
    first = flt.wait_for_log(r"accepted ValueGrid: .*problem_hash=(\w+)", timeout=300).group(1)
    pub = node.create_publisher(String, "/refiner/obstacles", 10)
    deadline = time.monotonic() + 30
    while pub.get_subscription_count() == 0:
        executor.spin_once(timeout_sec=0.05)
        assert time.monotonic() < deadline
    time.sleep(2.0)  # let the first hand-over settle (the receiver's full certificate, the filter's swap)
    t0 = time.time()
    pub.publish(String(data=json.dumps({"add": [CRATE]})))
    m = flt.wait_for_log(STAMP + r"accepted ValueGrid: .*problem_hash=(?!" + first + r")(\w+).*", timeout=120)
    latency = float(m.group(1)) - t0
    done = refiner.wait_for_log(STAMP + r"obstacles add \(warm-started from " + first
                                + r"\): refinement done: .*wall_time=([\d.]+) s", timeout=10)
    refined = float(done.group(1)) - t0
    cells = re.search(r"certificate recomputed: (\d+) of (\d+) cells", m.group(0))
    out = {"grid": SHAPE, "latency_s": round(latency, 3), "refiner_done_s": round(refined, 3),
           "solver_wall_s": float(done.group(2)),
           "receiver_evaluated": int(cells.group(1)) if cells else None,
           "receiver_checked": int(cells.group(2)) if cells else None}
    print(f"\nobstacle -> filter over DDS: {out}")
    if os.environ.get("MARCH_LATENCY_JSON"):
        with open(os.environ["MARCH_LATENCY_JSON"], "w") as fh:
            json.dump(out, fh, indent=1)
    assert cells and int(cells.group(1)) < int(cells.group(2))  # the receiver's certificate was incremental
    assert "Traceback" not in flt.log_text() + refiner.log_text()
