"""hj_reachability vs our march and global, end to end: from the same V_0 to a stable kernel.

    .venv-bench/bin/python bench/hj_stable_kernel.py --start l --json out/stable_l.json
    .venv-bench/bin/python bench/hj_stable_kernel.py --start neural --hj-max-wall 900 --json out/stable_neural.json
    .venv-bench/bin/python bench/hj_stable_kernel.py --start l --threads 1 --json out/stable_l_1.json

Quadcopter (config/quadcopter.yaml for ``--start l``: V_0 = l, the failure margin;
config/quadcopter_neural.yaml for ``--start neural``: V_0 = the signed distance to
``{h < 0}`` of the shipped neural CBF joined with the failure set, the V_0 that
bench/march_vs_global.py builds), on the config's grid (``--shape`` to change it). In one
process, one after the other:

* our march and our global solver with the config's settings, as ``march refine`` runs them
  (their own stopping rules: no leaky cell, ``H_num >= -tol``, over the whole superlevel set), and
  ``march32``: the march with ``precision: float32`` (float32 derivatives and Hamiltonians while
  the active sets are large, then float64 to the same stopping rule);
* hj_reachability with the same grid, dynamics, scheme, RK order and CFL number, uniform time
  steps (its only kind), the viability postprocessor ``min(V, V_0)``, stepped backward in
  chunks of about ``--chunk`` seconds (a whole number of CFL steps) until stable
  (bench_stats.KernelStability): the kernel mask ``{V >= 0}`` is unchanged over
  ``--stable-chunks`` consecutive chunks and, in the last chunk, no kernel cell moved faster
  than ``--tol`` (``max |dV| / chunk``, value units per second, our leak tolerance). It stops
  unstable at ``--hj-max-time`` (simulated seconds) or ``--hj-max-wall`` (wall seconds) and
  says so. ``--hj-update ours`` (default): our alpha in ``partial_max_magnitudes`` and the
  Hamiltonian clamped with ``min(0, H)`` (``backwards_reachable_tube``), the update our global
  solver makes with uniform steps; ``--hj-update hj``: hj's default alpha and no clamp.

Reported per engine: wall time (hj: the ``hj.step`` calls, without the one-off compile,
reported apart; ours: with ``--ours-rounds N``, the median of N runs, half of them before hj's
run and half after it, all listed), Hamiltonians (hj: cells x RK stages x steps), kernel cells, and the kernel
IoU between each pair of engines. ``--threads N`` runs the script again pinned to N CPUs with N
threads for both engines (numba, OpenMP; for N = 1 XLA's single-threaded Eigen), the environment
of bench/hj_reachability_step.py's thread settings. The numba kernels are compiled first (each of our solvers run
to its end on an 11x9x15x9 grid).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

BENCH = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, BENCH)

from bench_stats import KernelStability, fixed_step_hamiltonians, steps_in_chunk, thread_env  # noqa: E402

_CHILD = "MARCH_BENCH_THREADS_CHILD"


def limit_threads(argv: list[str]) -> None:
    """``--threads N``: run this script again, before numba and jax load, pinned to the first N CPUs
    (``sched_setaffinity``) with the environment of :func:`bench_stats.thread_env` (N numba and
    OpenMP threads; for N = 1 also XLA on one thread), as bench/hj_reachability_step.py runs its
    thread settings."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--threads", type=int, default=None)
    n = pre.parse_known_args(argv)[0].threads  # (main's parser reads the option again, and checks the rest)
    if n is None or os.environ.get(_CHILD):
        return
    cpus = sorted(os.sched_getaffinity(0))
    if not 1 <= n <= len(cpus):
        sys.exit(f"--threads: {n} is not a number of CPUs from 1 to the {len(cpus)} this process may use")
    env = thread_env(n)
    env[_CHILD] = str(n)
    os.sched_setaffinity(0, cpus[:n])
    os.execve(sys.executable, [sys.executable, os.path.abspath(__file__)] + argv, env)


if __name__ == "__main__":
    limit_threads(sys.argv[1:])

import hj_reachability_step as hjs  # noqa: E402  (exits 0 with a hint when jax is missing)

import numpy as np  # noqa: E402

from march_ros.cli import kernel_iou  # noqa: E402
from march_ros.problem import RefineProblem  # noqa: E402

