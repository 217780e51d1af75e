"""A grid carries the disturbance box it was refined for, and the filter holds it to its own system's.

The double integrator (``x' = v``, ``v' = u + d``, ``|d| <= d_max = 0.25`` by default) refined with a
smaller box (0.1) is not robust to the filter's system and is refused, naming the field; one refined
with a larger box (0.4) is accepted, and the filter's constraint is computed with that box. The box
survives the file and the ROS message.
"""
from __future__ import annotations

import numpy as np
import pytest

from march_ros.filter.safety_filter import FilterConfig, SafetyFilter
from march_ros.problem import RefineProblem
from march_ros.value_grid import ValueGrid


def _grid(d: float, tmp_path) -> ValueGrid:
    cfg = {"system": {"name": "double_integrator", "disturbance": {"lo": [-d], "hi": [d]}},
           "grid": {"lo": [-1.5, -2.5], "hi": [1.5, 2.5], "shape": [41, 41]}, "nominal": {"type": "failure_margin"},
           "solver": {"name": "march", "eps": 0.2}}
    problem = RefineProblem.from_dict(cfg)
    r = problem.solve()
    assert r.succeeded and r.certificate.passed, r.certificate.reasons()
    path = str(tmp_path / f"di_{d}.npz")
    problem.value_grid(r).save(path)
    return ValueGrid.load(path)


