"""Where one march's time and Hamiltonians go: a profile by part and a count by side of the boundary.

    .venv/bin/python bench/march_profile.py                         # quadcopter from l, float64 (about 1 min)
    .venv/bin/python bench/march_profile.py --precision float32
    .venv/bin/python bench/march_profile.py --config config/quadcopter_neural.yaml --results

The march of ``--config`` (its settings as shipped, ``--precision`` beside them) runs in one process: to
compile every path (a whole march on a grid of at most 11 points per axis, then 3 iterations on the
problem's grid), once timed, once under ``cProfile``, and once counting. The profile gives the
cumulative time of each part of the march loop: the Hamiltonian evaluations
(``HamiltonianEvaluator.evaluate``: the kernel, the dynamics table's fill at the first miss), the RK
pass (``euler_update_leaky``; ``tvd_rk_update`` for RK2/RK3, whose later stages' evaluations count
here), the dilation (``Solver.band_neighbours``), the checks and sweeps, and the rest (the loop's
Python, statistics); and, within the evaluations, the grid-edge rule (``GridEdgeConstraint.apply``). The counting run records, at every evaluation, how many of the evaluated cells
lie on the failure side (``V < 0`` when evaluated) and how many are leaky (``H < -tol``: the cells the
iteration lowers). The certificate is not part of the run (it is
:class:`~march_ros.certificate.IncrementalCertifier`'s work after the march). Times are measured, never
asserted; the counts are the march's own and repeat to the cell.
"""
from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from march_ros.hamiltonian import HamiltonianEvaluator  # noqa: E402
from march_ros.problem import RefineProblem  # noqa: E402
from march_ros.solvers import make_solver  # noqa: E402
from march_ros.solvers.base import Solver  # noqa: E402

#: the parts of a march and the functions (file name, function name) whose cumulative time is theirs
PARTS = (
    ("Hamiltonian evaluations", (("hamiltonian.py", "evaluate"),)),
    ("RK pass (update of the leaky cells, flags)", (("time_integration.py", "euler_update_leaky"),
                                                     ("time_integration.py", "tvd_rk_update"))),
    ("dilation of the lowered cells", (("base.py", "band_neighbours"),)),
    ("checks and sweeps", (("march.py", "_check_cells"), ("march.py", "_sweep"), ("march.py", "_to_float64"))),
)


def cumulative(stats: pstats.Stats, targets) -> float:
    """Cumulative seconds of the functions ``targets`` ((file name, function name) pairs) as called from
    the march loop (``BoundaryMarch.run``), so a function called inside another part counts once."""
    total = 0.0
    for (path, _line, func), (_cc, _nc, _tt, _ct, callers) in stats.stats.items():
        if (os.path.basename(path), func) not in targets:
            continue
        for (cpath, _cl, cfunc), (_c, _n, _t, ct) in callers.items():
            if os.path.basename(cpath) == "march.py" and cfunc in ("run", "_rk_step"):
                total += ct
    return total


def within(stats: pstats.Stats, target, caller) -> float:
    """Cumulative seconds of ``target`` (file name, function name) called from ``caller`` (the same)."""
    total = 0.0
    for (path, _line, func), (_cc, _nc, _tt, _ct, callers) in stats.stats.items():
        if (os.path.basename(path), func) != target:
            continue
        for (cpath, _cl, cfunc), (_c, _n, _t, ct) in callers.items():
            if (os.path.basename(cpath), cfunc) == caller:
                total += ct
    return total


