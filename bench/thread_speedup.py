"""What the second core gives the Hamiltonian kernel, over time: serial and threaded calls alternated.

    .venv/bin/python bench/thread_speedup.py                  # 40 s: the series (every 20th pair) and the summary
    .venv/bin/python bench/thread_speedup.py --results        # also write bench/results/thread_speedup.json

On the quadcopter 31x25x41x25 (config/quadcopter.yaml, V_0 = l), the Hamiltonian evaluator (WENO5, local
LF, the dynamics table: the march's kernel) is called on the cells of ``{|V_0| < --band}`` (sorted, at
most ``--cells`` of them) in its serial and its threaded build alternately, one pair after another, for
``--seconds``. Each call's time per cell is kept. The summary gives the quartiles of ns per cell of each
build and of the per-pair speed-up (serial / threaded), and the share of pairs whose speed-up is below
``--slow`` (the threaded call then gained little from the second core). A machine whose second core is
shared with other work shows it here: the serial time stays while the threaded time moves between
levels within seconds, so a threaded run of a few seconds (a march) samples one level and a run of
minutes (hj_reachability's) their mix. Times are measured, never asserted.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from march_ros.hamiltonian import HamiltonianEvaluator  # noqa: E402
from march_ros.problem import RefineProblem  # noqa: E402


def quartiles(x: np.ndarray) -> list[float]:
    """min, 25 %, median, 75 %, max."""
    return [float(v) for v in np.percentile(x, [0, 25, 50, 75, 100])]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=40.0, help="length of the series")
    ap.add_argument("--band", type=float, default=1.0, help="the cells of {|V_0| < band}")
    ap.add_argument("--cells", type=int, default=200_000, help="at most this many of them (the first ones)")
    ap.add_argument("--slow", type=float, default=1.5, help="a pair with a speed-up below this counts as slow")
    ap.add_argument("--results", action="store_true", help="write bench/results/thread_speedup.json")
    args = ap.parse_args()
    from bench.results import run_start, write_results

    start = run_start()
    p = RefineProblem.from_file(os.path.join(ROOT, "config", "quadcopter.yaml"))
    v = np.ascontiguousarray(p.initial_values().reshape(-1))
    cells = np.flatnonzero(np.abs(v) < args.band)[:args.cells].astype(np.int64)
    ev = HamiltonianEvaluator(p.grid, p.dynamics, p.settings.scheme, dissipation="llf")
    for threaded in (False, True):  # compile, fill the table
        ev.evaluate(v, cells, threaded=threaded)
    print(f"quadcopter {'x'.join(map(str, p.grid.shape))}, {cells.size:,d} cells of |V_0| < {args.band}, "
          f"{args.seconds:.0f} s of alternating serial and threaded calls", flush=True)
    t0 = time.perf_counter()
    rows = []
    while time.perf_counter() - t0 < args.seconds:
        a = time.perf_counter()
        ev.evaluate(v, cells, threaded=False)
        b = time.perf_counter()
        ev.evaluate(v, cells, threaded=True)
        c = time.perf_counter()
        rows.append((a - t0, 1e9 * (b - a) / cells.size, 1e9 * (c - b) / cells.size))
    series = np.array(rows)
    for r in series[::20]:
        print(f"  {r[0]:6.1f} s  serial {r[1]:6.1f}  threaded {r[2]:6.1f} ns/cell  speed-up {r[1] / r[2]:4.2f}")
    speedup = series[:, 1] / series[:, 2]
    table = [[name] + [round(q, 2 if name == "speed-up" else 1) for q in quartiles(x)]
             for name, x in (("serial ns/cell", series[:, 1]), ("threaded ns/cell", series[:, 2]),
                             ("speed-up", speedup))]
    slow = float(np.mean(speedup < args.slow))
    print("\n| | min | 25 % | median | 75 % | max |\n|---|---|---|---|---|---|")
    for row in table:
        print("| " + " | ".join(str(x) for x in row) + " |")
    print(f"\n{series.shape[0]} pairs; speed-up below {args.slow}: {100 * slow:.0f} % of them")
    if args.results:
        path = write_results("thread_speedup", {"quartiles": {
            "columns": ["", "min", "25 %", "median", "75 %", "max"], "rows": table}}, start=start,
            extra={"series": [[round(x, 2) for x in r] for r in series.tolist()]}, notes=f"quadcopter 31x25x41x25 (config/quadcopter.yaml, V_0 = l), {cells.size:,d} cells of "
                  f"|V_0| < {args.band}, {series.shape[0]} pairs of serial and threaded calls over "
                  f"{args.seconds:.0f} s; speed-up below {args.slow} in {100 * slow:.0f} % of the pairs")
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