@pytest.fixture(scope="module")
def grids(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("dist")
    return {d: _grid(d, tmp) for d in (0.1, 0.4)}


def test_the_file_keeps_the_box(grids):
    assert grids[0.4].disturbance_hi.tolist() == [0.4] and grids[0.1].disturbance_lo.tolist() == [-0.1]
    assert grids[0.4].rebuild_system().disturbance_hi.tolist() == [0.4]


def test_a_grid_for_a_smaller_box_is_refused_and_a_larger_one_is_used(grids):
    cfg = FilterConfig(system="double_integrator")
    with pytest.raises(ValueError, match=r"ValueGrid.disturbance_lo/disturbance_hi: the grid was refined for the "
                                         r"disturbance box \[-0.1\]..\[0.1\], which does not contain the system's "
                                         r"own \[-0.25\]..\[0.25\]; refine with system.disturbance covering it"):
        SafetyFilter(cfg, grids[0.1])
    # with no system configured the first grid sets it, and it must hold against the system's own box too
    with pytest.raises(ValueError, match=r"does not contain the system's own \[-0.25\]..\[0.25\]"):
        SafetyFilter(FilterConfig(system=None, fallback_command=[0.0]), grids[0.1])
    sf = SafetyFilter(cfg, grids[0.4])
    dyn = sf._active.dyn  # the system the filter's constraint is computed with: the grid's box
    assert dyn.disturbance_hi.tolist() == [0.4]
    x, p = [np.array([0.0]), np.array([0.0])], [np.array([0.0]), np.array([1.0])]
    assert dyn.hamiltonian(x, p)[0] == pytest.approx(1.0 - 0.4)  # max_u min_d p_v (u + d), u_max = 1


def test_the_message_keeps_the_box(grids):
    pytest.importorskip("rclpy")
    from march_ros.nodes.conversions import msg_to_value_grid, value_grid_to_msg

    m = value_grid_to_msg(grids[0.4])
    assert list(m.disturbance_lo) == [-0.4] and list(m.disturbance_hi) == [0.4]
    back = msg_to_value_grid(m)
    assert back.rebuild_system().disturbance_hi.tolist() == [0.4]
    m.disturbance_hi = []
    with pytest.raises(ValueError, match=r"ValueGrid.disturbance_lo/disturbance_hi: have 1/0 entries"):
        msg_to_value_grid(m)
    m.disturbance_lo, m.disturbance_hi = [0.5], [0.4]
    with pytest.raises(ValueError, match=r"ValueGrid.disturbance_lo/disturbance_hi: need finite bounds"):
        msg_to_value_grid(m)


def test_the_receivers_hand_over_keeps_the_box(grids, tmp_path):
    """The filter node certifies a grid in a child process (march_ros.nodes.grid_receiver) and hands the grid
    and the verdict over through files: the box and the verdict's box survive, and a verdict for another box
    is refused."""
    from march_ros.nodes.grid_receiver import read_handover, recertify, write_handover

    vg = grids[0.4]
    verdict = recertify(vg)
    assert verdict["passed"] and verdict["disturbance"] == [[-0.4], [0.4]]
    back = read_handover(write_handover(vg, str(tmp_path / "h")))
    assert back.disturbance_hi.tolist() == [0.4]
    sf = SafetyFilter(FilterConfig(system="double_integrator"))
    sf.set_grid(back, verified=verdict)
    assert sf._active.dyn.disturbance_hi.tolist() == [0.4]
    small = read_handover(write_handover(grids[0.1], str(tmp_path / "s")))
    with pytest.raises(ValueError, match=r"does not contain the system's own"):
        sf.set_grid(small, verified=recertify(small))
    with pytest.raises(ValueError, match=r"the certificate verdict handed over is for the box \[\[-0.1\], \[0.1\]\]"):
        sf.set_grid(back, verified=dict(verdict, disturbance=[[-0.1], [0.1]]))
    assert sf._active.dyn.disturbance_hi.tolist() == [0.4]  # the last good grid stays


def test_the_first_grids_periodic_axes_are_checked_without_a_system(tmp_path):
    """``system: None`` (the first grid sets the system): a grid of rotating_drift whose periodic axis spans
    2.0 instead of one period is refused, as it is with the system configured."""
    from march_ros.grid import Grid
    from march_ros.systems import make_system

    dyn = make_system("rotating_drift")
    g = Grid([-1.0, -1.5], [1.0, 1.5], [16, 11], [True, False])
    vg = ValueGrid(grid=g, values=np.ones(g.shape), system="rotating_drift", system_params=dict(dyn.params),
                   axis_names=list(dyn.axis_names), axis_units=list(dyn.axis_units),
                   control_lo=dyn.control_lo, control_hi=dyn.control_hi, meta={"certified": True})
    with pytest.raises(ValueError, match=r"ValueGrid.hi - ValueGrid.lo along the periodic axis"):
        SafetyFilter(FilterConfig(system=None, require_certified=False, fallback_command=[0.0]), vg)


def test_a_configured_plant_box_replaces_the_declared_one(grids):
    """``disturbance_lo/hi`` configure the plant's box: a grid refined for |d| <= 0.1 is used by a filter
    told the plant's disturbance is at most 0.1 (and enforced with that box), refused by one told 0.2."""
    sf = SafetyFilter(FilterConfig(system="double_integrator", disturbance_lo=(-0.1,), disturbance_hi=(0.1,)),
                      grids[0.1])
    assert sf._active.dyn.disturbance_hi.tolist() == [0.1]
    sf.set_grid(grids[0.4])  # a larger box holds too
    with pytest.raises(ValueError, match=r"does not contain the filter's system's \[-0.2\]..\[0.2\]"):
        SafetyFilter(FilterConfig(system="double_integrator", disturbance_lo=(-0.2,), disturbance_hi=(0.2,)),
                     grids[0.1])


@pytest.mark.parametrize("over, message", [
    ({"disturbance_lo": (-0.1,)}, r"disturbance_lo/disturbance_hi: give both or neither"),
    ({"disturbance_lo": (0.2,), "disturbance_hi": (0.1,)}, r"disturbance_lo/disturbance_hi: .*lo <= hi"),
    ({"disturbance_lo": (-0.1, -0.1), "disturbance_hi": (0.1, 0.1)},
     r"disturbance_lo/disturbance_hi: .*has 1 disturbance input"),
    ({"system": "cruise", "disturbance_lo": (-0.1,), "disturbance_hi": (0.1,)},
     r"disturbance_lo/disturbance_hi: .*no disturbance input"),
    ({"system": None, "fallback_command": (0.0,), "disturbance_lo": (-0.1,), "disturbance_hi": (0.1,)},
     r"disturbance_lo/disturbance_hi: need the system parameter"),
])
def test_a_bad_plant_box_is_refused_naming_the_field(over, message):
    cfg = dict({"system": "double_integrator"}, **over)
    with pytest.raises(ValueError, match=message):
        FilterConfig(**cfg).validate()


def test_the_node_parameters_reach_the_filter():
    pytest.importorskip("rclpy")
    from march_ros.nodes.filter_node import SCHEMA, parse_parameters

    values = {p.name: p.default for p in SCHEMA.parameters}
    values.update(system="double_integrator", disturbance_lo=[-0.1], disturbance_hi=[0.1])
    cfg, _ = parse_parameters(values)
    assert cfg.disturbance_lo == (-0.1,) and cfg.disturbance_hi == (0.1,)
    assert cfg.plant_system().disturbance_lo.tolist() == [-0.1]
