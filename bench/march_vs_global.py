"""March vs local vs global on one engine, measured side by side in one run.

    .venv/bin/python bench/march_vs_global.py                 # cruise 75^2 and 201^2
    .venv/bin/python bench/march_vs_global.py --quad-small    # + quadcopter 31x25x41x25 (minutes)
    .venv/bin/python bench/march_vs_global.py --quad-full     # + quadcopter 75x41x75x41 (long)
    .venv/bin/python bench/march_vs_global.py --neural-small  # + from the neural CBF, 31x25x41x25
    .venv/bin/python bench/march_vs_global.py --neural-full   # + from the neural CBF, 75x41x75x41 (~30 min)
    .venv/bin/python bench/march_vs_global.py --quad-small --neural-small --results   # bench/results/march_vs_global.json

Prints, per problem: Hamiltonians, wall time and kernel cells of each solver,
global/march ratios, kernel IoU between them and (cruise) against the exact
kernel. hj_reachability's per-step time on the same grids, side by side with
ours, is bench/hj_reachability_step.py (`make bench-hj`, separate venv).
Numba kernels are compiled (warm-up) before anything is timed. ``--results [NAME]`` writes
bench/results/NAME.json (default march_vs_global; bench/results.py), the source of the tables of
docs/benchmarks.md's "March vs global".
"""
from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


from march_ros.cli import kernel_iou  # noqa: E402
from march_ros.problem import RefineProblem  # noqa: E402
from march_ros.systems import cruise_exact_kernel  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")


def warm_up(problem: RefineProblem) -> None:
    small = problem.with_overrides(grid_shape=[max(9, min(n, 9)) for n in problem.grid.shape], max_iterations=2)
    for solver in ("march", "global"):
        small.with_overrides(solver=solver).solve()


