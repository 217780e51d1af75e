"""Quadcopter Monte Carlo from the WHOLE refined kernel (issue acceptance: >= 1000 starts, 0 violations).

Refines config/quadcopter_neural.yaml on --grid (default 21x17x31x17, the grid
of test/filter/test_quadcopter_monte_carlo.py, ~30 s) or loads --grid-file, draws
--n starts cell-wise from the whole kernel (a grid cell whose 16 corner values
are all >= --margin, jittered uniformly inside it; inverted and spinning states
included) and, from the same starts and nominal phases, runs 2.5 s at 100 Hz:

  unfiltered   the aggressive nominal law straight to the plant
  one-step     SafetyFilter with lookahead_horizon 0 (fallback = argmax_u gradV.g u, the old behaviour)
  lookahead    SafetyFilter with the default fallback planner (FilterConfig.lookahead_horizon, 3 pieces)

A violation is z leaving [1, 9] at any step. Prints violations, min/max z,
decision counts and the filter's compute time per decision kind. Counts are
measured, never asserted (the asserted version with fewer starts is
test/filter/test_quadcopter_monte_carlo.py). About 2-5 min per 1000 starts and mode on
2 workers.

    PYTHONPATH=. .venv/bin/python bench/quadcopter_monte_carlo.py [--n 1000] [--seed 11] [--grid 21,17,31,17]

``--results [NAME]`` writes bench/results/NAME.json (default quadcopter_monte_carlo; bench/results.py).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from march_ros.filter.simulate_quadcopter import (sample_kernel_cells,  # noqa: E402
                                                  simulate_quadcopter_filtered_parallel,
                                                  simulate_quadcopter_unfiltered)
from march_ros.filter import FilterConfig  # noqa: E402
from march_ros.problem import RefineProblem  # noqa: E402
from march_ros.value_grid import ValueGrid  # noqa: E402

STEPS, DT = 250, 0.01


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--margin", type=float, default=0.1, help="every corner of a start's cell has V >= margin")
    ap.add_argument("--grid", default="21,17,31,17")
    ap.add_argument("--grid-file", default="", help="use this refined .npz instead of refining")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--modes", default="unfiltered,one-step,lookahead")
    ap.add_argument("--upright", action="store_true", help="only cells inside |phi| <= 0.8, |omega| <= 3 "
                    "(the region of the earlier acceptance run)")
    ap.add_argument("--results", nargs="?", const="quadcopter_monte_carlo", metavar="NAME",
                    help="write bench/results/NAME.json (default NAME: quadcopter_monte_carlo)")
    args = ap.parse_args()
    from bench.results import run_start

    start = run_start()
    out_rows = []
    if args.grid_file:
        path = args.grid_file
        vg = ValueGrid.load(path)
    else:
        shape = [int(v) for v in args.grid.split(",")]
        t0 = time.perf_counter()
        problem = RefineProblem.from_file(str(ROOT / "config" / "quadcopter_neural.yaml")).with_overrides(
            grid_shape=shape)
        vg = problem.value_grid(problem.solve())
        path = os.path.join(tempfile.mkdtemp(prefix="quad_mc_"), "quadcopter.npz")
        vg.save(path)
        print(f"refined {shape} in {time.perf_counter() - t0:.0f} s: {vg.kernel_cells} kernel cells")
    region = ([None, None, -0.8, -3.0], [None, None, 0.8, 3.0]) if args.upright else None
    starts = sample_kernel_cells(vg, args.n, seed=args.seed, margin=args.margin, region=region)
    phases = np.random.default_rng(args.seed + 1).uniform(0.0, 8.0, args.n)
    upright = (np.abs(starts[:, 2]) <= 0.8) & (np.abs(starts[:, 3]) <= 3.0)
    print(f"grid {list(vg.grid.shape)}, {args.n} starts from the {'upright part of the' if args.upright else 'whole'}"
          f" kernel (corner V >= {args.margin}), "
          f"seed {args.seed}: {int(upright.sum())} upright (|phi| <= 0.8, |omega| <= 3), "
          f"{int((~upright).sum())} not; {STEPS} steps x {DT} s; load {os.getloadavg()[0]:.1f}")
    print(f"{'mode':<12}{'violating':>10}{'(upright)':>10}{'min z':>9}{'max z':>9}{'wall [s]':>10}  decisions / "
          "compute time p50, p99 [us]")
    for mode in args.modes.split(","):
        t0 = time.perf_counter()
        if mode == "unfiltered":
            res = simulate_quadcopter_unfiltered(vg, starts, phases, STEPS, DT)
            extra = ""
        else:
            cfg = {"gamma": 1.0}
            if mode == "one-step":
                cfg["lookahead_horizon"] = 0.0
            elif mode != "lookahead":
                raise SystemExit(f"--modes: unknown mode {mode!r}")
            res = simulate_quadcopter_filtered_parallel(path, starts, phases, STEPS, DT, cfg, workers=args.workers)
            extra = "  ".join(f"{k} {res['reasons'][k]} ({np.percentile(t, 50) * 1e6:.0f}, "
                              f"{np.percentile(t, 99) * 1e6:.0f})" for k, t in sorted(res["compute_time"].items()))
            allt = np.concatenate(list(res["compute_time"].values()))
            extra += f"  | all ({np.percentile(allt, 50) * 1e6:.0f}, {np.percentile(allt, 99) * 1e6:.0f})"
        wall = time.perf_counter() - t0
        v = res["violating"]
        print(f"{mode:<12}{int(v.sum()):>10}{int((v & upright).sum()):>10}{res['min_z'].min():>9.3f}"
              f"{res['max_z'].max():>9.3f}{wall:>10.0f}  {extra}")
        out_rows.append([mode, int(v.sum()), int((v & upright).sum()), round(float(res["min_z"].min()), 2),
                         round(float(res["max_z"].max()), 2), round(wall, 1),
                         ", ".join(f"{k} {res['reasons'][k]}" for k in sorted(res.get("reasons", {})))])
        bad = np.flatnonzero(v)
        if mode != "unfiltered" and bad.size:
            print(f"    violating starts (z, v_z, phi, omega): {np.round(starts[bad[:12]], 2).tolist()}")
    if args.results:
        from bench.results import write_results

        path = write_results(args.results, {"modes": {"columns": [
            "mode", "violating starts", "of them upright", "min z [m]", "max z [m]", "wall [s]", "filter decisions"],
            "rows": out_rows}}, start=start,
            notes=f"grid {list(vg.grid.shape)} ({vg.kernel_cells} kernel cells), {args.n} starts from the "
                  f"{'upright part of the' if args.upright else 'whole'} kernel (corner V >= {args.margin}), seed "
                  f"{args.seed}, {int(upright.sum())} upright; {STEPS} steps x {DT} s; lookahead: the filter's "
                  f"default horizon, {FilterConfig().lookahead_horizon} s")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
