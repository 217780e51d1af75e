"""Does the march's cost follow its Hamiltonians or the grid? One cruise problem, ever larger grids.

    .venv/bin/python bench/grid_size_scaling.py            # factors 1 .. 256 (about a minute)
    .venv/bin/python bench/grid_size_scaling.py --json     # also one JSON line per grid
    .venv/bin/python bench/grid_size_scaling.py --repeats 5 --results   # bench/results/grid_size_scaling.json

The cruise problem of config/cruise.yaml on the same cells (v: 75 nodes on [-20, 20] m/s;
r: spacing 0.75 m from 20 m) with the r axis stretched to 20 + 60 f m: the band
(-3 < l < 10.5, i.e. 37 < r < 63 m) and everything the march computes stay the same while the
grid grows f times. Printed per grid, measured side by side in one run: the march's
Hamiltonians, iterations, kernel cells and wall time (solver only, and the whole refinement
with the initial values and the certificate), global's where it is run (to f = --global-max),
and the ratios to the smallest grid.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from march_ros.problem import RefineProblem, load_config  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")


def stretched(factor: int, solver: str = "march") -> RefineProblem:
    """config/cruise.yaml with r on [20, 20 + 60 factor] m at 0.75 m spacing (exact in binary)."""
    cfg = copy.deepcopy(load_config(os.path.join(ROOT, "config", "cruise.yaml")))
    cfg["grid"] = {"lo": [-20.0, 20.0], "hi": [20.0, 20.0 + 60.0 * factor], "shape": [75, 80 * factor + 1]}
    cfg["solver"]["name"] = solver
    return RefineProblem(cfg)


def measure(factor: int, solver: str, repeats: int) -> dict:
    """Best of ``repeats`` runs (the solver's own wall time and the whole ``solve``)."""
    best = None
    for _ in range(repeats):
        problem = stretched(factor, solver)
        t0 = time.perf_counter()
        r = problem.solve()
        total = time.perf_counter() - t0
        row = {"solver": solver, "factor": factor, "cells": problem.grid.size, "hamiltonians": r.hamiltonians,
               "iterations": len(r.iterations), "kernel": r.kernel_cells, "leaky": r.certificate.leaky_cells,
               "wall": r.wall_time, "total": total}
        if best is None or row["wall"] < best["wall"]:
            best = row
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--factors", default="1,2,4,16,64,256")
    ap.add_argument("--global-max", type=int, default=16, help="largest factor global is run at")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--results", action="store_true", help="write bench/results/grid_size_scaling.json")
    args = ap.parse_args()
    from bench.results import run_start

    start = run_start()
    factors = [int(f) for f in args.factors.split(",")]
    stretched(1).with_overrides(max_iterations=2).solve()  # compile the numba kernels first
    stretched(1, "global").with_overrides(max_iterations=2).solve()
    rows = []
    for f in factors:
        for solver in ("march", "global"):
            if solver == "global" and f > args.global_max:
                continue
            row = measure(f, solver, args.repeats if solver == "march" else 1)
            rows.append(row)
            if args.json:
                print(json.dumps(row), flush=True)
    base = {s: next(r for r in rows if r["solver"] == s and r["factor"] == factors[0]) for s in ("march", "global")}
    print("\n| grid | cells | solver | Hamiltonians | iterations | kernel | wall (solver) | wall (refine) "
          "| cells / smallest | wall / smallest | us per Hamiltonian |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        b = base[r["solver"]]
        print(f"| 75x{r['cells'] // 75} | {r['cells']:,} | {r['solver']} | {r['hamiltonians']:,} | {r['iterations']} "
              f"| {r['kernel']} | {r['wall']:.3f} s | {r['total']:.3f} s | {r['cells'] / b['cells']:.0f}x "
              f"| {r['wall'] / b['wall']:.2f}x | {1e6 * r['wall'] / r['hamiltonians']:.3f} |")
    if args.results:
        from bench.results import write_results

        out = []
        for f in factors:
            m = next(r for r in rows if r["solver"] == "march" and r["factor"] == f)
            gl = next((r for r in rows if r["solver"] == "global" and r["factor"] == f), None)
            out.append([f"75x{m['cells'] // 75}", m["cells"], m["hamiltonians"], m["iterations"], m["kernel"],
                        round(m["wall"], 4), f"{m['wall'] / base['march']['wall']:.2f}x",
                        gl["hamiltonians"] if gl else "(not run)", round(gl["wall"], 3) if gl else "",
                        f"{gl['wall'] / base['global']['wall']:.2f}x" if gl else ""])
        path = write_results("grid_size_scaling", {"grids": {"columns": [
            "grid", "cells", "march H", "march iterations", "march kernel", "march wall [s]",
            "march wall / smallest", "global H", "global wall [s]", "global wall / smallest"], "rows": out}},
            start=start, extra={"runs": rows},
            notes=f"march wall: the solver's, best of {args.repeats} runs; global: one run, to factor {args.global_max}")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
