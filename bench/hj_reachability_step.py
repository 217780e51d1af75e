"""hj_reachability (JAX) vs our engine: time per full-grid time step, same grid, one process.

    make bench-hj                                   # separate .venv-bench (requirements-bench.txt), then this
    .venv-bench/bin/python bench/hj_reachability_step.py [--quick] [--x64] [--threads 1,2] [--rounds 5] [--json F]
    .venv-bench/bin/python bench/hj_reachability_step.py --x64 --problems quad --rounds 9   # the 4-D grid only

For cruise 75x75 and 201x201 and quadcopter 31x25x41x25 (config/cruise.yaml,
config/quadcopter.yaml: same lo/hi/shape/periodic axes, same parameters, linear
extrapolation past non-periodic edges and no restriction of the controls there (our
``grid_edges: continue``), CFL 0.75), three settings at equal order:

* ``very_high``: hj_reachability WENO5 + TVD-RK3 vs our ``weno5`` + RK3;
* ``weno5_rk1``: hj WENO5 + TVD-RK1 (a custom ``hj.SolverSettings``) vs our ``weno5`` + RK1,
  the setting of config/quadcopter*.yaml;
* ``low``: hj_reachability first order + TVD-RK1 vs our ``first`` + RK1.

Each thread setting (``--threads``, default ``1,2``) runs in its own process (this script
re-invokes itself with ``--child N``): the process is pinned to N CPUs
(``sched_setaffinity``), ``NUMBA_NUM_THREADS=N``, and for N = 1
``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false``. Inside a process, every round times
both engines on the same grid, one after the other, in an order that rotates from round to
round: our global solver for N+1 iterations (per-step time = mean wall time of iterations 2
to N+1: every cell, every RK stage, the solver's own bookkeeping; the first iteration fills
the dynamics table and is dropped), and one ``hj.step`` call over exactly N CFL steps per
hj dtype (jit compiled and run once before the rounds, ``block_until_ready``; per-step
time = call time / N). Reported per hj dtype: the median over rounds of the per-round
ratio ours/hj, and the ratio of the minima over rounds (bench/bench_stats.py). hj runs in
float32 (its default) and, with ``--x64``, also in float64; our engine is float64 only, so
the float32 rows compare hj float32 with our float64. Per-Hamiltonian time = step time /
(cells x RK stages) for both.

The hj dynamics classes below are the control-affine equivalents of
march_ros/systems/cruise.py and quadcopter.py; by default their
``partial_max_magnitudes`` is our per-cell alpha (``max_u |x_i'|``) and the Hamiltonian is
clamped with ``min(0, H)``, so both engines compute the same update: the script prints
max |V_hj - V_ours| after one step as a check. Our solver runs with uniform steps and
``llf``, the update hj_reachability makes.

bench/hj_stable_kernel.py runs both engines to a stable kernel (end to end).

``--kernel-run``: hj_reachability's ``low`` setting run to a stable kernel from
``l`` on quadcopter 31x25x41x25 (viability: ``value_postprocessor`` =
``min(V, l)``, hj's default dissipation), printing the kernel cell count.

Without jax / hj_reachability installed it prints how to get them and exits 0.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

try:
    import jax
    import jax.numpy as jnp
    import hj_reachability as hj
except ImportError as exc:  # a benchmark extra, not a dependency
    print(f"hj_reachability benchmark skipped: {exc}.\n"
          "jax and hj_reachability are not installed in this interpreter. Run `make bench-hj`\n"
          "(creates .venv-bench from requirements.txt + requirements-bench.txt), or\n"
          "`pip install -r requirements-bench.txt` into a separate venv.")
    sys.exit(0)

import numpy as np  # noqa: E402

from bench_stats import ratio_summary, thread_env  # noqa: E402
from march_ros.problem import RefineProblem  # noqa: E402
from march_ros.solvers.global_solver import GlobalReachability  # noqa: E402

SETTINGS = {  # setting -> (our scheme, our rk order, RK stages)
    "very_high": ("weno5", 3, 3),
    "weno5_rk1": ("weno5", 1, 1),
    "low": ("first", 1, 1),
}


# ---- hj_reachability equivalents of march_ros/systems/*.py -----------------
class _MarchAlpha:
    """``partial_max_magnitudes`` = our alpha: ``|f_i + g_i c| + |g_i| r`` (c, r: control box
    centre, half-width). hj's default, ``|f_i| + |g_i| max|u|``, is larger where the box is
    not centred on 0 (the quadcopter's thrusts), which gives a smaller time step."""

    march_alpha = True

    def partial_max_magnitudes(self, state, time, value, grad_value_box):
        if not self.march_alpha:
            return super().partial_max_magnitudes(state, time, value, grad_value_box)
        lo, hi = self.control_space.lo, self.control_space.hi
        f = self.open_loop_dynamics(state, time)
        g = self.control_jacobian(state, time)
        return jnp.abs(f + g @ ((lo + hi) / 2)) + jnp.abs(g) @ ((hi - lo) / 2)


class HJCruise(_MarchAlpha, hj.ControlAndDisturbanceAffineDynamics):
    """march_ros.systems.cruise.Cruise: v' = u / m, r' = -v, |u| <= u_max."""

    def __init__(self, params: dict, march_alpha: bool = True):
        self.mass = params["mass"]
        self.march_alpha = march_alpha
        u = params["u_max"]
        super().__init__("max", "min", hj.sets.Box(jnp.array([-u]), jnp.array([u])),
                         hj.sets.Box(jnp.zeros(1), jnp.zeros(1)))

    def open_loop_dynamics(self, state, time):
        v = state[0]
        return jnp.array([0.0 * v, -v])

    def control_jacobian(self, state, time):
        return jnp.array([[1.0 / self.mass], [0.0]])

    def disturbance_jacobian(self, state, time):
        return jnp.zeros((2, 1))


class HJQuadcopter(_MarchAlpha, hj.ControlAndDisturbanceAffineDynamics):
    """march_ros.systems.quadcopter.Quadcopter, state (z, v_z, phi, omega), thrusts T1, T2."""

    def __init__(self, params: dict, march_alpha: bool = True):
        self.p = dict(params)
        self.march_alpha = march_alpha
        lo, hi = params["T_min"], params["T_max"]
        super().__init__("max", "min", hj.sets.Box(jnp.array([lo, lo]), jnp.array([hi, hi])),
                         hj.sets.Box(jnp.zeros(1), jnp.zeros(1)))

    def open_loop_dynamics(self, state, time):
        p = self.p
        vz, om = state[1], state[3]
        return jnp.array([vz, -p["Cd_v"] / p["mass"] * vz - p["gravity"], om, -p["Cd_phi"] / p["Iyy"] * om])

    def control_jacobian(self, state, time):
        p = self.p
        c = jnp.cos(state[2]) / p["mass"]
        a = p["arm"] / p["Iyy"]
        zero = 0.0 * c
        return jnp.array([[zero, zero], [c, c], [zero, zero], [zero - a, zero + a]])

    def disturbance_jacobian(self, state, time):
        return jnp.zeros((4, 1))


HJ_SYSTEMS = {"cruise": HJCruise, "quadcopter": HJQuadcopter}


def hj_grid(problem: RefineProblem) -> "hj.Grid":
    g = problem.grid
    bcs = tuple(hj.boundary_conditions.periodic if p else hj.boundary_conditions.extrapolate for p in g.periodic)
    if problem.settings.boundary != "linear":
        raise SystemExit("this bench maps boundary 'linear' only")
    return hj.Grid.from_lattice_parameters_and_boundary_conditions(
        hj.sets.Box(jnp.array(g.lo), jnp.array(g.hi)), tuple(g.shape), boundary_conditions=bcs)


def hj_dt(dyn, grid, cfl: float) -> float:
    """hj's own CFL step: CFL / max_x sum_i alpha_i(x) / h_i (alpha depends on x only here)."""
    alpha = hj.utils.multivmap(lambda s: dyn.partial_max_magnitudes(s, 0.0, 0.0, None),
                               np.arange(grid.ndim))(grid.states)
    return float(cfl / jnp.max(jnp.sum(alpha / jnp.array(grid.spacings), -1)))




def hj_settings(accuracy: str, cfl: float, clamp: bool = True, value_postprocessor=None):
    """hj.SolverSettings of a setting of :data:`SETTINGS` (``weno5_rk1``: WENO5 + TVD-RK1, built by
    hand; the others: ``with_accuracy``)."""
    kw = {"CFL_number": cfl}
    if clamp:
        kw["hamiltonian_postprocessor"] = hj.solver.backwards_reachable_tube  # V += dt min(0, H_num)
    if value_postprocessor is not None:
        kw["value_postprocessor"] = value_postprocessor
    if accuracy == "weno5_rk1":
        return hj.SolverSettings(upwind_scheme=hj.finite_differences.upwind_first.WENO5,
                                 time_integrator=hj.time_integration.first_order_total_variation_diminishing_runge_kutta,
                                 **kw)
    return hj.SolverSettings.with_accuracy(accuracy, **kw)


def hj_settings_for(scheme: str, rk: int, cfl: float, clamp: bool = True, value_postprocessor=None):
    """hj.SolverSettings with our scheme name and RK order (bench/hj_stable_kernel.py)."""
    up = {"first": hj.finite_differences.upwind_first.first_order, "eno2": hj.finite_differences.upwind_first.ENO2,
          "weno3": hj.finite_differences.upwind_first.WENO3, "weno5": hj.finite_differences.upwind_first.WENO5}
    ti = {1: hj.time_integration.first_order_total_variation_diminishing_runge_kutta,
          2: hj.time_integration.second_order_total_variation_diminishing_runge_kutta,
          3: hj.time_integration.third_order_total_variation_diminishing_runge_kutta}
    kw = {"CFL_number": cfl}
    if clamp:
        kw["hamiltonian_postprocessor"] = hj.solver.backwards_reachable_tube
    if value_postprocessor is not None:
        kw["value_postprocessor"] = value_postprocessor
    return hj.SolverSettings(upwind_scheme=up[scheme], time_integrator=ti[rk], **kw)


def set_x64(on: bool) -> None:
    jax.config.update("jax_enable_x64", bool(on))


class HJStepper:
    """hj.step over exactly ``nsteps`` CFL steps from v0 in one dtype (compiled and warmed up here)."""

    def __init__(self, problem, accuracy, nsteps, v0_np, x64: bool):
        self.x64 = x64
        set_x64(x64)
        self.grid = hj_grid(problem)
        self.dyn = HJ_SYSTEMS[problem.dynamics.name](problem.dynamics.params, True)
        self.settings = hj_settings(accuracy, problem.settings.cfl)
        self.v0 = jnp.asarray(v0_np, dtype=jnp.float64 if x64 else jnp.float32)
        self.dtype = str(self.v0.dtype)
        self.dt = hj_dt(self.dyn, self.grid, problem.settings.cfl)
        self.nsteps = nsteps
        self.target = -(nsteps - 0.5) * self.dt  # exactly nsteps sub-steps (the last one half long)
        t = time.perf_counter()
        self._call()
        self.compile_s = time.perf_counter() - t
        self._call()  # warm
        one = jax.jit(lambda g, v: self.settings.time_integrator(self.settings, self.dyn, g, 0.0, v, -1e6))
        t1, v1 = one(self.grid, self.v0)
        self.dt_one = -float(t1)
        self.values_1 = np.asarray(v1, dtype=np.float64)

    def _call(self):
        return hj.step(self.settings, self.dyn, self.grid, 0.0, self.v0, self.target,
                       progress_bar=False).block_until_ready()

    def time_step(self) -> float:
        """Seconds per step of one call."""
        set_x64(self.x64)
        t = time.perf_counter()
        self._call()
        return (time.perf_counter() - t) / self.nsteps


class OurStepper:
    """Our global solver on every cell for nsteps + 1 iterations; seconds per step from iterations 2.."""

    def __init__(self, problem, nsteps):
        self.problem, self.nsteps = problem, nsteps
        s = problem.settings
        self.v0 = problem.initial_values()
        GlobalReachability(problem.grid, problem.dynamics, _with(s, max_iterations=2)).run(self.v0)  # warm-up
        one = GlobalReachability(problem.grid, problem.dynamics, _with(s, max_iterations=1)).run(self.v0)
        self.values_1 = np.asarray(one.values, dtype=np.float64)
        self.dt = float(one.iterations[0].dt)
        self.h_per_step = int(one.iterations[0].hamiltonians)

    def time_step(self) -> float:
        s = self.problem.settings
        res = GlobalReachability(self.problem.grid, self.problem.dynamics,
                                 _with(s, max_iterations=self.nsteps + 1)).run(self.v0)
        it = res.iterations[1:]
        if len(it) != self.nsteps:
            raise RuntimeError(f"our solver stopped after {len(res.iterations)} iterations ({res.stop_reason})")
        return float(sum(st.wall_time for st in it)) / len(it)


def _with(settings, **kw):
    from dataclasses import replace

    return replace(settings, **kw)


def load(config: str, shape) -> RefineProblem:
    # hj_reachability steps every cell with one dt and local Lax-Friedrichs, so ours does the same here; it
    # reads the values continued past a non-periodic edge and does not restrict the controls there, so
    # ours runs with grid_edges: continue (the default stay_in lowers edge cells that only hold by leaving)
    return RefineProblem.from_file(os.path.join(ROOT, "config", config)).with_overrides(
        grid_shape=shape, time_step="uniform", dissipation="llf", grid_edges="continue")


def bench_setting(name, problem, acc, nsteps, rounds, precisions, threads):
    """Both engines on one problem and setting, interleaved over ``rounds`` rounds; one row per hj dtype."""
    scheme, rk, stages = SETTINGS[acc]
    prob = problem.with_overrides(scheme=scheme, rk_order=rk)
    cells = prob.grid.size
    ours = OurStepper(prob, nsteps)
    hjs = [HJStepper(prob, acc, nsteps, ours.v0, x64) for x64 in precisions]
    engines = [("ours", ours)] + [(h.dtype, h) for h in hjs]
    times = {k: [] for k, _ in engines}
    for r in range(rounds):
        for k, eng in engines[r % len(engines):] + engines[:r % len(engines)]:  # the order rotates
            times[k].append(eng.time_step())
    rows = []
    for h in hjs:
        summ = ratio_summary(times["ours"], times[h.dtype])
        dv = float(np.max(np.abs(h.values_1 - ours.values_1.reshape(h.values_1.shape))))
        row = {"problem": name, "cells": cells, "setting": acc, "ours": f"{scheme}+RK{rk}", "threads": threads,
               "hj_dtype": h.dtype, "ours_dtype": "float64", "steps_per_round": nsteps,
               "hj_step_s": summ["theirs_median"], "hj_step_s_min": summ["theirs_min"],
               "our_step_s": summ["ours_median"], "our_step_s_min": summ["ours_min"],
               "ours_over_hj_median_of_ratios": summ["median_of_ratios"],
               "ours_over_hj_ratio_of_minima": summ["ratio_of_minima"], "rounds": summ["rounds"],
               "hj_times_s": times[h.dtype], "our_times_s": times["ours"],
               "hj_compile_s": round(h.compile_s, 2),
               "hj_us_per_h": 1e6 * summ["theirs_median"] / (cells * stages),
               "our_us_per_h": 1e6 * summ["ours_median"] / ours.h_per_step,
               "our_h_per_step": ours.h_per_step, "dt_hj": h.dt, "dt_ours": ours.dt,
               "max_abs_dV_one_step": dv}
        rows.append(row)
        print(f"  {acc:9s} threads {threads} hj[{h.dtype}] {row['hj_step_s'] * 1e3:9.3f} ms/step "
              f"(compile {h.compile_s:.1f} s)  ours {row['our_step_s'] * 1e3:9.3f} ms/step  "
              f"ours/hj median {row['ours_over_hj_median_of_ratios']:.2f} minima "
              f"{row['ours_over_hj_ratio_of_minima']:.2f}  max|dV| 1 step {dv:.2e}", flush=True)
    set_x64(False)
    return rows


def kernel_run(shape, accuracy="low", chunk=0.1, t_max=10.0, stable_for=1.0, march_alpha=False):
    """hj_reachability to a stable kernel from l (viability: V = min(V, l)), hj's default
    dissipation (march_alpha False) and no Hamiltonian clamp."""
    set_x64(False)
    problem = load("quadcopter.yaml", shape)
    grid = hj_grid(problem)
    dyn = HJQuadcopter(problem.dynamics.params, march_alpha)
    l = jnp.asarray(problem.initial_values(), dtype=jnp.float32)
    settings = hj_settings(accuracy, problem.settings.cfl, clamp=False,
                           value_postprocessor=lambda t, v: jnp.minimum(v, l))
    dt = hj_dt(dyn, grid, problem.settings.cfl)
    v = l
    t, last_change, last = 0.0, 0.0, int(jnp.sum(l >= 0))
    history = [(0.0, last)]
    wall = time.perf_counter()
    print(f"  kernel run {accuracy} {'x'.join(map(str, shape))}, alpha {'march' if march_alpha else 'hj default'}: "
          f"dt {dt:.5f}, kernel(l) {last}", flush=True)
    while t < t_max - 1e-9:
        v = hj.step(settings, dyn, grid, -t, v, -(t + chunk), progress_bar=False).block_until_ready()
        t += chunk
        k = int(jnp.sum(v >= 0))
        history.append((round(t, 4), k))
        if k != last:
            last_change, last = t, k
        print(f"    t={t:5.2f} s kernel {k:7d}  wall {time.perf_counter() - wall:6.1f} s", flush=True)
        if k == 0 or t - last_change >= stable_for - 1e-9:
            break
    return {"shape": list(shape), "accuracy": accuracy, "dt": dt, "t_final": round(t, 4), "kernel": last,
            "cells": problem.grid.size, "wall_s": round(time.perf_counter() - wall, 1),
            "stable": last > 0 and t - last_change >= stable_for - 1e-9,
            "history": history, "alpha": "march" if march_alpha else "hj default"}


#: --problems key -> (name, config, grid shape, steps per round)
PROBLEMS = {"cruise75": ("cruise 75x75", "cruise.yaml", [75, 75], 20),
            "cruise201": ("cruise 201x201", "cruise.yaml", [201, 201], 10),
            "quad": ("quadcopter 31x25x41x25", "quadcopter.yaml", [31, 25, 41, 25], 3)}


def selected_problems(args) -> list[str]:
    if args.problems:
        return [k for k in args.problems.split(",") if k]
    if args.quick:
        return ["cruise75"]
    return ["cruise75", "cruise201"] + ([] if args.no_quad else ["quad"])


def child(args) -> dict:
    import numba

    n = args.child
    print(f"[threads {n}] jax {jax.__version__} ({jax.devices()[0].platform}), hj_reachability {hj.__version__}, "
          f"numba threads {numba.get_num_threads()}, CPUs {sorted(os.sched_getaffinity(0))}, "
          f"XLA_FLAGS {os.environ.get('XLA_FLAGS', '')!r}, load average {os.getloadavg()[0]:.2f}", flush=True)
    precisions = (False, True) if args.x64 else (False,)
    problems = [PROBLEMS[k] for k in selected_problems(args)]
    settings = [s for s in args.settings.split(",") if s]
    load0 = os.getloadavg()[0]
    t0 = time.time()
    rows = []
    for name, cfg, shape, nsteps in problems:
        print(f"[threads {n}] {name}", flush=True)
        problem = load(cfg, shape)
        for acc in settings:
            rows += bench_setting(name, problem, acc, nsteps, args.rounds, precisions, n)
    kernel = None
    if args.kernel_run:
        kernel = kernel_run([int(s) for s in args.kernel_shape.split(",")], args.kernel_accuracy,
                            march_alpha=args.kernel_alpha == "march")
        print(f"  -> kernel {kernel['kernel']} of {kernel['cells']} cells at t={kernel['t_final']} s "
              f"({'stable' if kernel['stable'] else 'eroded to 0' if kernel['kernel'] == 0 else 'still changing'}), "
              f"{kernel['wall_s']} s wall", flush=True)
    return {"threads": n, "rows": rows, "kernel_run": kernel, "cpus": sorted(os.sched_getaffinity(0)),
            "numba_threads": numba.get_num_threads(), "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "load_average_start": load0, "load_average_end": os.getloadavg()[0],
            "wall_s": round(time.time() - t0, 1)}


def print_table(rows) -> None:
    print("| problem | cells | setting (ours) | threads | hj dtype (ours float64) | hj ms/step | ours ms/step "
          "| ours/hj, median of ratios | ours/hj, ratio of minima | hj µs/H | ours µs/H | hj compile s "
          "| max abs dV, 1 step |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['problem']} | {r['cells']:,d} | {r['setting']} ({r['ours']}) | {r['threads']} | {r['hj_dtype']} "
              f"| {r['hj_step_s'] * 1e3:.3g} | {r['our_step_s'] * 1e3:.3g} "
              f"| {r['ours_over_hj_median_of_ratios']:.2f} | {r['ours_over_hj_ratio_of_minima']:.2f} "
              f"| {r['hj_us_per_h']:.3g} | {r['our_us_per_h']:.3g} | {r['hj_compile_s']} "
              f"| {r['max_abs_dV_one_step']:.1e} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="cruise 75x75 only (smoke run)")
    ap.add_argument("--no-quad", action="store_true", help="skip quadcopter 31x25x41x25")
    ap.add_argument("--problems", default=None,
                    help="comma-separated, of cruise75,cruise201,quad (overrides --quick and --no-quad)")
    ap.add_argument("--x64", action="store_true", help="also time hj_reachability in float64")
    ap.add_argument("--threads", default="1,2", help="comma-separated thread counts, one process each")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds per problem and setting")
    ap.add_argument("--settings", default="very_high,weno5_rk1,low",
                    help=f"comma-separated, of {sorted(SETTINGS)}")
    ap.add_argument("--kernel-run", action="store_true",
                    help="also run hj 'low' to a stable kernel on quadcopter (--kernel-shape), in the first process")
    ap.add_argument("--kernel-shape", default="31,25,41,25")
    ap.add_argument("--kernel-accuracy", default="low", choices=sorted(SETTINGS))
    ap.add_argument("--kernel-alpha", default="hj", choices=("hj", "march"),
                    help="dissipation of the kernel run: hj's default partial_max_magnitudes or our alpha")
    ap.add_argument("--json", help="write the rows to this JSON file")
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    for s in args.settings.split(","):
        if s and s not in SETTINGS:
            ap.error(f"--settings: unknown {s!r}; choose from {sorted(SETTINGS)}")
    for k in selected_problems(args):
        if k not in PROBLEMS:
            ap.error(f"--problems: unknown {k!r}; choose from {sorted(PROBLEMS)}")
    if args.child is not None:
        out = child(args)
        with open(args.json, "w") as fh:
            json.dump(out, fh)
        return
    threads = [int(n) for n in args.threads.split(",") if n]
    cpus = sorted(os.sched_getaffinity(0))
    if max(threads) > len(cpus):
        ap.error(f"--threads: {max(threads)} > the {len(cpus)} CPUs this process may use")
    from bench.results import git_commit

    commit, dirty = git_commit()  # dirty: the files that decide the figures differ from the commit
    procs = []
    for i, n in enumerate(threads):
        with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as fh:
            tmp = fh.name
        cmd = [sys.executable, os.path.abspath(__file__), "--child", str(n), "--json", tmp,
               "--rounds", str(args.rounds), "--settings", args.settings]
        cmd += [f for f, on in (("--quick", args.quick), ("--no-quad", args.no_quad), ("--x64", args.x64)) if on]
        if args.problems:
            cmd += ["--problems", args.problems]
        if args.kernel_run and i == 0:
            cmd += ["--kernel-run", "--kernel-shape", args.kernel_shape, "--kernel-accuracy", args.kernel_accuracy,
                    "--kernel-alpha", args.kernel_alpha]
        subprocess.run(cmd, env=thread_env(n), check=True,
                       preexec_fn=lambda n=n: os.sched_setaffinity(0, cpus[:n]))
        with open(tmp) as fh:
            procs.append(json.load(fh))
        os.unlink(tmp)
    rows = [r for p in procs for r in p["rows"]]
    print()
    for p in procs:
        print(f"threads {p['threads']}: CPUs {p['cpus']}, numba threads {p['numba_threads']}, "
              f"XLA_FLAGS {p['xla_flags']!r}, load average {p['load_average_start']:.2f} -> "
              f"{p['load_average_end']:.2f}, {p['wall_s']} s")
    print(f"commit {commit}{' (work tree modified)' if dirty else ''}, {len(cpus)} CPUs\n")
    print_table(rows)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"rows": rows, "processes": [{k: v for k, v in p.items() if k != "rows"} for p in procs],
                       "jax": jax.__version__, "hj_reachability": hj.__version__, "commit": commit,
                       "dirty": dirty, "cpus": len(cpus), "argv": sys.argv[1:]}, fh, indent=1)


if __name__ == "__main__":
    main()
