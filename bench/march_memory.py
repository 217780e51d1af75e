"""Memory of the march per grid cell: the peak of what the solver allocates, measured with tracemalloc.

    .venv/bin/python bench/march_memory.py                      # quadcopter from l, three grids, both sources
    .venv/bin/python bench/march_memory.py --results            # write bench/results/march_memory.json

Each run is a process of its own: it builds the problem and V_0 (the caller's input, not counted), then runs
the march (``BoundaryMarch.run``, no certificate) under tracemalloc, which sees every numpy array (numba's
own scratch inside the kernels is a few blocks of 2,048 cells and is not counted). Reported: the peak of the
traced memory over the grid's cells (bytes per cell), and the peak RSS of the process (``ru_maxrss``; it
includes the interpreter, numba and the compiled kernels, about 300 MB). ``--dynamics table`` keeps the
grid-sized dynamics table (the setting ``solver.dynamics``); ``compiled`` computes f, g in the kernel.
Config: config/quadcopter.yaml (V_0 = l: the band is the whole grid, so every cell is active in the first
iterations), ``max_iterations`` limited by ``--iterations`` (the peak is reached in the first iteration,
when Q_0 is evaluated; the sweep runs only at a stop).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def one(config: str, shape: list[int], source: str, iterations: int) -> dict:
    from march_ros.config_files import find_config
    from march_ros.problem import RefineProblem
    from march_ros.solvers import make_solver

    problem = RefineProblem.from_file(str(find_config(config))).with_overrides(
        grid_shape=shape, max_iterations=iterations, dynamics=source)
    small = problem.with_overrides(grid_shape=[5] * len(shape), max_iterations=2)
    small.solve()  # compile / load the kernels outside the measurement
    v0 = problem.initial_values()
    solver = make_solver(problem.solver_name, problem.grid, problem.dynamics, problem.settings)
    tracemalloc.start()
    t = time.perf_counter()
    result = solver.run(v0)
    wall = time.perf_counter() - t
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    n = problem.grid.size
    return {"config": config, "shape": "x".join(map(str, shape)), "cells": n, "dynamics": source,
            "iterations": len(result.iterations), "hamiltonians": result.hamiltonians,
            "peak_traced_bytes_per_cell": round(peak / n, 1), "peak_rss_mb": round(
                resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1), "wall": round(wall, 2)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="quadcopter.yaml")
    ap.add_argument("--shapes", default="21x17x31x17,31x25x41x25,41x33x55x33")
    ap.add_argument("--dynamics", default="table,compiled")
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--one", help=argparse.SUPPRESS)
    ap.add_argument("--results", action="store_true", help="write bench/results/march_memory.json")
    args = ap.parse_args()
    if args.one:
        shape, source = args.one.split(":")
        print(json.dumps(one(args.config, [int(s) for s in shape.split("x")], source, args.iterations)))
        return 0
    rows = []
    for shape in args.shapes.split(","):
        for source in args.dynamics.split(","):
            out = subprocess.run([sys.executable, __file__, "--config", args.config, "--iterations",
                                  str(args.iterations), "--one", f"{shape}:{source}"], check=True,
                                 capture_output=True, text=True).stdout
            row = json.loads(out.strip().splitlines()[-1])
            print(row, f"load {os.getloadavg()[0]:.2f}", flush=True)
            rows.append(row)
    if args.results:
        from bench.results import write_results

        cols = ["grid", "cells", "dynamics", "iterations", "Hamiltonians", "peak traced bytes per cell",
                "peak RSS, MB"]
        table = {"columns": cols, "rows": [[r["shape"], r["cells"], r["dynamics"], r["iterations"],
                                            r["hamiltonians"], r["peak_traced_bytes_per_cell"], r["peak_rss_mb"]]
                                           for r in rows]}
        path = write_results("march_memory", {"per_cell": table},
                             notes=f"{args.config}, V_0 = l, max_iterations {args.iterations}, tracemalloc "
                                   "peak of BoundaryMarch.run over the grid's cells")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
