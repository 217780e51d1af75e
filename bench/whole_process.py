"""Whole-process wall time of one ``march refine``: this tree against another commit, side by side.

    .venv/bin/python bench/whole_process.py --before 57fd818                      # neural 75x41x75x41, 2 rounds
    .venv/bin/python bench/whole_process.py --before 57fd818 --rounds 3 --results whole_process_neural_75
    .venv/bin/python bench/whole_process.py --before main --config config/quadcopter.yaml --grid 31,25,41,25

The other commit's files are extracted with ``git archive`` into a temporary folder. Both trees run
with this interpreter (``sys.executable``), each from its own folder with ``PYTHONPATH`` set to it, so
each imports its own ``march_ros``. Each tree first refines ``--warm-grid`` (default: the same grid)
once, which compiles its numba caches; those runs are not timed. Then every round runs the command in both trees, the order
alternating from round to round. A run's wall time is the whole process (imports, the initial values,
the solve, the certificate, writing the file), from the start of the subprocess to its exit; its peak
RSS comes from ``os.wait4``. The march's own wall time, its Hamiltonians and the kernel come from the
run's ``--json`` summary, and the benchmark fails when the two trees disagree on the Hamiltonians, the
kernel or the certificate: the comparison is of the same computation. The ratio is before / this tree,
the median of the per-round ratios and the ratio of the minima. Times are measured, never asserted.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.results import run_start, write_results  # noqa: E402


def extract(commit: str, into: Path) -> Path:
    """The files of ``commit`` under ``into`` (``git archive``); returns the folder."""
    into.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "archive", "--format=tar", commit], cwd=ROOT, capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    return into


def refine(tree: Path, config: str, grid: str, out: Path) -> dict:
    """One ``march refine --json`` in ``tree``: wall time [s], peak RSS [MB] and the summary's fields."""
    cmd = [sys.executable, "-m", "march_ros.cli", "refine", "--config", config, "--grid", grid, "--json",
           "--out", str(out)]
    env = dict(os.environ, PYTHONPATH=str(tree))
    with tempfile.TemporaryFile() as so, tempfile.TemporaryFile() as se:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=tree, env=env, stdout=so, stderr=se)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        code = os.waitstatus_to_exitcode(status)
        so.seek(0)
        se.seek(0)
        text, err = so.read().decode(), se.read().decode()
    if code != 0:
        raise SystemExit(f"{tree}: march refine exited {code}:\n{err[-2000:]}")
    summary = json.loads(text[text.index("{"):text.rindex("}") + 1])
    return {"wall": wall, "rss_mb": usage.ru_maxrss / 1024.0, "march_wall": float(summary["wall_time"]),
            "hamiltonians": int(summary["hamiltonians"]), "kernel_cells": int(summary["kernel_cells"]),
            "iterations": int(summary["iterations"]), "certified": bool(summary.get("certified"))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--before", required=True, help="the commit to compare with (e.g. 57fd818, main)")
    ap.add_argument("--config", default="config/quadcopter_neural.yaml")
    ap.add_argument("--grid", default="75,41,75,41")
    ap.add_argument("--warm-grid", default=None, help="grid of the untimed first run of each tree, which compiles "
                    "its numba caches (default: --grid, so that the timed runs find every cache and file warm)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--results", nargs="?", const="whole_process", metavar="NAME",
                    help="write bench/results/NAME.json (default NAME: whole_process)")
    args = ap.parse_args(argv)
    start = run_start()
    work = Path(tempfile.mkdtemp(prefix="march_whole_process_"))
    trees = {"before": extract(args.before, work / "before"), "this": ROOT}
    for name, tree in trees.items():
        refine(tree, args.config, args.warm_grid or args.grid, work / f"warm_{name}.npz")
        print(f"warmed {name} ({tree})", flush=True)
    runs: dict[str, list[dict]] = {"before": [], "this": []}
    for r in range(args.rounds):
        order = ["before", "this"] if r % 2 == 0 else ["this", "before"]
        for name in order:
            res = refine(trees[name], args.config, args.grid, work / f"{name}_{r}.npz")
            res["round"] = r
            res["load_average"] = round(os.getloadavg()[0], 2)
            runs[name].append(res)
            print(f"round {r} {name:>6}: {res['wall']:.1f} s whole process, march {res['march_wall']:.1f} s, "
                  f"{res['hamiltonians']:,} H, kernel {res['kernel_cells']:,}, peak RSS {res['rss_mb']:.0f} MB, "
                  f"load {res['load_average']}", flush=True)
    ref = runs["this"][0]
    for res in runs["before"] + runs["this"]:
        same = (res["hamiltonians"], res["kernel_cells"], res["certified"]) == \
            (ref["hamiltonians"], ref["kernel_cells"], ref["certified"])
        if not same:
            raise SystemExit(f"the trees computed different results: {res} against {ref}")
    ratios = [b["wall"] / t["wall"] for b, t in zip(runs["before"], runs["this"])]
    march_ratios = [b["march_wall"] / t["march_wall"] for b, t in zip(runs["before"], runs["this"])]
    best = {k: min(x["wall"] for x in v) for k, v in runs.items()}
    best_march = {k: min(x["march_wall"] for x in v) for k, v in runs.items()}
    print(f"before / this, whole process: median of rounds {statistics.median(ratios):.2f}, ratio of minima "
          f"{best['before'] / best['this']:.2f}; march alone {statistics.median(march_ratios):.2f} "
          f"({best_march['before'] / best_march['this']:.2f})")
    if args.results:
        label = f"this tree ({start['commit']}{' with local changes' if start['dirty'] else ''})"
        rows = []
        for name, title in (("before", args.before), ("this", label)):
            v = runs[name]
            rows.append([title, ", ".join(f"{x['wall']:.1f}" for x in v), round(best[name], 1),
                         ", ".join(f"{x['march_wall']:.1f}" for x in v), round(best_march[name], 1),
                         round(max(x["rss_mb"] for x in v)), f"{ref['hamiltonians']:,}", f"{ref['kernel_cells']:,}"])
        rows.append(["before / this", ", ".join(f"{x:.2f}" for x in ratios), round(best["before"] / best["this"], 2),
                     ", ".join(f"{x:.2f}" for x in march_ratios), round(best_march["before"] / best_march["this"], 2),
                     "", "", ""])
        path = write_results(args.results, {"runs": {
            "columns": ["code", "whole process per round [s]", "whole process, minimum [s]", "march per round [s]",
                        "march, minimum [s]", "peak RSS [MB]", "Hamiltonians", "kernel cells"],
            "rows": rows}}, start=start, extra={"runs": runs},
            notes=f"march refine --config {args.config} --grid {args.grid}, {args.rounds} rounds, the two trees "
                  f"alternating (first in round 0: before); both certified, the same Hamiltonians and kernel")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