hj, jax, jnp = hjs.hj, hjs.jax, hjs.jnp
CONFIGS = {"l": "quadcopter.yaml", "neural": "quadcopter_neural.yaml"}


#: our engines: the solver and its settings beside the config's
OURS = {"march": ("march", {}), "march32": ("march", {"precision": "float32"}), "global": ("global", {})}


def warm_up(problem: RefineProblem, engines) -> None:
    """Compile every numba path: each of our solvers run to its end on an 11x9x15x9 grid, and ``march32``
    for 3 iterations on the problem's grid too (its float32 phase runs on sets of ``FLOAT32_MIN_CELLS``
    and more, which the small grid does not hold)."""
    small = problem.with_overrides(grid_shape=[min(n, m) for n, m in zip(problem.grid.shape, (11, 9, 15, 9))])
    for engine in engines:
        solver, settings = OURS[engine]
        small.with_overrides(solver=solver, **settings).solve()
        if settings.get("precision") == "float32":
            problem.with_overrides(solver=solver, max_iterations=3, **settings).solve()


def run_ours(problem: RefineProblem, v0: np.ndarray, engine: str) -> dict:
    solver, settings = OURS[engine]
    r = problem.with_overrides(solver=solver, **settings).solve(initial_values=v0)
    f32 = sum(s.hamiltonians for s in r.iterations if s.precision == "float32")
    print(f"  {engine:7s} {r.stop_reason:12s} it={len(r.iterations):5d} H={r.hamiltonians:13,d} "
          f"(float32 {f32:,d}) t={r.wall_time:8.2f}s kernel={r.kernel_cells:9d} cert_leaky={r.certificate.leaky_cells}",
          flush=True)
    return {"engine": engine, "stop": r.stop_reason, "iterations": len(r.iterations), "hamiltonians": r.hamiltonians,
            "hamiltonians_float32": f32, "wall_s": round(r.wall_time, 3), "kernel_cells": r.kernel_cells,
            "certificate_leaky": int(r.certificate.leaky_cells), "kernel": r.kernel}


def median_run(runs: list[dict]) -> dict:
    """One engine's result over its rounds: the first run's counts and kernel (every round must give the
    same; else a RuntimeError), ``wall_s`` the median of the rounds' wall times, all of them in
    ``wall_rounds_s``."""
    first = runs[0]
    for r in runs[1:]:
        if (r["hamiltonians"], r["iterations"], r["kernel_cells"]) != (first["hamiltonians"], first["iterations"],
                                                                       first["kernel_cells"]):
            raise RuntimeError(f"{first['engine']}: the rounds disagree ({r} vs {first})")
    out = dict(first)
    out["wall_rounds_s"] = [r["wall_s"] for r in runs]
    out["wall_s"] = round(float(np.median(out["wall_rounds_s"])), 3)
    return out


