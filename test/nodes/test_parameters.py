"""Parameter handling of every node, as real processes over loopback DDS.

Unknown parameters (a typo on the command line or in a params file, a
misspelled node key) and wrong types are refused with a message naming them;
an int where a float is expected is accepted; out-of-range values such as
``command_timeout: -1`` are refused. A failed configure of a lifecycle node is
visible on /diagnostics (ERROR, with what to fix); the filter's diagnostics
return to OK when faults clear, and every fault episode is logged.
"""
from __future__ import annotations

import os
import time

import pytest

from test_filter_node import FILTER, Peer, _filter_args

pytest.importorskip("rclpy")
pytest.importorskip("march_ros.msg")

PLANT = "march_ros.nodes.cruise_plant"
NOMINAL = "march_ros.nodes.nominal_controller"
REFINER = "march_ros.nodes.refiner_node"


def _exit_code(proc, timeout=60):
    proc.popen.wait(timeout=timeout)
    return proc.popen.returncode


@pytest.mark.parametrize("args,message", [
    (["-p", "comand_timeout:=0.5"], r"unknown parameter 'comand_timeout' \(did you mean 'command_timeout'\?\)"),
    (["-p", "command_timeout:=-1.0"], r"parameter command_timeout: must be > 0"),
    (["-p", "rate:=0"], r"parameter rate: must be > 0"),
    (["-p", "mass:=heavy"], r"parameter mass: must be a number, got 'heavy'"),
    (["-p", "initial_state:=[0.0, fifty]"], r"bad parameter: .*initial_state:=\[0\.0, fifty\]"),
])
def test_plant_refuses_bad_parameters(launch_node, args, message):
    import re

    proc = launch_node(PLANT, ros_args=args, name="plant_bad")
    assert _exit_code(proc) == 2
    log = proc.log_text()
    assert re.search(message, log), log[-2000:]
    assert "fix it with -p" in log and "Traceback" not in log


def test_int_for_float_accepted_by_plant_and_nominal(launch_node):
    plant = launch_node(PLANT, ros_args=["-p", "mass:=1650", "-p", "rate:=50", "-p", "initial_state:=[0, 50]",
                                         "-p", "command_timeout:=1"], name="plant_int")
    nominal = launch_node(NOMINAL, ros_args=["-p", "kp:=2", "-p", "phase:=0"], name="nominal_int")
    plant.wait_for_log(r"cruise_plant: x0=\[0\.0, 50\.0\] rate=50\.0 Hz", timeout=60)
    nominal.wait_for_log(r"nominal_controller ready: .*'kp': 2\.0", timeout=60)
    bad = launch_node(NOMINAL, ros_args=["-p", "kpp:=2.0", "-r", "__node:=nominal_typo"], name="nominal_typo")
    assert _exit_code(bad) == 2
    assert "unknown parameter 'kpp' (did you mean 'kp'?)" in bad.log_text()
    assert plant.alive() and nominal.alive()


def _lvl(st) -> int:
    """DiagnosticStatus.level as an int (rclpy gives the byte field as bytes)."""
    return st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)


