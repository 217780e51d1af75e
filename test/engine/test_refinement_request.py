"""Problems from refiner settings and requests, and obstacle changes, without ROS.

The refiner node's DDS tests (test/nodes/test_refiner_node.py, test_refiner_obstacles.py) check the same
refusals end to end; these check each rule on its own.
"""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from march_ros.obstacles import parse_obstacles
from march_ros.problem import RefineProblem
from march_ros.refinement_job import obstacle_warm_start
from march_ros.refinement_request import (MAX_GRID_CELLS, RequestError, changed_obstacles, parse_obstacle_change,
                                          problem_for_request, problem_from_settings)


def _settings(**kw):
    s = {"config_file": "config/cruise.yaml", "system": "", "nominal_type": "", "solver": "", "scheme": "",
         "grid_shape": [], "eps": 0.0, "tol": -1.0}
    s.update(kw)
    return s


def test_settings_without_overrides_give_the_file_problem():
    assert problem_from_settings(_settings()).problem_hash() == \
        RefineProblem.from_file("config/cruise.yaml").problem_hash()


def test_settings_overrides_apply():
    p = problem_from_settings(_settings(grid_shape=[21, 23], solver="global", scheme="eno2", eps=2.0, tol=1e-4))
    assert p.grid.shape == (21, 23) and p.solver_name == "global" and p.settings.scheme == "eno2"
    assert p.settings.eps == 2.0 and p.settings.tol == 1e-4


@pytest.mark.parametrize("kw, field", [
    ({"config_file": "config/no_such.yaml"}, "parameter config_file"),
    ({"grid_shape": [21, 21, 21]}, "parameter grid_shape: must have 2 entries"),
    ({"system": "quadcopter"}, "parameter config_file/system"),
    ({"nominal_type": "mlp"}, "parameter config_file/nominal_type"),
])
def test_bad_settings_name_the_parameter(kw, field):
    with pytest.raises(RequestError, match=field):
        problem_from_settings(_settings(**kw))


def test_request_overrides_and_empty_fields_keep_the_base():
    base = RefineProblem.from_file("config/cruise.yaml")
    assert problem_for_request(base).problem_hash() == base.problem_hash()
    p = problem_for_request(base, solver="local", scheme="weno3", eps=3.0, grid_shape=(31, 33))
    assert p.solver_name == "local" and p.settings.scheme == "weno3" and p.settings.eps == 3.0
    assert p.grid.shape == (31, 33)


@pytest.mark.parametrize("kw, field", [
    ({"solver": "hj"}, "request.solver: unknown solver 'hj'"),
    ({"scheme": "weno7"}, "request.scheme"),
    ({"eps": -1.0}, "request.eps"),
    ({"eps": float("nan")}, "request.eps"),
    ({"grid_shape": (31,)}, "request.grid_shape: must have 2 entries"),
    ({"grid_shape": (31, 1)}, r"request.grid_shape\[1\]: must be >= 2"),
    ({"grid_shape": (MAX_GRID_CELLS, 2)}, "more than"),
])
def test_bad_requests_name_the_field(kw, field):
    with pytest.raises(RequestError, match=field):
        problem_for_request(RefineProblem.from_file("config/cruise.yaml"), **kw)


@pytest.mark.parametrize("text", ["not json", "[1, 2]", '{"add": [], "remove": []}', '{"move": []}'])
def test_malformed_obstacle_changes_are_refused(text):
    with pytest.raises(RequestError, match="give"):
        parse_obstacle_change(text)


def test_obstacle_changes_add_remove_replace():
    current = parse_obstacles([{"name": "a", "circle": {"center": [0, 0], "radius": 1}}])
    box = {"name": "b", "box": {"lo": [1, 1], "hi": [2, 2]}}
    added = changed_obstacles(current, parse_obstacle_change(f'{{"add": [{_json(box)}]}}'))
    assert [o.name for o in added] == ["a", "b"]
    assert [o.name for o in changed_obstacles(added, {"remove": ["a"]})] == ["b"]
    assert [o.name for o in changed_obstacles(added, {"replace": [box]})] == ["b"]
    with pytest.raises(RequestError, match=r"no obstacle named \['c'\]"):
        changed_obstacles(added, {"remove": ["c"]})
    with pytest.raises(RequestError, match="give a list of obstacle names"):
        changed_obstacles(added, {"remove": "a"})
    with pytest.raises(RequestError):  # a duplicate name
        changed_obstacles(added, {"add": [box]})


def _json(obj) -> str:
    return json.dumps(obj)


def test_warm_start_only_from_the_base_problem_grid():
    base = RefineProblem.from_file("config/unicycle.yaml").with_overrides(grid_shape=(11, 11, 8))
    new = base.with_obstacles(base.obstacles() + parse_obstacles(
        [{"name": "extra", "circle": {"center": [0.0, 0.0], "radius": 0.3}}], field="obstacles"))
    values = base.initial_values() + 0.25
    # obstacle_warm_start reads a served grid's values and metadata only
    served = SimpleNamespace(values=values, meta={"problem_hash": base.problem_hash(),
                                                  "settings": {"band_floor": 0.5}})
    warm = obstacle_warm_start(served, base, new)
    assert warm["warm_floor"] == 0.5 and warm["warm_from"] is served.values
    assert np.array_equal(warm["initial_values"], np.minimum(values, new.initial_values()))
    other = SimpleNamespace(values=values, meta={"problem_hash": "0" * 16})
    assert obstacle_warm_start(other, base, new) is None
    assert obstacle_warm_start(None, base, new) is None
