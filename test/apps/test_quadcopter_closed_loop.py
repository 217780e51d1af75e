"""The quadcopter closed loop as real processes over loopback DDS (march_ros.launcher, system quadcopter).

grid publisher (refiner node on config/quadcopter_neural.yaml, 21x17x31x17) +
cbf_filter (system quadcopter) + quadcopter_nominal (aggressive 0/10 m height
law) + quadcopter_plant (RK4 at 100 Hz). From the level hover state z = 5 m
(inside the refined kernel) the filtered loop never leaves 1 <= z <= 9; the
same loop with the nominal command wired straight to the plant falls through
the floor within the first target period. Also: bad plant / nominal
parameters exit 2 with a message naming the parameter.
"""
from __future__ import annotations

import pytest

from ros_harness import assert_loopback, proc_environ

pytest.importorskip("rclpy")
pytest.importorskip("march_ros.msg")

from march_ros.launcher import ClosedLoop, LoopConfig  # noqa: E402

DURATION = 5.0
X0 = (5.0, 0.0, 0.0, 0.0)


def _run(ros_env, tmp_path, use_filter):
    cfg = LoopConfig.for_system("quadcopter", duration=DURATION, initial_state=X0, use_filter=use_filter,
                                grid_cache_dir=str(tmp_path / "grids"))
    loop = ClosedLoop(cfg, log_dir=str(tmp_path / "loop"), domain_id=ros_env.domain_id)
    try:
        loop.start(timeout=90)
        envs = {c.name: proc_environ(c.pid) for c in loop.children}
        summary = loop.wait_done(timeout=90)
        flt_log = loop.child("cbf_filter").log_text() if use_filter else ""
        counts = loop.filter_status_counts()
    finally:
        codes = loop.stop()
    return cfg, summary, flt_log, counts, codes, envs


def test_filtered_quadcopter_loop_stays_in_the_band(ros_env, tmp_path):
    cfg, summary, flt_log, counts, codes, envs = _run(ros_env, tmp_path, True)
    print(f"\nfiltered quadcopter: {summary} filter log counts {counts}")
    assert summary["steps"] == int(round(DURATION * cfg.rate))
    assert summary["violations"] == 0, summary
    assert 1.0 <= summary["min_z"] and summary["max_z"] <= 9.0
    assert summary["min_z"] < 3.0            # the nominal really pushed towards the floor
    assert summary["commands"] >= summary["steps"] * 0.9 and summary["bad_commands"] == 0
    assert "accepted ValueGrid" in flt_log and "system=quadcopter" in flt_log and "Traceback" not in flt_log
    assert all(code == 0 for code in codes.values()), codes
    assert set(envs) == {"refiner", "cbf_filter", "quadcopter_nominal", "quadcopter_plant"}, set(envs)
    for name, env in envs.items():
        assert_loopback(env, ros_env.domain_id, who=name)


def test_unfiltered_quadcopter_loop_violates(ros_env, tmp_path):
    cfg, summary, _, _, codes, envs = _run(ros_env, tmp_path, False)
    print(f"\nunfiltered quadcopter: {summary}")
    assert summary["steps"] == int(round(DURATION * cfg.rate))
    assert summary["violations"] > 0 and summary["first_violation_t"] < 4.0
    assert summary["min_z"] < 1.0
    for name, env in envs.items():
        assert_loopback(env, ros_env.domain_id, who=name)


@pytest.mark.parametrize("module,param,value", [
    ("march_ros.nodes.quadcopter_plant", "initial_state", "[5.0, 0.0, 0.0]"),
    ("march_ros.nodes.quadcopter_plant", "timeout_command", "brake"),
    ("march_ros.nodes.quadcopter_plant", "rate", "0.0"),
    ("march_ros.nodes.quadcopter_nominal", "period", "0.0"),
])
def test_bad_parameter_names_it(launch_node, module, param, value):
    proc = launch_node(module, ros_args=["-p", f"{param}:={value}"])
    code = proc.popen.wait(timeout=60)
    log = proc.log_text()
    assert code == 2, log
    assert "bad parameter" in log and param in log, log
