"""Node ``grid_server``: loads or computes a refined value grid and publishes it latched.

A small stand-in for the full lifecycle refiner node (march_ros/nodes/refiner_node.py).
If ``grid_file`` names an existing .npz value-grid file it is loaded (and
verified by its checksum); otherwise the problem in ``config`` (default
config/cruise.yaml, resolved against the source tree or
share/march_ros/config) is refined with :class:`~march_ros.problem.RefineProblem`
and, when ``grid_file`` is set, saved there.
The grid is published once on ``topic`` (march_ros/ValueGrid; reliable,
transient_local, depth 1, so late subscribers get it) and the node then spins.
Logs ``published value grid: {...}`` (how, seconds, shape, kernel cells, problem hash).
A failure to load/compute is reported with the reason and the process exits 2.
"""
from __future__ import annotations

import os
import sys
import time

from rclpy.node import Node

from march_ros.config_files import resolve_config
from march_ros.msg import ValueGrid as ValueGridMsg
from march_ros.nodes.conversions import value_grid_to_msg
from march_ros.nodes.executors import run_node
from march_ros.nodes.parameter_schema import Parameter, ParameterSchema
from march_ros.nodes.params import declare_checked
from march_ros.nodes.qos import LATCHED_QOS

__all__ = ["GridServer", "main", "SCHEMA", "load_or_compute"]


#: the parameters of the ``grid_server`` node
SCHEMA = ParameterSchema("grid_server", [
    Parameter("config", "config/cruise.yaml", "Problem YAML (a shipped name such as config/cruise.yaml is found "
              "in the source tree or share/march_ros/config)", nonempty=True),
    Parameter("grid_file", "", "A .npz value-grid file to load if it exists, else to save the computed grid to; "
              "empty = compute, do not save"),
    Parameter("topic", "value_grid", "Latched march_ros/ValueGrid topic", nonempty=True),
    Parameter("grid_shape", [0], "Override of the problem's grid shape, one entry per axis; [0] (or any entry "
              "<= 0) = the config's grid"),
], applies="at start")


def load_or_compute(config: str, grid_file: str = "", grid_shape=None):
    """Return (ValueGrid, how) where how is 'loaded' or 'computed'."""
    from march_ros.problem import RefineProblem
    from march_ros.value_grid import ValueGrid

    if grid_file and os.path.isfile(grid_file):
        return ValueGrid.load(grid_file), "loaded"
    problem = RefineProblem.from_file(resolve_config(config))
    if grid_shape:
        problem = problem.with_overrides(grid_shape=list(grid_shape))
    result = problem.solve()
    vg = problem.value_grid(result)
    if grid_file:
        vg.save(grid_file)
    return vg, "computed"


class GridServer(Node):
    """The ``grid_server`` node: provides one grid (loaded or computed) and publishes it latched."""

    def __init__(self):
        super().__init__("grid_server")
        p = declare_checked(self, SCHEMA)
        shape = p["grid_shape"] if p["grid_shape"] and all(v > 0 for v in p["grid_shape"]) else None
        t0 = time.perf_counter()
        if not (p["grid_file"] and os.path.isfile(p["grid_file"])):
            self.get_logger().info(f"computing the value grid of {p['config']}"
                                   + (f" on {list(shape)}" if shape else "") + " (publishes it when done)")
        try:
            vg, how = load_or_compute(p["config"], p["grid_file"], shape)
        except (OSError, ValueError) as exc:
            raise RuntimeError(f"cannot provide a grid: {exc}") from None
        self.pub = self.create_publisher(ValueGridMsg, p["topic"], LATCHED_QOS)
        self.pub.publish(value_grid_to_msg(vg, stamp=self.get_clock().now().to_msg()))
        info = {"how": how, "seconds": round(time.perf_counter() - t0, 3), "shape": list(vg.grid.shape),
                "kernel_cells": vg.kernel_cells, "problem_hash": vg.meta.get("problem_hash", ""),
                "topic": p["topic"]}
        self.get_logger().info(f"published value grid: {info}")


def main(argv: list[str] | None = None) -> int:
    """Run the node (``ros2 run march_ros grid_server``); returns the exit code."""
    return run_node("grid_server", GridServer, argv)


if __name__ == "__main__":
    sys.exit(main())
