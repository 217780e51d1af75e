"""In-process SafetyFilter.filter compute time: p50/p99 over many random states (no ROS).

Prints one table row per QP path:
  osqp_cached  one osqp.OSQP object per grid, update(q, l, A) + warm start per call (SafetyFilter default)
  qpsolvers    qpsolvers.solve_problem(..., solver="osqp", initvals=...) per call (a fresh OSQP setup)
for three state mixes: all (random states in the refined kernel, random nominal in the force box),
qp (only calls where the QP had to be solved: reason ok) and fallback (states outside the kernel,
where the fallback planner runs with the default lookahead horizon), plus the fallback mix once more with
``lookahead_horizon 0`` (one-step bang-bang, the fallback before the planner). Every mix runs with
``hold_time`` (default 0.03 s: the sampled-data check over three periods of a 100 Hz plant); the "all" mix runs once
more with ``hold_time 0`` (continuous-time constraint only), side by side.
Target: p99 <= 0.5 ms. Times are measured, never asserted.

    PYTHONPATH=. .venv/bin/python bench/filter_compute.py [--n 20000] [--results]

``--results`` writes bench/results/filter_compute.json (bench/results.py), the source of the
filter-call table in docs/benchmarks.md.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from march_ros.filter import FilterConfig, SafetyFilter  # noqa: E402
from march_ros.filter.simulate import sample_kernel_starts  # noqa: E402
from march_ros.problem import RefineProblem  # noqa: E402

U_MAX = 4855.95


def run(backend: str, vg, X, U, **cfg) -> dict:
    sf = SafetyFilter(FilterConfig(backend=backend, **cfg), vg)
    for x, u in zip(X[:200], U[:200]):  # warm-up
        sf.filter(x, u, 0.0)
    by: dict[str, list] = {}
    wall = []
    for x, u in zip(X, U):
        t0 = time.perf_counter()
        d = sf.filter(x, u, 0.0)
        wall.append(time.perf_counter() - t0)
        by.setdefault(d.reason, []).append(d.compute_time)
    return {"all": np.array(wall), **{k: np.array(v) for k, v in by.items()}}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20000)
    ap.add_argument("--hold-time", type=float, default=0.03, help="FilterConfig.hold_time of the runs (s)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per backend; the lowest p50/p99 are shown "
                    "(other processes on a shared 2-core machine inflate single runs)")
    ap.add_argument("--results", action="store_true", help="write bench/results/filter_compute.json")
    args = ap.parse_args()
    rows_out = []
    problem = RefineProblem.from_file(str(Path(__file__).resolve().parent.parent / "config" / "cruise.yaml"))
    vg = problem.value_grid(problem.solve())
    rng = np.random.default_rng(0)
    X = sample_kernel_starts(vg, args.n, seed=1)
    U = rng.uniform(-U_MAX, U_MAX, (args.n, 1))
    Xout = np.column_stack([rng.uniform(-20, 20, args.n // 4), rng.uniform(20, 80, args.n // 4)])
    print(f"SafetyFilter.filter on the refined cruise grid 75x75, {args.n} random kernel states + "
          f"{len(Xout)} random box states, hold_time {args.hold_time:g} s unless the row says otherwise")
    print(f"{'backend':<13}{'mix':<22}{'calls':>8}{'p50 [us]':>11}{'p99 [us]':>11}{'max [us]':>11}  p99<=0.5ms")
    print(f"(best of {args.repeat} runs; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores)")
    for backend in ("osqp_cached", "qpsolvers"):
        stats: dict = {}
        for _ in range(args.repeat):
            hold = {"hold_time": args.hold_time}
            res = run(backend, vg, X, U, **hold)
            res_out = run(backend, vg, Xout, U[:len(Xout)], **hold)
            rows = [("all", res["all"]), ("all, hold_time 0", run(backend, vg, X, U, hold_time=0.0)["all"]), ("qp (ok)", res.get("ok", np.zeros(0))),
                    ("inactive", res.get("inactive", np.zeros(0))),
                    ("box: fallback", np.concatenate([res_out.get(k, np.zeros(0))
                                                      for k in ("qp_infeasible", "qp_failed")]))]
            for name, t in rows:
                if t.size == 0:
                    continue
                cur = (t.size, np.percentile(t, 50) * 1e6, np.percentile(t, 99) * 1e6, t.max() * 1e6)
                old = stats.get(name)
                stats[name] = cur if old is None else (cur[0], min(old[1], cur[1]), min(old[2], cur[2]),
                                                        min(old[3], cur[3]))
        if backend == "osqp_cached":  # the fallback mix with the one-step fallback (no planner)
            for _ in range(args.repeat):
                res_out = run(backend, vg, Xout, U[:len(Xout)], lookahead_horizon=0.0, hold_time=args.hold_time)
                t = np.concatenate([res_out.get(k, np.zeros(0)) for k in ("qp_infeasible", "qp_failed")])
                cur = (t.size, np.percentile(t, 50) * 1e6, np.percentile(t, 99) * 1e6, t.max() * 1e6)
                old = stats.get("box: fallback one-step")
                stats["box: fallback one-step"] = cur if old is None else (
                    cur[0], min(old[1], cur[1]), min(old[2], cur[2]), min(old[3], cur[3]))
        for name, (size, p50, p99, mx) in stats.items():
            print(f"{backend:<13}{name:<22}{size:>8}{p50:>11.1f}{p99:>11.1f}{mx:>11.1f}  "
                  f"{'yes' if p99 <= 500 else 'NO'}")
            rows_out.append([backend, name, int(size), round(p50, 1), round(p99, 1), round(mx, 1)])
    if args.results:
        from bench.results import write_results

        path = write_results("filter_compute", {"calls": {
            "columns": ["QP path", "mix", "calls", "p50 [µs]", "p99 [µs]", "max [µs]"], "rows": rows_out}},
            notes=f"best of {args.repeat} runs; {args.n} kernel states, {len(Xout)} box states, "
                  f"hold_time {args.hold_time:g} s unless the mix says otherwise")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