def _wait_diag(peer, name, pred, timeout=20.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        peer.spin(0.1)
        for arr in list(peer.diags):
            for st in arr.status:
                if st.name == name and pred(st):
                    return st
    raise AssertionError(f"no /diagnostics of {name} matching; got "
                         f"{[(s.level, s.message) for a in peer.diags[-5:] for s in a.status]}")


def test_filter_unknown_parameter_and_params_file_section(launch_node, rclpy_node, tmp_path):
    node, executor = rclpy_node
    prefix = f"/tpf{os.getpid()}"
    peer = Peer(node, executor, prefix)
    typo = launch_node(FILTER, ros_args=_filter_args(prefix, "-p", "gama:=2.0", "-r", "__node:=cbf_filter_typo"),
                       name="cbf_filter_typo")
    typo.wait_for_log(r"configure failed: unknown parameter 'gama' \(did you mean 'gamma'\?\)", timeout=60)
    typo.wait_for_log(r"and trigger configure of /cbf_filter_typo again", timeout=5)
    st = _wait_diag(peer, "march_ros: cbf_filter", lambda s: _lvl(s) == 2)
    assert "unknown parameter 'gama'" in st.message and "configure again" in st.message
    assert typo.alive()
    # a params file whose node key is misspelled applies to no node: named, configure fails
    pf = tmp_path / "filter.yaml"
    pf.write_text("cbf_fliter:\n  ros__parameters:\n    gamma: 2.0\n")
    sect = launch_node(FILTER, ros_args=_filter_args(prefix + "s", "--params-file", str(pf)), name="cbf_filter_sect")
    sect.wait_for_log(r"configure failed: params file .*filter.yaml: no section for node '/cbf_filter'.*"
                      r"did you mean 'cbf_filter' instead of 'cbf_fliter'\?", timeout=60)
    # a typo inside the right section, and an int for a float (accepted)
    pf2 = tmp_path / "filter2.yaml"
    pf2.write_text("cbf_filter_pf2:\n  ros__parameters:\n    gamma: 2\n    stat_timeout: 0.5\n")
    pf2proc = launch_node(FILTER, ros_args=_filter_args(prefix + "t", "--params-file", str(pf2), "-r",
                                                        "__node:=cbf_filter_pf2"), name="cbf_filter_pf2")
    pf2proc.wait_for_log(r"unknown parameter 'stat_timeout' \(did you mean 'state_timeout'\?\)", timeout=60)
    ok = launch_node(FILTER, ros_args=_filter_args(prefix + "u", "-p", "gamma:=2", "-p", "nominal_timeout:=1",
                                                   "-r", "__node:=cbf_filter_int"), name="cbf_filter_int")
    ok.wait_for_log(r"configured: system=cruise gamma=2\.0", timeout=60)
    bad_range = launch_node(FILTER, ros_args=_filter_args(prefix + "v", "-p", "nominal_timeout:=-1.0", "-r",
                                                          "__node:=cbf_filter_range"), name="cbf_filter_range")
    bad_range.wait_for_log(r"configure failed: parameter nominal_timeout: must be > 0", timeout=60)
    for p in (typo, sect, pf2proc, ok, bad_range):
        assert p.alive() and "Traceback" not in p.log_text()


def test_refiner_unknown_parameter_fails_configure_visibly(launch_node, rclpy_node, tmp_path):
    node, executor = rclpy_node
    peer = Peer(node, executor, f"/tpr{os.getpid()}")
    proc = launch_node(REFINER, ros_args=["-p", "bogus_eps:=1.0", "-p", f"output_dir:={tmp_path}",
                                          "-p", "refine_on_startup:=false"], name="refiner_bad")
    proc.wait_for_log(r"configure failed: unknown parameter 'bogus_eps'", timeout=90)
    st = _wait_diag(peer, "march_ros: refiner", lambda s: _lvl(s) == 2)
    assert "unknown parameter 'bogus_eps'" in st.message and "configure again" in st.message
    assert proc.alive() and "Traceback" not in proc.log_text()


def test_filter_diagnostics_return_to_ok_and_every_episode_is_logged(launch_node, rclpy_node):
    from test_filter_node import _latched  # noqa: F401  (same QoS as the filter's grid subscription)
    from march_ros.nodes.conversions import value_grid_to_msg
    from march_ros.problem import RefineProblem

    problem = RefineProblem.from_file("config/cruise.yaml")
    grid = value_grid_to_msg(problem.value_grid(problem.solve()))
    node, executor = rclpy_node
    prefix = f"/tpd{os.getpid()}"
    proc = launch_node(FILTER, ros_args=_filter_args(prefix, "-r", "__node:=cbf_filter_diag"), name="cbf_filter_diag")
    proc.wait_for_log(r"activated: filtering", timeout=60)
    peer = Peer(node, executor, prefix)
    peer.pub_grid.publish(grid)
    proc.wait_for_log(r"accepted ValueGrid", timeout=30)
    name = "march_ros: cbf_filter"
    for episode in (1, 2):
        # a fault episode: stale states, then a NaN state and a state of the wrong length
        peer.exchange([5.0, 46.0], [0.0], lambda s: s.reason == "stale_state", age=2.0, proc=proc)
        peer.exchange([float("nan"), 50.0], [0.0], lambda s: s.reason == "bad_input", proc=proc)
        peer.exchange([5.0, 46.0, 1.0], [0.0], lambda s: s.reason == "bad_input", proc=proc)
        st = _wait_diag(peer, name, lambda s: _lvl(s) == 1)
        assert "open:" in st.message
        # faults clear: normal filtering, and /diagnostics returns to OK
        peer.exchange([0.0, 50.0], [0.0], lambda s: s.reason == "inactive", proc=proc)
        for _ in range(10):
            peer.send([0.0, 50.0], [0.0])
            peer.spin(0.05)
        peer.diags.clear()
        st = _wait_diag(peer, name, lambda s: _lvl(s) == 0)
        assert st.message.startswith("filtering")
        log = proc.log_text()
        # (a nominal that overtakes the first state is a "no state received yet" stale_state of its own kind)
        assert log.count("FAIL-CLOSED stale_state: state is") == episode
        assert log.count("FAIL-CLOSED bad_input: state x must have 2 finite entries, got [nan") == episode
        assert log.count("FAIL-CLOSED bad_input: state x must have 2 finite entries, got [5.0, 46.0, 1.0]") \
            == episode
        assert log.count("recovered: normal filtering resumed") >= episode