def run_hj(problem: RefineProblem, v0: np.ndarray, args) -> dict:
    s = problem.settings
    hjs.set_x64(args.hj_dtype == "float64")
    ours_update = args.hj_update == "ours"
    grid = hjs.hj_grid(problem)
    dyn = hjs.HJ_SYSTEMS[problem.dynamics.name](problem.dynamics.params, ours_update)
    v0j = jnp.asarray(v0, dtype=jnp.float64 if args.hj_dtype == "float64" else jnp.float32)
    settings = hjs.hj_settings_for(s.scheme, s.rk_order, s.cfl, clamp=ours_update,
                                   value_postprocessor=lambda t, v: jnp.minimum(v, v0j))
    dt = hjs.hj_dt(dyn, grid, s.cfl)
    # a chunk is a whole number of CFL steps, the last one 5% short: hj lands on the target time in
    # exactly that many steps (float32 time included)
    per_chunk = max(1, round(args.chunk / dt))
    span = (per_chunk - 0.05) * dt
    assert steps_in_chunk(span, dt) == per_chunk
    crit = KernelStability(args.stable_chunks, span, args.tol)
    cells = problem.grid.size

    def chunk(t, v):
        return hj.step(settings, dyn, grid, -t, v, -(t + span), progress_bar=False).block_until_ready()

    c0 = time.perf_counter()
    chunk(0.0, v0j)  # compile (time and target time are traced: one compile for every chunk)
    compile_s = time.perf_counter() - c0
    print(f"  hj     {s.scheme}+RK{s.rk_order} {v0j.dtype} update {args.hj_update}: dt {dt:.5f} s, "
          f"chunks of {per_chunk} steps ({span:.4f} s), compile {compile_s:.1f} s; stable = {crit.describe()}",
          flush=True)
    v, t, steps, wall, history = v0j, 0.0, 0, 0.0, []
    stop = None
    while stop is None:
        c = time.perf_counter()
        nv = chunk(t, v)
        wall += time.perf_counter() - c
        t, steps = t + span, steps + per_chunk
        before, v = np.asarray(v), nv
        stable = crit.update(before, np.asarray(v))
        history.append((round(t, 4), crit.kernel_cells, crit.max_rate))
        if len(history) % 10 == 0 or stable:
            print(f"    t={t:6.2f} s steps {steps:6d} kernel {crit.kernel_cells:8d} max|dV|/dt {crit.max_rate:.2e} "
                  f"unchanged {crit.unchanged:3d} wall {wall:7.1f} s", flush=True)
        if stable:
            stop = "empty_kernel" if crit.empty else "stable"
        elif t >= args.hj_max_time - 1e-9:
            stop = "max_time"
        elif wall >= args.hj_max_wall:
            stop = "max_wall"
    kernel = np.asarray(v) >= 0
    hjs.set_x64(False)
    return {"engine": "hj", "stop": stop, "steps": steps, "t_final": round(t, 4), "dt": dt, "steps_per_chunk": per_chunk,
            "hamiltonians": fixed_step_hamiltonians(cells, s.rk_order, steps), "wall_s": round(wall, 3),
            "compile_s": round(compile_s, 2), "kernel_cells": int(kernel.sum()), "dtype": str(v0j.dtype),
            "update": args.hj_update, "final_max_rate": crit.max_rate, "unchanged_chunks": crit.unchanged,
            "criterion": crit.describe(), "history": history, "kernel": kernel.reshape(problem.grid.shape)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--start", choices=("l", "neural", "both"), default="l")
    ap.add_argument("--shape", default=None, help="grid shape, e.g. 31,25,41,25 (default: the config's)")
    ap.add_argument("--time-step", choices=("uniform", "local"), default=None,
                    help="our solvers' solver.time_step (default: the config's; hj has uniform steps only)")
    ap.add_argument("--engines", default="march,global,hj", help="comma-separated subset of march,march32,global,hj")
    ap.add_argument("--chunk", type=float, default=0.1,
                    help="hj: simulated seconds per chunk (rounded to a whole number of CFL steps)")
    ap.add_argument("--stable-chunks", type=int, default=5, help="hj: consecutive chunks with an unchanged kernel")
    ap.add_argument("--tol", type=float, default=1e-3,
                    help="hj: max |dV|/dt over the kernel in the last chunk (negative: mask only)")
    ap.add_argument("--hj-dtype", choices=("float32", "float64"), default="float32")
    ap.add_argument("--hj-update", choices=("ours", "hj"), default="ours")
    ap.add_argument("--hj-max-time", type=float, default=60.0, help="hj: cap in simulated seconds")
    ap.add_argument("--hj-max-wall", type=float, default=1800.0, help="hj: cap in wall seconds")
    ap.add_argument("--ours-rounds", type=int, default=1,
                    help="runs of each of our engines, half of them (rounded up) before hj and the rest after it; "
                         "the wall time reported is their median (our runs take seconds, hj minutes: the median "
                         "of runs on both sides of hj's is less at the mercy of the machine's speed at one moment)")
    ap.add_argument("--threads", type=int, default=None,
                    help="run both engines on this many CPUs and threads (default: all, numba's and XLA's defaults)")
    ap.add_argument("--json", help="write the results (without the kernels) to this JSON file")
    ap.add_argument("--kernels-out", help="write every engine's kernel mask to this .npz (keys START_ENGINE)")
    args = ap.parse_args()
    if args.tol is not None and args.tol < 0:
        args.tol = None
    engines = [e for e in args.engines.split(",") if e]
    unknown = [e for e in engines if e != "hj" and e not in OURS]
    if unknown:
        ap.error(f"--engines: unknown {unknown}; choose from {sorted(OURS) + ['hj']}")
    if args.ours_rounds < 1:
        ap.error("--ours-rounds: at least 1")
    from bench.results import git_commit

    commit, dirty = git_commit()  # dirty: the files that decide the figures differ from the commit
    import numba

    print(f"jax {jax.__version__}, hj_reachability {hj.__version__}, numba threads {numba.get_num_threads()}, "
          f"CPUs {sorted(os.sched_getaffinity(0))}, XLA_FLAGS {os.environ.get('XLA_FLAGS', '')!r}, "
          f"load average {os.getloadavg()[0]:.2f}, "
          f"commit {commit}{' (work tree modified)' if dirty else ''}", flush=True)
    out, kernels = [], {}
    for start in (("l", "neural") if args.start == "both" else (args.start,)):
        problem = RefineProblem.from_file(os.path.join(hjs.ROOT, "config", CONFIGS[start]))
        if args.shape:
            problem = problem.with_overrides(grid_shape=[int(n) for n in args.shape.split(",")])
        if args.time_step:
            problem = problem.with_overrides(time_step=args.time_step)
        shape = "x".join(map(str, problem.grid.shape))
        s = problem.settings
        print(f"from {start} ({CONFIGS[start]}), {shape}: {s.scheme}+RK{s.rk_order}, cfl {s.cfl}, "
              f"time_step {s.time_step}, dissipation {s.dissipation}, tol {s.tol}", flush=True)
        load0 = os.getloadavg()[0]
        v0 = problem.initial_values()
        warm_up(problem, [e for e in engines if e != "hj"])
        ours = [e for e in engines if e != "hj"]
        runs = {e: [] for e in ours}
        # our rounds before hj's run (rounded up), the rest after it
        before = (args.ours_rounds + 1) // 2 if "hj" in engines else args.ours_rounds
        hj_run = None
        for k in range(args.ours_rounds):
            if k == before:
                hj_run = run_hj(problem, v0, args)
            for e in ours:
                runs[e].append(run_ours(problem, v0, e))
        if "hj" in engines and hj_run is None:  # one round only, or none after hj's
            hj_run = run_hj(problem, v0, args)
        res = {e: (hj_run if e == "hj" else median_run(runs[e])) for e in engines}
        kernels.update({f"{start}_{e}": r["kernel"] for e, r in res.items()})
        ious = {}
        names = list(res)
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                ka, kb = res[a]["kernel"], res[b]["kernel"]
                ious[f"{a}/{b}"] = {"iou": round(kernel_iou(ka, kb), 5), f"only_{a}": int((ka & ~kb).sum()),
                                    f"only_{b}": int((kb & ~ka).sum())}
                print(f"  IoU {a}/{b} {ious[f'{a}/{b}']['iou']:.5f} (only {a}: {ious[f'{a}/{b}'][f'only_{a}']}, "
                      f"only {b}: {ious[f'{a}/{b}'][f'only_{b}']})", flush=True)
        row = {"start": start, "config": CONFIGS[start], "shape": shape, "cells": problem.grid.size,
               "v0_kernel_cells": int((v0 >= 0).sum()), "settings": s.to_dict(),
               "engines": {e: {k: v for k, v in r.items() if k != "kernel"} for e, r in res.items()},
               "iou": ious, "load_average_start": load0, "load_average_end": os.getloadavg()[0]}
        out.append(row)
    print()
    print("| start | grid | engine | stop | wall s | Hamiltonians | kernel cells |")
    print("|---|---|---|---|---|---|---|")
    for row in out:
        for e, r in row["engines"].items():
            print(f"| {row['start']} | {row['shape']} | {e} | {r['stop']} | {r['wall_s']:.1f} "
                  f"| {r['hamiltonians']:,d} | {r['kernel_cells']:,d} |")
    for row in out:
        print(f"{row['start']}: " + ", ".join(f"IoU {k} {v['iou']:.5f}" for k, v in row["iou"].items()))
    if args.kernels_out:
        np.savez_compressed(args.kernels_out, **kernels)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"rows": out, "commit": commit, "dirty": dirty, "argv": sys.argv[1:], "jax": jax.__version__,
                       "hj_reachability": hj.__version__, "numba_threads": numba.get_num_threads(),
                       "cpus": sorted(os.sched_getaffinity(0)), "threads": args.threads,
                       "xla_flags": os.environ.get("XLA_FLAGS", "")}, fh, indent=1)


if __name__ == "__main__":
    main()
