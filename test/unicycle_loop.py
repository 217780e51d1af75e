"""Starting the unicycle's refiner and the filter's parameters for the DDS tests (test/apps, test/nodes)."""
from __future__ import annotations

import json
from pathlib import Path

from ros_harness import REPO_ROOT

CONFIG = str(REPO_ROOT / "config" / "unicycle.yaml")


def start_refiner(launch_node, shape, out_dir: Path):
    """A refiner process for config/unicycle.yaml on ``shape``, writing its grids to ``out_dir``."""
    return launch_node("march_ros.nodes.refiner_node", ros_args=[
        "-p", f"config_file:={CONFIG}", "-p", f"grid_shape:=[{', '.join(str(int(n)) for n in shape)}]",
        "-p", f"output_dir:={out_dir}"])


def filter_parameters(margin: float, hold_time: float) -> dict:
    """The cbf_filter parameters of the unicycle behind Odometry and Twist."""
    from march_ros.problem import RefineProblem

    params = RefineProblem.from_file(CONFIG).dynamics.params
    return {"system": "unicycle", "system_params_json": json.dumps(params), "state_message": "odometry",
            "command_message": "twist", "margin": margin, "hold_time": hold_time}
