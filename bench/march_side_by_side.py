"""One march, two source trees, side by side: the wall time of the same problem's march at two commits.

    git worktree add /tmp/base 912ba27
    .venv/bin/python bench/march_side_by_side.py /tmp/base . --rounds 3 --json out/side_by_side.json

Each round runs the march of ``--config`` (default config/quadcopter.yaml) once per tree, in a fresh
process with that tree first on ``sys.path``, the trees in turn: the march is compiled first (a whole
march on 11x9x15x9), then timed alone (``BoundaryMarch.run``, no certificate). Printed per run: the
wall time, the Hamiltonians, the iterations and the kernel cells; then each tree's median and the ratio
of the medians. Times are measured, never asserted.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

_CHILD = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
from march_ros.problem import RefineProblem
from march_ros.solvers import make_solver
p = RefineProblem.from_file(sys.argv[2])
p.with_overrides(grid_shape=[min(n, 11) for n in p.grid.shape]).solve()
v0 = p.initial_values()
s = make_solver("march", p.grid, p.dynamics, p.settings)
t = time.perf_counter()
r = s.run(v0.copy())
print(json.dumps({"wall": time.perf_counter() - t, "hamiltonians": r.hamiltonians, "iterations": len(r.iterations),
                  "kernel_cells": r.kernel_cells, "stop": r.stop_reason}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("trees", nargs=2, help="two source trees (checkouts, e.g. git worktrees)")
    ap.add_argument("--config", default=None, help="problem file (default: config/quadcopter.yaml of each tree)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", default=None, help="write the runs here")
    args = ap.parse_args()
    trees = [os.path.abspath(t) for t in args.trees]
    runs = {t: [] for t in trees}
    for k in range(args.rounds):
        for tree in trees:
            config = args.config or os.path.join(tree, "config", "quadcopter.yaml")
            out = subprocess.run([sys.executable, "-c", _CHILD, tree, config], capture_output=True, text=True,
                                 check=True, cwd=tree)
            run = json.loads(out.stdout.strip().splitlines()[-1])
            runs[tree].append(run)
            print(f"round {k + 1} {tree}: {run['wall']:.2f} s, {run['hamiltonians']:,d} Hamiltonians, "
                  f"{run['iterations']:,d} iterations, {run['kernel_cells']:,d} kernel cells, {run['stop']}")
    med = {t: sorted(r["wall"] for r in runs[t])[len(runs[t]) // 2] for t in trees}
    print(f"median {trees[0]}: {med[trees[0]]:.2f} s, {trees[1]}: {med[trees[1]]:.2f} s, "
          f"ratio {med[trees[1]] / med[trees[0]]:.2f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"argv": sys.argv, "load_average": os.getloadavg(), "runs": runs, "medians": med}, fh, indent=1)


if __name__ == "__main__":
    main()