def run(config: str, shape, solvers=("march", "local", "global"), scheme=None, **over):
    base = RefineProblem.from_file(os.path.join(ROOT, "config", config)).with_overrides(
        grid_shape=shape, scheme=scheme, **over)
    warm_up(base)
    res = {}
    for s in solvers:
        r = base.with_overrides(solver=s).solve()
        res[s] = r
        print(f"  {s:6s} {r.stop_reason:12s} it={len(r.iterations):5d} H={r.hamiltonians:13,d} "
              f"t={r.wall_time:8.2f}s kernel={r.kernel_cells:9d} cert_leaky={r.certificate.leaky_cells}",
              flush=True)
    row = {"problem": f"{config.split('.')[0]} {'x'.join(map(str, shape))}", "scheme": base.settings.scheme}
    for s, r in res.items():
        row[f"H_{s}"] = r.hamiltonians
        row[f"t_{s}"] = round(r.wall_time, 3)
        row[f"kernel_{s}"] = r.kernel_cells
        row[f"leaky_{s}"] = r.certificate.leaky_cells
        row[f"it_{s}"] = len(r.iterations)
        row[f"stop_{s}"] = r.stop_reason
    if "global" in res:
        g = res["global"]
        for s in res:
            if s != "global":
                row[f"H_ratio_global/{s}"] = round(g.hamiltonians / max(res[s].hamiltonians, 1), 2)
                row[f"t_ratio_global/{s}"] = round(g.wall_time / max(res[s].wall_time, 1e-9), 2)
                row[f"iou_{s}_global"] = round(kernel_iou(res[s].kernel, g.kernel), 5)
    if base.dynamics.name == "cruise":
        exact = cruise_exact_kernel(base.dynamics, *base.grid.mesh())
        row["exact_cells"] = int(exact.sum())
        for s, r in res.items():
            row[f"iou_{s}_exact"] = round(kernel_iou(r.kernel, exact), 5)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quad-small", action="store_true")
    ap.add_argument("--quad-full", action="store_true")
    ap.add_argument("--neural-small", action="store_true",
                    help="+ quadcopter from the shipped neural CBF, 31x25x41x25, march vs global warm start")
    ap.add_argument("--neural-full", action="store_true",
                    help="+ the same on 75x41x75x41 (global there takes about half an hour on 2 cores)")
    ap.add_argument("--neural-full-march-only", action="store_true",
                    help="+ only the march from the neural CBF on 75x41x75x41")
    ap.add_argument("--scheme", default=None)
    ap.add_argument("--time-step", choices=["uniform", "local"], default=None,
                    help="override every config's solver.time_step")
    ap.add_argument("--rk", type=int, choices=[1, 2, 3], default=None,
                    help="override every config's solver.rk_order")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    ap.add_argument("--results", nargs="?", const="march_vs_global", metavar="NAME",
                    help="write bench/results/NAME.json (default NAME: march_vs_global)")
    args = ap.parse_args()
    from bench.results import run_start

    start = run_start()
    rows = []
    for shape in ([75, 75], [201, 201]):
        print(f"cruise {shape}", flush=True)
        rows.append(run("cruise.yaml", shape, scheme=args.scheme, time_step=args.time_step, rk_order=args.rk))
    if args.quad_small:
        print("quadcopter 31x25x41x25", flush=True)
        rows.append(run("quadcopter.yaml", [31, 25, 41, 25], solvers=("march", "global"), scheme=args.scheme,
                        time_step=args.time_step, rk_order=args.rk))
    if args.quad_full:
        print("quadcopter 75x41x75x41", flush=True)
        rows.append(run("quadcopter.yaml", [75, 41, 75, 41], solvers=("march",), scheme=args.scheme,
                        time_step=args.time_step, rk_order=args.rk))
    for flag, shape, solvers in ((args.neural_small, [31, 25, 41, 25], ("march", "global")),
                                 (args.neural_full, [75, 41, 75, 41], ("march", "global")),
                                 (args.neural_full_march_only, [75, 41, 75, 41], ("march",))):
        if flag:
            print(f"quadcopter from the neural CBF {'x'.join(map(str, shape))}", flush=True)
            rows.append(run("quadcopter_neural.yaml", shape, solvers=solvers, scheme=args.scheme,
                            time_step=args.time_step, rk_order=args.rk))
    print()
    keys = ["problem", "scheme", "H_march", "H_global", "H_ratio_global/march", "t_march", "t_global",
            "t_ratio_global/march", "iou_march_global", "iou_march_exact", "iou_global_exact", "H_local",
            "H_ratio_global/local", "iou_local_global"]
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    for row in rows:
        print("| " + " | ".join(str(row.get(k, "")) for k in keys) + " |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    if args.results:
        from bench.results import write_results

        path = write_results(args.results, results_tables(rows), start=start, extra={"rows": rows},
                             notes="one run of each solver, side by side; the numba kernels warmed up first")
        print(f"wrote {path}")


def _ratio(v) -> str:
    return "" if v in (None, "") else f"{v:.1f}x"


def results_tables(rows: list[dict]) -> dict:
    """The tables of the results file: march and global per problem, and local on the problems it ran."""
    def g(row, key):
        return row.get(key, "")

    solvers = [[r["problem"], g(r, "H_march"), g(r, "H_global"), _ratio(r.get("H_ratio_global/march")),
                g(r, "t_march"), g(r, "t_global"), _ratio(r.get("t_ratio_global/march")), g(r, "iou_march_global"),
                g(r, "iou_march_exact"), g(r, "it_march"), g(r, "it_global"), g(r, "kernel_march"),
                g(r, "kernel_global"), f"{g(r, 'stop_march')} / {g(r, 'stop_global') or '-'}",
                f"{g(r, 'leaky_march')} / {g(r, 'leaky_global')}"] for r in rows]
    local = [[r["problem"], r["H_local"], _ratio(r.get("H_ratio_global/local")), r["it_local"], r["kernel_local"],
              r["iou_local_global"], r["leaky_local"]] for r in rows if "H_local" in r]
    tables = {"solvers": {"columns": ["problem", "H march", "H global", "H global / march", "t march [s]",
                                      "t global [s]", "t global / march", "IoU march/global", "IoU march/exact",
                                      "iterations march", "iterations global", "kernel march", "kernel global",
                                      "stop march / global", "leaky march / global"], "rows": solvers}}
    if local:
        tables["local"] = {"columns": ["problem", "H local", "H global / local", "iterations local",
                                       "kernel local", "IoU local/global", "leaky local"], "rows": local}
    return tables


if __name__ == "__main__":
    main()
