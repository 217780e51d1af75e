"""An obstacle appears: time to a certified grid in the filter, warm-started march vs march from l vs global.

    .venv/bin/python bench/obstacle_rerefine.py --json out/rerefine.json   # config/unicycle.yaml, 101x101x64
    .venv/bin/python bench/obstacle_rerefine.py --grid 41,41,32            # quicker
    .venv/bin/python bench/obstacle_rerefine.py --value-cap none           # without the config's value cap
    .venv/bin/python bench/obstacle_rerefine.py --skip-global              # warm march and march from l only
    .venv/bin/python bench/obstacle_rerefine.py --results                  # + bench/results/obstacle_rerefine.json

The grid in use is the march's certified result for the config's obstacles; the refiner certified it
(and keeps its certifier, :class:`~march_ros.certificate.IncrementalCertifier`), and the filter's
receiver certified it too (its own certifier). Then a box appears in the robot's room and each solver
makes the new certified grid, side by side in one run:

* ``march_warm``: the march warm-started from the grid in use (``V_0 = min(V_current, l_new)``,
  Q_0 = the changed cells and their stencils), as the refiner node does for an added obstacle;
* ``march_from_l``: the march from the new ``l``;
* ``global_warm``: the global solver from the same ``V_0`` (``--global-max-steps`` caps it; the total
  is then estimated from its per-step cost, and says so).

Each row's "to a certified grid" is ``RefineProblem.solve`` with the refiner's certifier, as
``RefinementJob.run`` calls it: the solver, then the certificate over the whole superlevel set
(incremental against the grid in use; the full certificate is timed too, and must be equal). For the warm march, the hand-over to the filter is timed step by step, in-process:
the result file written as the refiner does, the ROS message built, serialised and deserialised
(when the ROS messages import; the DDS transport itself is not included), the receiver's certificate
(incremental against the grid in use, one numba thread as in the receiver process; the full one is
timed too), the hand-over files, and ``SafetyFilter.set_grid``. Prints Hamiltonians, wall times,
kernels, ratios and the kernel IoU between the solvers; ``--json`` writes them. Numba kernels are
compiled first.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from march_ros.cli import kernel_iou  # noqa: E402
from march_ros.obstacles import parse_obstacles  # noqa: E402
from march_ros.problem import RefineProblem  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
NEW = {"name": "crate", "box": {"lo": [-1.0, -0.6], "hi": [-0.6, 0.2]}}


def _timed(fn, *args, **kwargs):
    t = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t


def handover(new: RefineProblem, result, receiver_kept: dict, folder: str) -> dict:
    """The warm grid from the refiner's result to the filter's swap, timed step by step (seconds)."""
    import numba

    from march_ros.filter.safety_filter import FilterConfig, SafetyFilter
    from march_ros.nodes.grid_receiver import read_handover, recertify, write_handover

    out = {}
    vg, out["value_grid"] = _timed(new.value_grid, result)
    vg.meta["produced_at"] = time.time()
    _, out["save_npz"] = _timed(vg.save, os.path.join(folder, "grid.npz"))
    received = vg
    try:  # the ROS message (needs the built interfaces: source scripts/env.sh)
        from rclpy.serialization import deserialize_message, serialize_message

        from march_ros.msg import ValueGrid as ValueGridMsg
        from march_ros.nodes.conversions import msg_to_value_grid, value_grid_to_msg

        msg, out["to_msg"] = _timed(value_grid_to_msg, vg)
        raw, out["serialize"] = _timed(serialize_message, msg)
        msg2, out["deserialize"] = _timed(deserialize_message, raw, ValueGridMsg)
        received, out["from_msg"] = _timed(msg_to_value_grid, msg2)
        out["message_bytes"] = len(raw)
    except ImportError as exc:
        out["message"] = f"not measured ({exc})"
    threads = numba.get_num_threads()
    numba.set_num_threads(1)  # as in the receiver process
    try:
        verdict_full, out["receiver_certificate_full"] = _timed(recertify, received, None, None)
        kept = copy.deepcopy(receiver_kept)  # the receiver's certifier as it was after the grid in use
        verdict, out["receiver_certificate"] = _timed(recertify, received, None, kept)
    finally:
        numba.set_num_threads(threads)
    out["receiver_evaluated"] = verdict["evaluated"]
    out["receiver_checked"] = verdict["checked_cells"]
    assert verdict["passed"] == verdict_full["passed"] and verdict["reasons"] == verdict_full["reasons"]
    received.meta["receiver_certificate"] = verdict
    base = os.path.join(folder, "handover")
    _, out["write_handover"] = _timed(write_handover, received, base)
    got, out["read_handover"] = _timed(read_handover, base)
    flt = SafetyFilter(FilterConfig(system=new.dynamics.name, system_params=dict(new.dynamics.params),
                                    margin=0.05, hold_time=0.06))
    _, out["set_grid"] = _timed(flt.set_grid, got, verified=got.meta.pop("receiver_certificate"))
    steps = ("value_grid", "save_npz", "to_msg", "serialize", "deserialize", "from_msg", "receiver_certificate",
             "write_handover", "read_handover", "set_grid")
    out["total"] = sum(out.get(k, 0.0) for k in steps)
    return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--grid", default="101,101,64")
    ap.add_argument("--value-cap", default=None, help="override solver.value_cap (a number, or none)")
    ap.add_argument("--skip-global", action="store_true")
    ap.add_argument("--global-max-steps", type=int, default=None,
                    help="cap on the global solver's steps (the total is then estimated)")
    ap.add_argument("--repeats", type=int, default=3,
                    help="runs of the warm march and its hand-over (the best and the median are reported)")
    ap.add_argument("--json")
    ap.add_argument("--results", action="store_true",
                    help="write bench/results/obstacle_rerefine.json (the source of docs/benchmarks.md's table)")
    args = ap.parse_args()
    shape = [int(s) for s in args.grid.split(",")]
    cfg = RefineProblem.from_file(os.path.join(ROOT, "config", "unicycle.yaml")).config
    if args.value_cap is not None:
        cfg["solver"]["value_cap"] = None if args.value_cap == "none" else float(args.value_cap)
    base = RefineProblem(cfg).with_overrides(grid_shape=shape)
    base.with_overrides(grid_shape=[9, 9, 8], max_iterations=2).solve()  # compile
    base.with_overrides(grid_shape=[9, 9, 8], max_iterations=2, solver="global").solve()
    t = time.perf_counter()
    refiner_cert = base.certifier()  # the refiner's kept certifier (RefinementJob.certifier)
    current = base.solve(certifier=refiner_cert)
    print(f"grid in use: march from l, {current.hamiltonians:,d} H, {time.perf_counter() - t:.2f} s, "
          f"kernel {current.kernel_cells}, certified {current.certificate.passed}", flush=True)
    assert current.certificate.passed
    from march_ros.nodes.grid_receiver import recertify

    receiver_kept: dict = {}  # the receiver certified the grid in use with its own certifier
    import numba

    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        assert recertify(base.value_grid(current), keep=receiver_kept)["passed"]
    finally:
        numba.set_num_threads(threads)
    new = base.with_obstacles(base.obstacles() + parse_obstacles([NEW]))
    new.initial_values()  # l_new, as the refiner computes it for the warm start (before the clock)
    runs = [("march_warm", new, True), ("march_from_l", new, False)]
    if not args.skip_global:
        g = new.with_overrides(solver="global", max_iterations=args.global_max_steps)
        runs.append(("global_warm", g, True))
    rows, masks = {}, {}
    folder = tempfile.mkdtemp(prefix="rerefine_")
    for label, problem, warm in runs:
        repeats = max(1, args.repeats) if label == "march_warm" else 1
        walls, to_filter = [], []
        for _ in range(repeats - 1):  # the extra runs of the warm path: wall times only
            cert = copy.deepcopy(refiner_cert)
            t = time.perf_counter()
            r = problem.solve(initial_values=np.minimum(current.values, problem.initial_values()),
                              warm_from=current.values, warm_floor=current.settings["band_floor"], certifier=cert)
            walls.append(time.perf_counter() - t)
            to_filter.append(walls[-1] + handover(new, r, receiver_kept, folder)["total"])
        cert = copy.deepcopy(refiner_cert)  # each run: the refiner's certifier as it was after the grid in use
        t = time.perf_counter()
        kw = {}
        if warm:
            kw["initial_values"] = np.minimum(current.values, problem.initial_values())
            if problem.solver_name == "march":
                kw.update(warm_from=current.values, warm_floor=current.settings["band_floor"])
        r = problem.solve(certifier=cert, **kw)  # as RefinementJob.run: solve, then its certifier
        total = time.perf_counter() - t
        c = r.certificate
        full, full_s = _timed(problem.certify, r.values, r.settings["band_floor"])
        assert c == full, "the incremental certificate must equal the full one"
        row = {"H": r.hamiltonians, "iterations": len(r.iterations), "solver_s": round(r.wall_time, 3),
               "certificate_s": round(total - r.wall_time, 3), "certificate_evaluated": cert.evaluated,
               "certificate_full_s": round(full_s, 3), "certificate_cells": c.band_cells,
               "to_certified_grid_s": round(total, 3), "kernel": r.kernel_cells,
               "certified": c.passed, "stop": r.stop_reason}
        if label == "global_warm" and r.stop_reason == "max_iterations":
            per_step = r.wall_time / max(len(r.iterations), 1)
            row["estimate"] = (f"stopped at the cap of {len(r.iterations)} steps ({per_step:.3f} s/step, "
                               f"{r.hamiltonians // max(len(r.iterations), 1):,d} H/step); not converged")
        if label == "march_warm":
            row["kernel_settled_at_iteration"] = int(np.flatnonzero(
                np.diff([s.kernel_cells for s in r.iterations] + [r.kernel_cells]))[-1] + 1) if len(r.iterations) > 1 else 0
            row["handover"] = handover(new, r, receiver_kept, folder)
            row["to_filter_s"] = round(row["to_certified_grid_s"] + row["handover"]["total"], 3)
            walls.append(total)
            to_filter.append(row["to_filter_s"])
            row["repeats"] = repeats
            row["to_certified_grid_best_s"] = round(min(walls), 3)
            row["to_certified_grid_median_s"] = round(float(np.median(walls)), 3)
            row["to_filter_best_s"] = round(min(to_filter), 3)
            row["to_filter_median_s"] = round(float(np.median(to_filter)), 3)
        rows[label] = row
        masks[label] = r.kernel
        print(f"  {label:13s} {r.stop_reason:14s} H={r.hamiltonians:14,d} solver {r.wall_time:8.2f} s, "
              f"certificate {row['certificate_s']:6.3f} s ({cert.evaluated:,d} H; full {full_s:.3f} s), "
              f"to certified grid {row['to_certified_grid_s']:8.2f} s, kernel {r.kernel_cells}, "
              f"certified {c.passed}" + (f", to the filter {row['to_filter_s']:.3f} s (best of {repeats} "
                                        f"{row['to_filter_best_s']:.3f} s, median {row['to_filter_median_s']:.3f} s)"
                                        if "to_filter_s" in row else ""),
              flush=True)
    warm = rows["march_warm"]
    from bench.results import git_commit, machine

    out = {"grid": shape, "value_cap": base.settings.value_cap, "machine": machine(), "commit": git_commit()[0],
           "grid_in_use": {"H": current.hamiltonians, "kernel": current.kernel_cells,
                           "band_floor": current.settings["band_floor"]}}
    for label, row in rows.items():
        out[label] = row
        if label != "march_warm":
            out[f"H_ratio_{label}/march_warm"] = round(row["H"] / max(warm["H"], 1), 2)
            out[f"t_ratio_{label}/march_warm"] = round(row["to_certified_grid_s"] / max(warm["to_certified_grid_s"],
                                                                                       1e-9), 2)
    labels = list(masks)
    for i, a in enumerate(labels):
        for b in labels[i + 1:]:
            out[f"iou_{a}_{b}"] = round(kernel_iou(masks[a], masks[b]), 5)
    print(json.dumps(out, indent=1))
    if args.results:
        from bench.results import write_results

        names = {"march_warm": "march warm-started from the grid in use", "march_from_l": "march from the new l",
                 "global_warm": "global warm-started from min(V_current, l_new)"}
        solvers = [[names[label], row["H"], round(row["H"] / max(warm["H"], 1), 1), row["iterations"],
                    row.get("to_certified_grid_best_s", row["to_certified_grid_s"]),
                    round(row.get("to_certified_grid_best_s", row["to_certified_grid_s"])
                          / max(warm["to_certified_grid_best_s"], 1e-9), 1),
                    row["certificate_evaluated"], row["kernel"], row["certified"]]
                   for label, row in rows.items()]
        path = write_results("obstacle_rerefine", {
            "solvers": {"columns": ["solver", "Hamiltonians", "H / warm march", "iterations",
                                    "to a certified grid [s]", "time / warm march (best)", "certificate: cells evaluated",
                                    "kernel cells", "certified"], "rows": solvers},
            "warm_march": {"columns": ["to a certified grid, best [s]", "median [s]", "in the filter, best [s]",
                                       "median [s]", "runs", "kernel IoU march from l", "kernel IoU global"],
                           "rows": [[warm["to_certified_grid_best_s"], warm["to_certified_grid_median_s"],
                                     warm["to_filter_best_s"], warm["to_filter_median_s"], warm["repeats"],
                                     out.get("iou_march_warm_march_from_l", ""),
                                     out.get("iou_march_warm_global_warm", "")]]}},
            notes=f"grid {shape}, value_cap {base.settings.value_cap}; the grid in use: {current.hamiltonians:,d} H, "
                  f"kernel {current.kernel_cells:,d}; a box appears; the warm march's times are the best of "
                  f"{warm['repeats']} runs (the median in the second table), the others one run each")
        print(f"wrote {path}")
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