def measure(problem: RefineProblem) -> dict:
    """The march of ``problem`` compiled, timed, profiled and counted (see the module docstring):
    ``{"result", "wall", "profiled_wall", "parts": [(part, seconds)], "counts": [(all, V < 0) of the
    evaluated cells, (all, V < 0) of the leaky cells of the first stages]}``."""
    s = problem.settings
    v0 = problem.initial_values()

    def solver():
        return make_solver("march", problem.grid, problem.dynamics, s)

    # compile every path: a whole march on a grid of at most 11 points per axis, and 3 iterations on this
    # grid (the threaded and float32 builds run on large sets only)
    small = problem.with_overrides(grid_shape=[min(n, 11) for n in problem.grid.shape])
    make_solver("march", small.grid, small.dynamics, s).run(small.initial_values())
    make_solver("march", problem.grid, problem.dynamics, problem.with_overrides(max_iterations=3).settings).run(
        v0.copy())
    t = time.perf_counter()
    timed = solver().run(v0.copy())
    wall = time.perf_counter() - t

    profiler = cProfile.Profile()
    march = solver()
    t = time.perf_counter()
    profiler.enable()
    profiled = march.run(v0.copy())
    profiler.disable()
    profiled_wall = time.perf_counter() - t

    counts = np.zeros(4, dtype=np.int64)  # evaluated cells, of them V < 0; leaky first-stage cells, of them V < 0
    evaluate, rate = HamiltonianEvaluator.evaluate, Solver.rate
    later = [False]  # inside Solver.rate: a later RK stage

    def counting(self, values, cells, threaded=None):
        out = evaluate(self, values, cells, threaded)
        below = values.reshape(-1)[cells] < 0
        counts[0] += cells.size
        counts[1] += np.count_nonzero(below)
        if not later[0]:
            leaky = out.hamiltonian < -s.tol
            counts[2] += np.count_nonzero(leaky)
            counts[3] += np.count_nonzero(below & leaky)
        return out

    def stage(self, values, cells):
        later[0] = True
        try:
            return rate(self, values, cells)
        finally:
            later[0] = False

    HamiltonianEvaluator.evaluate, Solver.rate = counting, stage
    try:
        counted = solver().run(v0.copy())
    finally:
        HamiltonianEvaluator.evaluate, Solver.rate = evaluate, rate
    for other in (profiled, counted):
        if (other.hamiltonians, len(other.iterations)) != (timed.hamiltonians, len(timed.iterations)):
            raise RuntimeError("the profiled or the counted march differs from the timed one")
    stats = pstats.Stats(profiler)
    parts = [(name, cumulative(stats, set(targets))) for name, targets in PARTS]
    parts.append(("the rest (the loop's Python, statistics, set-up)", stats.total_tt - sum(t for _, t in parts)))
    # a part of the evaluations: the restricted controls at the kernel's grid-edge cells (march_ros.grid_edges)
    edges = within(stats, ("grid_edges.py", "apply"), ("hamiltonian.py", "evaluate"))
    return {"result": timed, "wall": wall, "profiled_wall": profiled_wall, "parts": parts, "edge_rule": edges,
            "counts": [(int(counts[0]), int(counts[1])), (int(counts[2]), int(counts[3]))]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default=os.path.join(ROOT, "config", "quadcopter.yaml"), help="problem file")
    ap.add_argument("--precision", choices=("float64", "float32"), default=None,
                    help="solver.precision (default: the file's)")
    ap.add_argument("--results", action="store_true",
                    help="write bench/results/march_profile_<config>_<precision>.json")
    args = ap.parse_args()
    from bench.results import run_start, write_results

    start = run_start()
    problem = RefineProblem.from_file(args.config).with_overrides(solver="march", precision=args.precision)
    s = problem.settings
    m = measure(problem)
    timed, wall, total = m["result"], m["wall"], sum(t for _, t in m["parts"])
    name = os.path.splitext(os.path.basename(args.config))[0]
    shape = "x".join(map(str, problem.grid.shape))
    print(f"{name} {shape}, march ({s.precision}), {len(timed.iterations):,d} iterations, "
          f"{timed.hamiltonians:,d} Hamiltonians, {timed.kernel_cells:,d} kernel cells, {timed.stop_reason}")
    print(f"wall: {wall:.2f} s; under cProfile {m['profiled_wall']:.2f} s\n")
    part_rows = [[p, round(t, 2), round(100 * t / total, 1)] for p, t in m["parts"]]
    print("| part | s | % |\n|---|---|---|")
    part_rows.append(["of the evaluations: the grid-edge rule (restricted controls at edge cells)",
                      round(m["edge_rule"], 2), round(100 * m["edge_rule"] / total, 1)])
    for r in part_rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} |")
    (ev_all, ev_below), (lk_all, lk_below) = m["counts"]
    count_rows = [["evaluated cells (every Hamiltonian)", ev_all, ev_below, round(100 * ev_below / max(ev_all, 1), 1)],
                  ["leaky cells (lowered)", lk_all, lk_below, round(100 * lk_below / max(lk_all, 1), 1)]]
    print("\n| | all | V < 0 | % V < 0 |\n|---|---|---|---|")
    for r in count_rows:
        print(f"| {r[0]} | {r[1]:,d} | {r[2]:,d} | {r[3]} |")
    if args.results:
        path = write_results(
            f"march_profile_{name}_{s.precision}",
            {"parts": {"columns": ["part", "s", "%"], "rows": part_rows},
             "sides": {"columns": ["", "all", "V < 0", "% V < 0"], "rows": count_rows}},
            start=start, notes=f"{name} {shape} (config/{name}.yaml), march in {s.precision}: "
                               f"{len(timed.iterations):,d} iterations, {timed.hamiltonians:,d} Hamiltonians, "
                               f"{timed.kernel_cells:,d} kernel cells; wall {wall:.2f} s, under cProfile "
                               f"{m['profiled_wall']:.2f} s")
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
