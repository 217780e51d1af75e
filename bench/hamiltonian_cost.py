"""Where the time of one numerical Hamiltonian goes, per cell, and the compiled dynamics against the table.

    .venv/bin/python bench/hamiltonian_cost.py                    # profile + table vs compiled, both grids
    .venv/bin/python bench/hamiltonian_cost.py --before main      # + the kernel of another commit, side by side
    .venv/bin/python bench/hamiltonian_cost.py --march            # + the marches, table against compiled
    .venv/bin/python bench/hamiltonian_cost.py --results          # write bench/results/hamiltonian_cost.json

Two grids: the quadcopter 31x25x41x25 (config/quadcopter.yaml, V_0 = l) and cruise 201x201
(config/cruise.yaml, V_0 = l). Every cell of the grid is evaluated in one call of the serial build (one
thread), WENO5 with llf unless a row says otherwise. Each variant runs ``--rounds`` times in a rotating
order; a figure is the minimum over the rounds in ns per cell (per Hamiltonian). The rows subtract:

  gathers      the 7-point stencil gather of every axis (the values summed, nothing else)
  + WENO5      the generic derivative kernel (gathers + both one-sided WENO5 reconstructions; writes p-, p+)
  H, table     the full Hamiltonian, f and g read from the grid-sized dynamics table (HamiltonianEvaluator:
               for WENO5 with llf, the kernel of its own, march_ros/fused_derivatives.py; the two rows above
               time the parts of the generic kernel, which the first-order rows run)
  H, compiled  the full Hamiltonian, f and g computed per call from the cells' coordinates (the system's
               compiled cell function, march_ros/cell_dynamics.py)
  H, first     the same with the first-order scheme and the upwind Hamiltonian (control maximisation
               over the box's vertices and the v_i = 0 hyperplanes)
  evaluate()   HamiltonianEvaluator.evaluate on the whole grid (the Python bookkeeping included)

``copy`` is the memory bandwidth of this machine measured with a numpy copy of 256 MB (bytes read +
written per second). With ``--before COMMIT`` the fused kernel of that commit (``git show``) is loaded as a
separate module and timed on the same cells with the table, in the same rotation: the ratio new/old per
Hamiltonian (its generic kernel, with WENO5 and llf: the kernel the evaluator runs for them at that commit
when it has no kernel of their own). ``--march`` runs the march of config/cruise.yaml (75x75) and of config/quadcopter_neural.yaml
(31x25x41x25) with ``solver.dynamics`` table and compiled, alternately, ``--march-rounds`` times each: the
Hamiltonians (the same for both) and the wall time per Hamiltonian of the march's iterations (minimum over
the rounds; the certificate is not included). Times are measured, never asserted. Load average: printed
(and in the results file).
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numba as nb  # noqa: E402

from march_ros import fused_derivatives as fused  # noqa: E402
from march_ros.config_files import find_config  # noqa: E402
from march_ros.dynamics_table import DynamicsTable  # noqa: E402
from march_ros.hamiltonian import HamiltonianEvaluator  # noqa: E402
from march_ros.problem import RefineProblem  # noqa: E402


@nb.njit(cache=True, fastmath=True, error_model="numpy")
def _gathers_only(values, cells, shape, strides, periodic, radius, boundary, out):
    ndim = shape.size
    s = np.empty(7)
    idx = np.empty(ndim, dtype=np.int64)
    for t in range(cells.size):
        c = cells[t]
        fused._unravel(c, shape, idx)
        acc = 0.0
        for d in range(ndim):
            fused._gather_axis(values, c, idx[d], shape[d], strides[d], periodic[d], radius, boundary, s)
            for o in range(2 * radius + 1):
                acc += s[o]
        out[t] = acc


def _load_before(commit: str):
    """The fused kernel module of ``commit`` as a module of its own (its numba cache in a temp dir)."""
    src = subprocess.run(["git", "show", f"{commit}:march_ros/fused_derivatives.py"], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout
    d = Path(tempfile.mkdtemp(prefix="march_before_"))
    path = d / "fused_before.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("fused_before", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _problem(name: str):
    if name == "quadcopter":
        return RefineProblem.from_file(str(find_config("quadcopter.yaml")))
    return RefineProblem.from_file(str(find_config("cruise.yaml"))).with_overrides(grid_shape=[201, 201])


def measure(name: str, rounds: int, before=None) -> dict:
    problem = _problem(name)
    grid, dyn = problem.grid, problem.dynamics
    v = np.ascontiguousarray(problem.initial_values(), dtype=float).reshape(-1)
    cells = np.arange(grid.size, dtype=np.int64)
    shape = np.asarray(grid.shape, dtype=np.int64)
    periodic = np.asarray(grid.periodic, dtype=np.bool_)
    ev = {}
    for label, scheme, diss, mode in (("weno5", "weno5", "llf", "table"), ("weno5c", "weno5", "llf", "compiled"),
                                      ("first", "first", "upwind", "table"),
                                      ("firstc", "first", "upwind", "compiled")):
        ev[label] = HamiltonianEvaluator(grid, dyn, scheme, dissipation=diss, dynamics_source=mode)
    table = DynamicsTable(grid, dyn)
    table.ensure(cells, lambda c: fused.fused_coordinates(c, grid))
    out = np.empty(cells.size)
    pm = np.empty((grid.ndim, cells.size))
    pp = np.empty((grid.ndim, cells.size))
    ulo = np.atleast_1d(np.asarray(dyn.control_lo, dtype=float))
    uhi = np.atleast_1d(np.asarray(dyn.control_hi, dtype=float))
    dlo = np.zeros(0)
    ham = np.empty(cells.size)
    rate = np.empty(cells.size)
    h = grid.spacing
    scheme5 = fused.SCHEME_IDS["weno5"]

    def run_gathers():
        _gathers_only(v, cells, shape, grid.strides, periodic, 3, 0, out)

    def run_derivs():
        fused._kernel_serial(v, cells, shape, grid.strides, periodic, h, scheme5, 3, 0, pm, pp)

    def run_eval(label):
        return lambda: ev[label].evaluate(v, cells, threaded=False)

    variants = {"gathers": run_gathers, "+ WENO5": run_derivs,
                "H, table": run_eval("weno5"), "H, compiled": run_eval("weno5c"),
                "H first upwind, table": run_eval("first"), "H first upwind, compiled": run_eval("firstc")}
    if before is not None:
        def run_before():
            before._hamiltonian_serial(v, cells, shape, grid.strides, periodic, h, scheme5, 3, 0, table.f, table.g,
                                       ulo, uhi, table.k, dlo, dlo, ham, rate, 1, cells)
        variants["H, table, before"] = run_before
    for fn in variants.values():  # compile / warm up
        fn()
    times = {k: [] for k in variants}
    keys = list(variants)
    for r in range(rounds):
        order = keys[r % len(keys):] + keys[:r % len(keys)]
        for k in order:
            t = time.perf_counter()
            variants[k]()
            times[k].append(time.perf_counter() - t)
    ns = {k: 1e9 * min(t) / cells.size for k, t in times.items()}
    ratio = {k: float(np.median(np.array(times[k]) / np.array(times["H, table"]))) for k in times}
    return {"problem": f"{name} {'x'.join(map(str, grid.shape))}", "cells": int(cells.size), "ns": ns,
            "ratio_to_table": ratio}


def march(config: str, rounds: int) -> dict:
    """The march of ``config`` with both dynamics sources, alternately: Hamiltonians and ns per Hamiltonian."""
    base = RefineProblem.from_file(str(find_config(config)))
    from march_ros.solvers import make_solver

    v0 = base.initial_values()
    per = {"table": [], "compiled": []}
    counts = {}
    for r in range(rounds + 1):  # round 0: warm-up (compiles, fills caches), not counted
        for source in (("table", "compiled") if r % 2 == 0 else ("compiled", "table")):
            problem = base.with_overrides(dynamics=source)
            solver = make_solver(problem.solver_name, problem.grid, problem.dynamics, problem.settings)
            res = solver.run(v0.copy())
            counts[source] = (len(res.iterations), res.hamiltonians, res.kernel_cells)
            if r:
                per[source].append(sum(s.wall_time for s in res.iterations) / res.hamiltonians)
    assert counts["table"] == counts["compiled"], counts
    ns = {k: 1e9 * min(v) for k, v in per.items()}
    ratio = float(np.median(np.array(per["compiled"]) / np.array(per["table"])))
    return {"problem": f"{config} {'x'.join(map(str, base.grid.shape))}", "iterations": counts["table"][0],
            "hamiltonians": counts["table"][1], "kernel": counts["table"][2], "ns": ns, "ratio": ratio}


def bandwidth() -> float:
    a = np.ones(32 << 20)  # 256 MB
    b = np.empty_like(a)
    best = np.inf
    for _ in range(5):
        t = time.perf_counter()
        np.copyto(b, a)
        best = min(best, time.perf_counter() - t)
    return 2 * a.nbytes / best / 1e9


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--before", default=None, help="a commit whose fused kernel (table path) is timed too")
    ap.add_argument("--problems", default="quadcopter,cruise")
    ap.add_argument("--march", action="store_true", help="+ the marches with either dynamics source")
    ap.add_argument("--march-rounds", type=int, default=3)
    ap.add_argument("--results", action="store_true", help="write bench/results/hamiltonian_cost.json")
    args = ap.parse_args()
    before = _load_before(args.before) if args.before else None
    bw = bandwidth()
    print(f"numpy copy: {bw:.1f} GB/s (read + write); load average {os.getloadavg()[0]:.2f}", flush=True)
    rows = []
    for name in args.problems.split(","):
        res = measure(name, args.rounds, before)
        print(f"{res['problem']} ({res['cells']:,} cells), serial build, ns per cell (min of {args.rounds}); "
              f"load average {os.getloadavg()[0]:.2f}", flush=True)
        for k, val in res["ns"].items():
            print(f"  {k:28s} {val:8.1f}   x{res['ratio_to_table'][k]:.3f} of 'H, table'", flush=True)
        rows.append(res)
    marches = []
    if args.march:
        for config in ("cruise.yaml", "quadcopter_neural.yaml"):
            res = march(config, args.march_rounds)
            print(f"march {res['problem']}: {res['iterations']} iterations, {res['hamiltonians']:,} Hamiltonians, "
                  f"kernel {res['kernel']:,}; ns per Hamiltonian table {res['ns']['table']:.1f}, compiled "
                  f"{res['ns']['compiled']:.1f}, compiled/table {res['ratio']:.3f} (median of {args.march_rounds} "
                  f"rounds); load average {os.getloadavg()[0]:.2f}", flush=True)
            marches.append(res)
    if args.results:
        from bench.results import write_results

        cols = ["problem", "cells"] + [f"{k}, ns" for k in rows[0]["ns"]]
        table = {"columns": cols, "rows": [[r["problem"], r["cells"]] + [round(x, 1) for x in r["ns"].values()]
                                           for r in rows]}
        rcols = ["problem"] + [f"{k} / H, table" for k in rows[0]["ns"] if k != "H, table"]
        rtable = {"columns": rcols, "rows": [[r["problem"]] + [round(r["ratio_to_table"][k], 3)
                                                               for k in r["ns"] if k != "H, table"] for r in rows]}
        tables = {"ns_per_cell": table, "ratios": rtable}
        if marches:
            tables["march"] = {"columns": ["problem", "iterations", "Hamiltonians", "kernel", "table, ns per H",
                                           "compiled, ns per H", "compiled / table"],
                               "rows": [[m["problem"], m["iterations"], m["hamiltonians"], m["kernel"],
                                         round(m["ns"]["table"], 1), round(m["ns"]["compiled"], 1),
                                         round(m["ratio"], 3)] for m in marches]}
        path = write_results("hamiltonian_cost", tables,
                             notes=f"serial build, every cell of the grid per call, minimum over {args.rounds} "
                                   f"rounds; numpy copy {bw:.1f} GB/s" + (f"; before = {args.before}"
                                                                          if args.before else ""))
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
