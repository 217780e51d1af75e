"""The global solver's cost on a grid too large to run it to the end, estimated from steps measured on it.

    .venv/bin/python bench/global_cost_estimate.py --config config/quadcopter.yaml \
        --grid 31,25,41,25 --reference-grid 15,13,21,13 --check            # the estimate against a full run
    .venv/bin/python bench/global_cost_estimate.py --config C --grid G --reference-grid R --results NAME

The estimate has two measured parts:

1. **Per step, on the target grid.** The global solver (``solver.name: global``, the problem's other
   settings) runs ``--timed-steps`` steps after one warm-up step; every step evaluates the Hamiltonian on
   the whole grid (times the RK stages). Its median wall time, its Hamiltonians and its time step ``dt``.
2. **How many steps, from coarser grids.** The global solver runs to its end on one or two coarser
   ``--reference-grid`` of the same problem (same bounds), each to a simulated time ``T_ref`` (the sum of
   its steps). Finer grids stop at a smaller simulated time, so:

   * *high*: ``T / dt`` with ``T`` the finest reference's (``dt``: the target's first step; with
     ``time_step: local`` the smallest cell step);
   * *low* (two references): ``T`` extrapolated linearly in ``dt`` from the two references to the
     target's ``dt`` (left out when that gives no positive time).

   On the quadcopter from ``l`` (``config/quadcopter.yaml``), 31x25x41x25 from 11x9x15x9 and 15x13x21x13,
   the two bracket the full run (``--check``, see docs/benchmarks.md).

``--check`` also runs the target to its end and prints the estimate against what it took (use it on
grids where that is affordable, to see how good the estimate is). The numbers depend on the problem's
initial values: pass the same config as the march it is compared with.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from march_ros.problem import RefineProblem  # noqa: E402
from march_ros.solvers import make_solver  # noqa: E402


def _global(problem: RefineProblem, max_iterations: int | None = None):
    """The global solver of ``problem`` (its settings; at most ``max_iterations`` steps when given)."""
    p = problem.with_overrides(solver="global", **({"max_iterations": max_iterations} if max_iterations else {}))
    return make_solver("global", p.grid, p.dynamics, p.settings), p.initial_values()


def measure_steps(problem: RefineProblem, timed_steps: int) -> dict:
    """Wall time, Hamiltonians and dt of ``timed_steps`` global steps after a warm-up step."""
    solver, v0 = _global(problem, timed_steps + 1)
    t0 = time.perf_counter()
    result = solver.run(v0)
    wall = time.perf_counter() - t0
    its = result.iterations
    if len(its) < 2:
        raise SystemExit(f"the global solver stopped after {len(its)} step(s) ({result.stop_reason}); "
                         "nothing to time: use a larger grid")
    walls = [s.wall_time for s in its[1:]]  # per step; the first is the warm-up
    return {"cells": int(problem.grid.size), "steps_timed": len(walls), "step_wall": float(np.median(walls)),
            "step_hamiltonians": int(np.median([s.hamiltonians for s in its[1:]])),
            "dt": float(its[0].dt), "run_wall": wall}


def run_to_end(problem: RefineProblem) -> dict:
    """The global solver to its end: steps, simulated time, Hamiltonians, wall time, kernel cells."""
    solver, v0 = _global(problem)
    t0 = time.perf_counter()
    result = solver.run(v0)
    return {"steps": len(result.iterations), "sim_time": float(sum(s.dt for s in result.iterations)),
            "dt": float(result.iterations[0].dt) if result.iterations else 0.0,
            "hamiltonians": int(result.hamiltonians), "wall": time.perf_counter() - t0,
            "kernel_cells": int(result.kernel_cells), "stop_reason": result.stop_reason}


def estimate(step: dict, references: list[dict]) -> dict:
    """Steps, Hamiltonians and wall time of the target's global run, ``high`` and (with two references)
    ``low`` (see the module docstring)."""
    refs = sorted(references, key=lambda r: r["dt"], reverse=True)  # coarse first
    times = {"high": refs[-1]["sim_time"]}
    if len(refs) >= 2:
        (t1, d1), (t2, d2) = [(r["sim_time"], r["dt"]) for r in refs[-2:]]
        times["low"] = t2 + (t2 - t1) / (d2 - d1) * (step["dt"] - d2) if d1 != d2 else t2
    if times.get("low", 1.0) <= 0:  # the coarse grids' times fall too fast to extrapolate: no low estimate
        del times["low"]
    out = {}
    for key, t in times.items():
        steps = t / step["dt"]
        out[key] = {"steps": steps, "hamiltonians": steps * step["step_hamiltonians"],
                    "wall": steps * step["step_wall"]}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", required=True, help="problem YAML (the march's)")
    ap.add_argument("--grid", required=True, help="target grid shape, e.g. 21,21,21,21,21,21")
    ap.add_argument("--reference-grid", required=True, action="append",
                    help="coarser grid the global solver runs to its end on (give it twice for the low estimate)")
    ap.add_argument("--reference-config", action="append",
                    help="problem YAML of each reference grid, in the order of --reference-grid (default: "
                         "--config); for initial values tied to the grid, e.g. nominal.type lifted")
    ap.add_argument("--timed-steps", type=int, default=3, help="steps timed on the target after one warm-up")
    ap.add_argument("--check", action="store_true", help="also run the target to its end (small grids only)")
    ap.add_argument("--results", metavar="NAME", help="write bench/results/NAME.json")
    args = ap.parse_args(argv)

    base = RefineProblem.from_file(args.config)
    shape = [int(v) for v in args.grid.split(",")]
    target = base.with_overrides(grid_shape=shape)
    print(f"load average {os.getloadavg()[0]:.2f}")
    ref_configs = args.reference_config or [args.config] * len(args.reference_grid)
    if len(ref_configs) != len(args.reference_grid):
        ap.error("give one --reference-config per --reference-grid (or none)")
    references = []
    for text, ref_config in zip(args.reference_grid, ref_configs):
        ref_shape = [int(v) for v in text.split(",")]
        reference = run_to_end(RefineProblem.from_file(ref_config).with_overrides(grid_shape=ref_shape))
        reference["shape"] = ref_shape
        references.append(reference)
        print(f"reference {ref_shape}: {reference['steps']} steps, dt {reference['dt']:.4g}, simulated time "
              f"{reference['sim_time']:.4g}, {reference['hamiltonians']:,d} H, {reference['wall']:.1f} s "
              f"({reference['stop_reason']})")
    step = measure_steps(target, args.timed_steps)
    print(f"target {shape} ({step['cells']:,d} cells): {step['step_hamiltonians']:,d} H per step, "
          f"{step['step_wall']:.3f} s per step (median of {step['steps_timed']}), dt {step['dt']:.4g}")
    est = estimate(step, references)
    rows = []
    for key, e in est.items():
        print(f"estimate ({key}): {e['steps']:.0f} steps, {e['hamiltonians']:.4g} H, {e['wall']:.4g} s")
        rows.append([f"estimate ({key})", f"{e['steps']:.0f}", f"{e['hamiltonians']:.4g}", f"{e['wall']:.4g} s"])
    full = None
    if args.check:
        full = run_to_end(target)
        ratios = ", ".join(f"{k} {e['steps'] / full['steps']:.2f}" for k, e in est.items())
        print(f"full run: {full['steps']} steps, {full['hamiltonians']:,d} H, {full['wall']:.1f} s, "
              f"kernel {full['kernel_cells']:,d} ({full['stop_reason']}); estimate/full steps: {ratios}")
        rows.append(["full run", str(full["steps"]), f"{full['hamiltonians']:.4g}", f"{full['wall']:.4g} s"])
    print(f"load average {os.getloadavg()[0]:.2f}")
    if args.results:
        from bench.results import write_results

        notes = (f"target {shape}: {step['step_hamiltonians']:,d} H and {step['step_wall']:.3f} s per step "
                 f"(median of {step['steps_timed']}), dt {step['dt']:.4g}; references: " +
                 "; ".join(f"{r['shape']}: {r['steps']} steps to simulated time {r['sim_time']:.4g}"
                           for r in references))
        path = write_results(args.results, {"global": {"columns": ["", "steps", "Hamiltonians", "wall"],
                                                       "rows": rows}}, notes=notes,
                             argv=[sys.argv[0]] + (argv if argv is not None else sys.argv[1:]))
        print(f"wrote {path}")
        print(json.dumps({"estimate": est, "full": full}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
