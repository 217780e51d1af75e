"""The closed loop as real processes over loopback DDS (march_ros.launcher).

grid publisher (the refiner node) + cbf_filter + nominal_controller
+ cruise_plant. From starts inside the exact kernel the filtered loop never
leaves 40 <= r <= 60 while the nominal law pushes against the band; the same
loop with the nominal command wired straight to the plant violates it.
"""
from __future__ import annotations

import pytest

from ros_harness import assert_loopback, proc_environ

pytest.importorskip("rclpy")
pytest.importorskip("march_ros.msg")

from march_ros.launcher import ClosedLoop, LoopConfig  # noqa: E402
from march_ros.systems import Cruise, cruise_exact_kernel  # noqa: E402

DURATION = 6.0


@pytest.mark.parametrize("x0,phase", [((0.0, 50.0), 0.0), ((-4.0, 55.0), 4.0)])
def test_filtered_loop_stays_in_the_band(x0, phase, ros_env, tmp_path, rclpy_node):
    from march_ros.msg import FilterStatus

    node, executor = rclpy_node
    status = []
    node.create_subscription(FilterStatus, "/filter_status", status.append, 100)
    assert cruise_exact_kernel(Cruise(), x0[0], x0[1])
    cfg = LoopConfig(duration=DURATION, initial_state=x0, use_filter=True, nominal_phase=phase,
                     grid_cache_dir=str(tmp_path / "grids"))
    loop = ClosedLoop(cfg, log_dir=str(tmp_path / "loop"), domain_id=ros_env.domain_id)
    try:
        loop.start(timeout=90)
        envs = {c.name: proc_environ(c.pid) for c in loop.children}
        plant = loop.child("cruise_plant")
        while not plant.wait_for_or_none(r"^PLANT_SUMMARY ", 0.0):
            executor.spin_once(timeout_sec=0.02)
            assert plant.alive(), plant.log_text()[-2000:]
        summary = loop.wait_done(timeout=90)
        flt_log = loop.child("cbf_filter").log_text()
    finally:
        codes = loop.stop()
    print(f"\n{x0}: {summary} grid from {loop.grid_module}")
    assert summary["steps"] == int(round(DURATION * cfg.rate))
    assert summary["violations"] == 0, summary
    assert 40.0 <= summary["min_r"] and summary["max_r"] <= 60.0
    # the filter did real work: it changed the nominal command on many steps, and only
    # boundary round-off (qp_infeasible -> bang-bang) may appear among its faults
    # at startup the nominal may see the plant's first states before the filter does
    # ("stale_state: no state received yet" -> fallback); judge from the first normal command on
    first = next(i for i, s in enumerate(status) if s.reason in ("ok", "inactive"))
    assert all(s.fallback for s in status[:first])
    moving = status[first:]
    assert len(moving) >= summary["steps"] * 0.5  # (the plant counted every command it got)
    n_int = sum(s.intervened for s in moving)
    assert n_int > 50, [s.reason for s in moving[:20]]
    # (a nominal later than nominal_timeout is answered with the filtered fallback: stale_nominal)
    assert {s.reason for s in moving} <= {"ok", "inactive", "qp_infeasible", "stale_nominal"}, \
        {s.reason for s in moving}
    assert all(s.constraint_slack >= -1e-6 for s in moving if s.reason == "ok")
    print(f"interventions {n_int} of {len(moving)} filtered commands")
    assert summary["commands"] >= summary["steps"] * 0.9 and summary["bad_commands"] == 0
    assert "accepted ValueGrid" in flt_log and "Traceback" not in flt_log
    assert all(code == 0 for code in codes.values()), codes
    for name, env in envs.items():
        assert_loopback(env, ros_env.domain_id, who=name)


#: on the kernel's edge: full braking keeps r >= 41.39, the upper bound is 0.22 m away, and the nominal
#: accelerates; the continuous-time constraint alone lets 4 periods of full acceleration through (the
#: gradient sees only r_max) and the braking constraint that takes over is lost (docs/filter.md, sampled data)
EDGE_START = (10.404677, 59.784181)


def test_edge_start_never_leaves_the_exact_kernel(ros_env, tmp_path):
    """Over DDS from the edge start: 0 violation steps and every plant state inside the exact kernel."""
    import numpy as np

    assert cruise_exact_kernel(Cruise(), *EDGE_START)
    traj_file = tmp_path / "trajectory.csv"
    cfg = LoopConfig(duration=DURATION, initial_state=EDGE_START, use_filter=True,
                     grid_cache_dir=str(tmp_path / "grids"), trajectory_file=str(traj_file))
    loop = ClosedLoop(cfg, log_dir=str(tmp_path / "loop"), domain_id=ros_env.domain_id)
    try:
        loop.start(timeout=90)
        summary = loop.wait_done(timeout=90)
        flt_log = loop.child("cbf_filter").log_text()
    finally:
        loop.stop()
    print(f"\nedge start {EDGE_START}: {summary}")
    # the launcher's default: the plant's command_timeout 0.2 s + 3 periods (a stall lets the plant keep
    # one command that long; test/filter/test_loop_stall.py)
    assert "hold_time=0.23" in flt_log, flt_log[-2000:]
    assert summary["steps"] == int(round(DURATION * cfg.rate)) and summary["violations"] == 0, summary
    t, v, r, _ = np.loadtxt(traj_file, delimiter=",", skiprows=1, unpack=True)
    assert len(t) == summary["steps"] + 1
    inside = cruise_exact_kernel(Cruise(), v, r)
    assert inside.all(), f"left the exact kernel at t={t[~inside][:5].tolist()} (v, r) = " \
                         f"{np.c_[v, r][~inside][:3].tolist()}"


def test_unfiltered_loop_violates(ros_env, tmp_path):
    cfg = LoopConfig(duration=DURATION, initial_state=(0.0, 50.0), use_filter=False,
                     grid_cache_dir=str(tmp_path / "grids"))
    loop = ClosedLoop(cfg, log_dir=str(tmp_path / "loop"), domain_id=ros_env.domain_id)
    try:
        loop.start(timeout=90)
        summary = loop.wait_done(timeout=90)
    finally:
        loop.stop()
    print(f"\nunfiltered: {summary}")
    assert summary["steps"] == int(round(DURATION * cfg.rate))
    assert summary["violations"] > 0 and summary["first_violation_t"] < 4.0
    assert summary["min_r"] < 40.0


def test_a_failing_node_is_reported_in_its_own_words(ros_env, tmp_path):
    """A grid shape with 3 entries for the 2-D cruise problem: the refiner's configure fails (it stays
    alive, a lifecycle node); the launcher gives up at once instead of waiting for a grid, and its error
    carries the refiner's own message; no node is left running."""
    import time

    cfg = LoopConfig(duration=DURATION, grid_shape=(31, 31, 31), grid_source="refiner",
                     grid_cache_dir=str(tmp_path / "grids"))
    loop = ClosedLoop(cfg, log_dir=str(tmp_path / "loop"), domain_id=ros_env.domain_id)
    t0 = time.monotonic()
    with pytest.raises(RuntimeError) as err:
        loop.start(timeout=60)
    waited = time.monotonic() - t0
    text = str(err.value)
    print(f"\n{text}\n(after {waited:.1f} s)")
    assert "refiner: configure failed" in text and "--- what the nodes said ---" in text
    assert "parameter grid_shape: must have 2 entries" in text
    assert not any(c.alive() for c in loop.children)
