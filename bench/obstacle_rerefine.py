"""An obstacle appears: time to a certified grid, warm-started march vs march from l vs global.

    .venv/bin/python bench/obstacle_rerefine.py                  # config/unicycle.yaml, 101x101x64
    .venv/bin/python bench/obstacle_rerefine.py --grid 41,41,32  # quicker
    .venv/bin/python bench/obstacle_rerefine.py --json out.json

The grid in use is the march's certified result for the config's obstacles. Then
a box appears in the robot's room and each solver makes the new certified grid,
side by side in one run: the march warm-started from the grid in use
(``V_0 = min(V_current, l_new)``, Q_0 = the changed cells and their stencils),
the march from the new ``l``, and the global solver warm-started from the same
``V_0``. Wall time includes the certificate over the whole superlevel set (what
the refiner does before it publishes). Prints Hamiltonians, wall times, kernels,
ratios and the kernel IoU between them. Numba kernels are compiled first.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from march_ros.cli import kernel_iou  # noqa: E402
from march_ros.obstacles import parse_obstacles  # noqa: E402
from march_ros.problem import RefineProblem  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
NEW = {"name": "crate", "box": {"lo": [-1.0, -0.6], "hi": [-0.6, 0.2]}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--grid", default="101,101,64")
    ap.add_argument("--skip-global", action="store_true")
    ap.add_argument("--json")
    args = ap.parse_args()
    shape = [int(s) for s in args.grid.split(",")]
    base = RefineProblem.from_file(os.path.join(ROOT, "config", "unicycle.yaml")).with_overrides(grid_shape=shape)
    base.with_overrides(grid_shape=[9, 9, 8], max_iterations=2).solve()  # compile
    base.with_overrides(grid_shape=[9, 9, 8], max_iterations=2, solver="global").solve()
    t = time.perf_counter()
    current = base.solve()
    print(f"grid in use: march from l, {current.hamiltonians:,d} H, {time.perf_counter() - t:.2f} s, "
          f"kernel {current.kernel_cells}, certified {current.certificate.passed}", flush=True)
    new = base.with_obstacles(base.obstacles() + parse_obstacles([NEW]))
    start = np.minimum(current.values, new.initial_values())
    runs = [("march_warm", new, dict(initial_values=start, warm_from=current.values,
                                     warm_floor=current.settings["band_floor"])),
            ("march_from_l", new, {})]
    if not args.skip_global:
        runs.append(("global_warm", new.with_overrides(solver="global"), dict(initial_values=start)))
    rows = {}
    for label, problem, kw in runs:
        t = time.perf_counter()
        r = problem.solve(**kw)
        total = time.perf_counter() - t
        rows[label] = {"H": r.hamiltonians, "solver_s": round(r.wall_time, 3), "total_s": round(total, 3),
                       "kernel": r.kernel_cells, "certified": r.certificate.passed, "stop": r.stop_reason,
                       "kernel_mask": r.kernel}
        print(f"  {label:13s} {r.stop_reason:10s} H={r.hamiltonians:14,d} solver {r.wall_time:8.2f} s, "
              f"to certified grid {total:8.2f} s, kernel {r.kernel_cells}, certified {r.certificate.passed}",
              flush=True)
    warm = rows["march_warm"]
    out = {"grid": shape, "machine": f"{platform.machine()} {os.cpu_count()} cores",
           "commit": subprocess.run(["git", "-C", ROOT, "rev-parse", "--short", "HEAD"], capture_output=True,
                                    text=True).stdout.strip()}
    for label, row in rows.items():
        out[label] = {k: v for k, v in row.items() if k != "kernel_mask"}
        if label != "march_warm":
            out[f"H_ratio_{label}/march_warm"] = round(row["H"] / max(warm["H"], 1), 2)
            out[f"t_ratio_{label}/march_warm"] = round(row["total_s"] / max(warm["total_s"], 1e-9), 2)
            out[f"iou_{label}_march_warm"] = round(kernel_iou(row["kernel_mask"], warm["kernel_mask"]), 5)
    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
