"""Grid acceptance of the cbf_filter node over loopback DDS.

A grid is used only if it is marked certified and describes the filter's
configured system (parameters, control bounds, axis names, periodicity, the
span of periodic axes); anything else is rejected with a log line naming the
field, counted (FilterStatus ``grid_rejected``, /diagnostics ``grid_rejections``)
and the last good grid stays in use. Decoding and validation run off the
command path: a 3000x3000 grid published into the running cruise loop never
delays a command beyond the plant's command timeout.
"""
from __future__ import annotations

import array
import copy
import json
import math
import os
import re
import time

import numpy as np
import pytest

from test_filter_node import FILTER, U_MAX, Peer, _filter_args, _latched

pytest.importorskip("rclpy")
pytest.importorskip("march_ros.msg")

from march_ros.launcher import ClosedLoop, LoopConfig  # noqa: E402


@pytest.fixture(scope="module")
def good_grid():
    from march_ros.problem import RefineProblem

    problem = RefineProblem.from_file("config/cruise.yaml")
    vg = problem.value_grid(problem.solve())
    assert vg.meta["certified"] is True
    return vg


def _msg(vg):
    from march_ros.nodes.conversions import value_grid_to_msg

    return value_grid_to_msg(vg)


def _hostile(good):
    """(name, message, the field the rejection must name) for each way a grid can lie."""
    out = []
    m = copy.deepcopy(good)
    m.certified, m.problem_hash = False, "uncertified"
    out.append(("uncertified", m, "ValueGrid.certified"))
    m = copy.deepcopy(good)
    m.control_lo, m.control_hi = [-20 * U_MAX], [20 * U_MAX]
    m.problem_hash = "bounds20x"
    out.append(("bounds 20x", m, "ValueGrid.control_lo"))
    m = copy.deepcopy(good)
    m.periodic = [False, True]
    m.problem_hash = "r_periodic"
    out.append(("r periodic", m, "ValueGrid.periodic"))
    m = copy.deepcopy(good)
    params = json.loads(m.system_params_json)
    params["mass"] = 3 * params["mass"]
    m.system_params_json = json.dumps(params)
    m.problem_hash = "heavy"
    out.append(("mass 3x", m, "ValueGrid.system_params_json: mass"))
    m = copy.deepcopy(good)
    m.axis_names = ["r", "v"]
    m.problem_hash = "swapped"
    out.append(("axes swapped", m, "ValueGrid.axis_names"))
    m = copy.deepcopy(good)  # flagged certified, values edited: closing fast near the floor marked safe
    v = np.frombuffer(memoryview(m.values), dtype=np.float64).reshape(tuple(m.shape)).copy()
    v[v.shape[0] * 3 // 4:, : v.shape[1] // 4] = 1.0
    m.values = array.array("d", v.tobytes())
    m.problem_hash = "edited"
    out.append(("values edited", m, "ValueGrid.values: the certificate recomputed"))
    m = copy.deepcopy(good)  # a tolerance that would pass anything: capped by the filter
    cs = json.loads(m.certificate_json)
    cs["tol"] = 1e9
    m.certificate_json = json.dumps(cs)
    v[v.shape[0] * 3 // 4:, : v.shape[1] // 4] = 1.0
    m.values = array.array("d", v.tobytes())
    m.problem_hash = "tol1e9"
    out.append(("tolerance 1e9", m, "ValueGrid.values: the certificate recomputed"))
    return out


def test_hostile_grids_rejected_last_good_grid_kept(launch_node, rclpy_node, good_grid):
    prefix = f"/tga{os.getpid()}"
    proc = launch_node(FILTER, ros_args=_filter_args(prefix, "-r", "__node:=cbf_filter_acc"), name="cbf_filter_acc")
    proc.wait_for_log(r"activated: filtering", timeout=60)
    node, executor = rclpy_node
    peer = Peer(node, executor, prefix)
    good = _msg(good_grid)
    peer.pub_grid.publish(good)
    proc.wait_for_log(r"accepted ValueGrid", timeout=30)
    x_edge = [5.0, 46.0]  # closing at 5 m/s, 6 m from the floor: the QP cuts a full-throttle nominal
    s0, c0, _ = peer.exchange(x_edge, [U_MAX], lambda s: s.reason == "ok", proc=proc)
    for k, (name, msg, field) in enumerate(_hostile(good), start=1):
        peer.pub_grid.publish(msg)
        deadline = time.monotonic() + 60  # the k-th rejection (two cases share their field's text)
        while len(re.findall(r"rejected ValueGrid message: ", proc.log_text())) < k:
            assert time.monotonic() < deadline, proc.log_text()[-3000:]
            time.sleep(0.05)
        assert re.findall(r"rejected ValueGrid message: (.*)", proc.log_text())[k - 1].startswith(field), name
        # still the good grid: same hash, same decision at the same state, counted as a fault
        s, c, _ = peer.exchange(x_edge, [U_MAX], lambda s: s.reason == "ok", proc=proc)
        assert s.problem_hash == good.problem_hash, name
        assert -U_MAX <= c.u[0] <= U_MAX and c.u[0] == pytest.approx(c0.u[0], abs=1e-3), name
        counts = dict(zip(s.fault_names, s.fault_counts))
        assert counts["grid_rejected"] == k, (name, counts)
    log = proc.log_text()
    assert log.count("keeping the last good grid") == 7 and "Traceback" not in log
    assert log.count("accepted ValueGrid") == 1
    # a periodic axis of the right system must span 2 pi: checked by the core (no ROS needed)
    from march_ros.filter import FilterConfig, SafetyFilter
    from march_ros.grid import Grid
    from march_ros.systems import Quadcopter
    from march_ros.value_grid import ValueGrid

    dyn = Quadcopter()
    g = Grid([0.0, -8.0, -math.pi, -10.0], [10.0, 8.0, 2.0, 10.0], [5, 5, 6, 5], [False, False, True, False])
    vg = ValueGrid(grid=g, values=np.ones(g.shape), system="quadcopter", system_params=dict(dyn.params),
                   axis_names=list(dyn.axis_names), axis_units=list(dyn.axis_units),
                   control_lo=dyn.control_lo, control_hi=dyn.control_hi, meta={"certified": True})
    with pytest.raises(ValueError, match=r"ValueGrid.hi - ValueGrid.lo along the periodic axis phi must be its "
                                         r"period 6.28318530718"):
        SafetyFilter(FilterConfig(system="quadcopter")).set_grid(vg)


def _fine_grid_msg(vg, n=3000):
    """The refined grid resampled (bilinear, separable) onto n x n nodes, same box, flagged certified."""
    from march_ros.nodes.conversions import value_grid_to_msg

    g = vg.grid
    ax0 = np.linspace(g.lo[0], g.hi[0], g.shape[0])
    ax1 = np.linspace(g.lo[1], g.hi[1], g.shape[1])
    f0 = np.linspace(g.lo[0], g.hi[0], n)
    f1 = np.linspace(g.lo[1], g.hi[1], n)
    tmp = np.stack([np.interp(f1, ax1, row) for row in vg.values])            # (75, n)
    fine = np.stack([np.interp(f0, ax0, col) for col in tmp.T], axis=1)      # (n, n)
    msg = value_grid_to_msg(vg)
    msg.shape = [n, n]
    msg.values = array.array("d", np.ascontiguousarray(fine).tobytes())
    msg.problem_hash = f"fine{n}"
    msg.kernel_cells = int(np.count_nonzero(fine >= 0))
    return msg


def test_large_grid_never_delays_a_command(ros_env, tmp_path, rclpy_node, good_grid):
    from march_ros.msg import Control, ValueGrid

    node, executor = rclpy_node
    big = _fine_grid_msg(good_grid)
    pub = node.create_publisher(ValueGrid, "/value_grid", _latched())
    from march_ros.msg import FilterStatus

    cmds, status = [], []
    node.create_subscription(Control, "/safe_command", lambda m: cmds.append(time.monotonic()), 200)
    node.create_subscription(FilterStatus, "/filter_status", status.append, 200)
    # 30 s: the receiver (a background process) recomputes the certificate of 9 M cells while the loop runs
    cfg = LoopConfig(duration=30.0, initial_state=(0.0, 50.0), command_timeout=0.2,
                     grid_cache_dir=str(tmp_path / "grids"))
    loop = ClosedLoop(cfg, log_dir=str(tmp_path / "loop"), domain_id=ros_env.domain_id)
    try:
        loop.start(timeout=90)
        # publish once the loop has filtered normally for 4 s: while a fresh loop's DDS endpoints match, one
        # process can go about 0.33 s without deliveries on a loaded machine (measured up to 2.4 s after the
        # plant's first command, docs/faults.md), whatever the grid; this test is about the grid
        end = time.monotonic() + 60
        while sum(s.reason in ("ok", "inactive") for s in status) < 400 and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        assert sum(s.reason in ("ok", "inactive") for s in status) >= 400
        t_pub_wall = time.time()
        pub.publish(big)  # (serialising it holds this process' GIL for a few tenths of a second)
        t_pub = time.monotonic()
        flt = loop.child("cbf_filter")
        plant = loop.child("cruise_plant")
        while not plant.wait_for_or_none(r"^PLANT_SUMMARY ", 0.0):
            executor.spin_once(timeout_sec=0.01)
            assert plant.alive() and flt.alive(), flt.log_text()[-3000:]
        summary = loop.wait_done(timeout=60)
        flt_log, plant_log = flt.log_text(), plant.log_text()
    finally:
        loop.stop()
    gaps = np.diff([t for t in cmds if t > t_pub])
    print(f"\nsummary {summary}\nlargest gap between safe_commands seen by the test after publishing: "
          f"{gaps.max():.3f} s")
    # decoded and certified again by the receiver (a background process), then validated by the filter: the
    # bilinear resampling is no certified CBF at 3000x3000, so it is never accepted (the verdict may come after
    # the run: recomputing the certificate of 9 M cells at low priority takes a while)
    assert "accepted ValueGrid: system=cruise shape=[3000, 3000]" not in flt_log, flt_log[-3000:]
    assert summary["violations"] == 0, summary
    # from the publish on, no command gap reached the plant's command timeout: the plant's watchdog never
    # acted after the publish (the loop's start-up may have its own episode before it). The gap the test process
    # sees is printed, not asserted: this process serialised 72 MB and shares 2 cores with the loop, its own
    # scheduling is in that figure
    late = [float(m) for m in re.findall(r"\[WARN\] \[(\d+\.\d+)\] \[cruise_plant\]: WATCHDOG: no command",
                                         plant_log)]
    print(f"published at wall time {t_pub_wall:.3f}; plant watchdog episodes at {[round(t - t_pub_wall, 3) for t in late]} "
          "s from the publish")
    assert not [t for t in late if t > t_pub_wall], plant_log[-2000:]
    assert "Traceback" not in flt_log
