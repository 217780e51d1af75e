"""The parameter schemas: conversion and checks, and the files written from them (params YAMLs, docs tables)."""
from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
import yaml

from march_ros.nodes.parameter_schema import Parameter, ParameterSchema

ROOT = Path(__file__).resolve().parents[2]


def test_numbers_are_converted_and_limits_name_the_parameter():
    p = Parameter("rate", 100.0, "rate", unit="Hz", exclusive_minimum=0.0)
    assert p.convert(50) == 50.0 and isinstance(p.convert(50), float)   # an int where a float is expected
    for bad, msg in [(0.0, r"parameter rate: must be > 0, got 0"), (True, r"must be a number, got True"),
                     ("fast", r"must be a number, got 'fast'"), (math.nan, r"must be finite, got nan")]:
        with pytest.raises(ValueError, match=msg):
            p.convert(bad)
    n = Parameter("segments", 3, "pieces", minimum=1, maximum=4)
    assert n.convert(2.0) == 2 and isinstance(n.convert(2.0), int)
    for bad, msg in [(2.5, "must be an integer"), (0, "must be >= 1"), (5, "must be <= 4")]:
        with pytest.raises(ValueError, match=rf"parameter segments: {msg}"):
            n.convert(bad)


def test_strings_bools_and_choices():
    mode = Parameter("mode", "safest", "mode", choices=("safest", "command"))
    assert mode.convert("command") == "command"
    with pytest.raises(ValueError, match=r"must be one of \['safest', 'command'\], got 'safets' "
                                         r"\(did you mean 'safest'\?\)"):
        mode.convert("safets")
    with pytest.raises(ValueError, match="must not be empty"):
        Parameter("topic", "x", "t", nonempty=True).convert("")
    with pytest.raises(ValueError, match="must be true or false, got 7"):
        Parameter("flag", True, "f").convert(7)
    with pytest.raises(ValueError, match="must be a string, got 3"):
        Parameter("name", "a", "n").convert(3)


def test_lists_unset_values_and_custom_checks():
    r = Parameter("R_diag", None, "weights", kind="float_list", exclusive_minimum=0.0)
    assert r.convert(None) is None and r.convert([]) is None      # unset
    assert r.convert(2) == [2.0]                                   # a number for a one-entry list
    assert r.convert([1, 2.5]) == [1.0, 2.5]
    with pytest.raises(ValueError, match=r"parameter R_diag\[1\]: must be > 0, got -1"):
        r.convert([1.0, -1.0])
    with pytest.raises(ValueError, match="must be a list"):
        r.convert("1, 2")
    shape = Parameter("grid_shape", None, "shape", kind="int_list", minimum=2)
    with pytest.raises(ValueError, match=r"grid_shape\[1\]: must be >= 2, got 0"):
        shape.convert([51, 0])

    def even(v):
        if len(v) % 2:
            raise ValueError("give pairs")

    w = Parameter("waypoints", [0.0, 0.0], "goals", check=even)
    with pytest.raises(ValueError, match=r"^parameter waypoints: give pairs$"):
        w.convert([1.0])
    x0 = Parameter("initial_state", [0.0, 50.0], "x0", length=2)
    assert x0.limits() == "2 entries"
    with pytest.raises(ValueError, match=r"^parameter initial_state: needs 2 entries, got 3: \[1.0, 2.0, 3.0\]$"):
        x0.convert([1, 2, 3])
    with pytest.raises(ValueError, match="must be set"):
        Parameter("x", 1.0, "x").convert(None)


def test_a_schema_validates_the_whole_set_and_checks_one_value():
    schema = ParameterSchema("n", [Parameter("a", 1.0, "a", minimum=0.0), Parameter("b", "x", "b")])
    assert schema.validate({"a": 2}) == {"a": 2.0, "b": "x"}           # missing -> default
    assert schema.check("a", -1.0) == "parameter a: must be >= 0, got -1"
    assert schema.check("a", 3.0) is None and schema.check("unknown", 1) is None
    with pytest.raises(ValueError, match="declared twice"):
        ParameterSchema("n", [Parameter("a", 1.0, "a"), Parameter("a", 2.0, "a")])


def test_a_params_file_round_trips_every_default():
    from march_ros.nodes.parameter_docs import node_schemas

    for _, schema in node_schemas():
        text = schema.params_file()
        values = yaml.safe_load(text)[schema.node_name]["ros__parameters"]
        commented = set(re.findall(r"^\s+# ([A-Za-z_]+):.*# unset by default$", text, flags=re.M))
        assert set(values) | commented == set(schema.names), schema.node_name
        for p in schema:
            if p.default is None:
                assert p.name in commented and p.name not in values
            else:
                assert values[p.name] == p.default, (schema.node_name, p.name)
                assert schema.validate({p.name: values[p.name]})[p.name] == p.convert(p.default)


def test_the_generated_files_are_up_to_date():
    """config/refiner.yaml, config/cbf_filter.yaml and the tables of docs/nodes.md are what the schemas give
    (regenerate with scripts/generate_parameter_docs.py)."""
    from march_ros.nodes.parameter_docs import rendered_files

    files = rendered_files(ROOT)
    assert {p.relative_to(ROOT).as_posix() for p in files} == {"config/refiner.yaml", "config/cbf_filter.yaml",
                                                              "docs/nodes.md"}
    stale = [str(p.relative_to(ROOT)) for p, text in files.items() if p.read_text() != text]
    assert not stale, f"out of date, run scripts/generate_parameter_docs.py: {stale}"
