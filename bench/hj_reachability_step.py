"""hj_reachability (JAX) vs our engine: time per full-grid time step, same grid, same run.

    make bench-hj                                   # separate .venv-bench (requirements-bench.txt), then this
    .venv-bench/bin/python bench/hj_reachability_step.py [--quick] [--x64] [--kernel-run] [--json F]

For cruise 75x75 and 201x201 and quadcopter 31x25x41x25 (config/cruise.yaml,
config/quadcopter.yaml: same lo/hi/shape/periodic axes, same parameters, linear
extrapolation past non-periodic edges, CFL 0.75), two settings:

* ``very_high``: hj_reachability WENO5 + TVD-RK3 vs our ``weno5`` + RK3;
* ``low``: hj_reachability first order + TVD-RK1 vs our ``first`` + RK1.

hj side: one ``hj.step`` call over a short horizon of N CFL steps (jit compiled
and run once before timing, ``block_until_ready``), per-step time = call time / N.
Our side: N iterations of our global solver (every cell, every RK stage, the
solver's own bookkeeping), after warm-up iterations on the same grid; per-step
time = median iteration wall time. Per-Hamiltonian time = step time / (cells x
RK stages) for both. The hj dynamics classes below are the control-affine
equivalents of march_ros/systems/cruise.py and quadcopter.py; by default their
``partial_max_magnitudes`` is our per-cell alpha (``max_u |x_i'|``) and the
Hamiltonian is clamped with ``min(0, H)``, so both engines compute the same
update: the script prints max |V_hj - V_ours| after one step as a check.
hj runs in its default float32 (and float64 with ``--x64``); ours is float64.

``--kernel-run``: hj_reachability's ``low`` setting run to a stable kernel from
``l`` on quadcopter 31x25x41x25 (viability: ``value_postprocessor`` =
``min(V, l)``, hj's default dissipation), printing the kernel cell count.

Without jax / hj_reachability installed it prints how to get them and exits 0.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, ROOT)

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

from march_ros.problem import RefineProblem  # noqa: E402
from march_ros.solvers.global_solver import GlobalReachability  # noqa: E402

SETTINGS = {  # hj accuracy -> (our scheme, our rk order, RK stages)
    "very_high": ("weno5", 3, 3),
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
    kw = {"CFL_number": cfl}
    if clamp:
        kw["hamiltonian_postprocessor"] = hj.solver.backwards_reachable_tube  # V += dt min(0, H_num)
    if value_postprocessor is not None:
        kw["value_postprocessor"] = value_postprocessor
    return hj.SolverSettings.with_accuracy(accuracy, **kw)


def time_hj(problem, accuracy, nsteps, repeats, v0_np, march_alpha=True):
    """Per-step seconds of hj.step over nsteps CFL steps (median of repeats), compile seconds,
    dt, and the values after one full step (for the equivalence check)."""
    grid = hj_grid(problem)
    dyn = HJ_SYSTEMS[problem.dynamics.name](problem.dynamics.params, march_alpha)
    settings = hj_settings(accuracy, problem.settings.cfl)
    v0 = jnp.asarray(v0_np, dtype=jnp.result_type(float))
    dt = hj_dt(dyn, grid, problem.settings.cfl)
    target = -(nsteps - 0.5) * dt  # exactly nsteps sub-steps (the last one half long)
    t = time.perf_counter()
    hj.step(settings, dyn, grid, 0.0, v0, target, progress_bar=False).block_until_ready()
    compile_s = time.perf_counter() - t
    hj.step(settings, dyn, grid, 0.0, v0, target, progress_bar=False).block_until_ready()  # warm
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        hj.step(settings, dyn, grid, 0.0, v0, target, progress_bar=False).block_until_ready()
        runs.append((time.perf_counter() - t) / nsteps)
    # one full CFL step (grid passed as an argument, not closed over: no constant folding)
    one = jax.jit(lambda g, v: settings.time_integrator(settings, dyn, g, 0.0, v, -1e6))
    t1, v1 = one(grid, v0)
    return {"step_s": float(np.median(runs)), "step_s_min": float(np.min(runs)), "compile_s": compile_s,
            "dt": dt, "dt_one": -float(t1), "values_1": np.asarray(v1, dtype=np.float64),
            "dtype": str(v0.dtype)}


def time_ours(problem, scheme, rk, nsteps, warm):
    prob = problem.with_overrides(scheme=scheme, rk_order=rk)
    s = prob.settings
    v0 = prob.initial_values()
    GlobalReachability(prob.grid, prob.dynamics, _with(s, max_iterations=warm)).run(v0)  # warm-up
    res = GlobalReachability(prob.grid, prob.dynamics, _with(s, max_iterations=nsteps)).run(v0)
    it = res.iterations
    per_h = [st.wall_time / st.hamiltonians for st in it]
    one = GlobalReachability(prob.grid, prob.dynamics, _with(s, max_iterations=1)).run(v0)
    return {"step_s": float(np.median([st.wall_time for st in it])),
            "step_s_min": float(np.min([st.wall_time for st in it])),
            "hamiltonians_per_step": int(it[0].hamiltonians), "us_per_h": 1e6 * float(np.median(per_h)),
            "dt": float(it[0].dt), "values_1": np.asarray(one.values, dtype=np.float64)}


def _with(settings, **kw):
    from dataclasses import replace

    return replace(settings, **kw)


def load(config: str, shape) -> RefineProblem:
    # hj_reachability steps every cell with one dt and local Lax-Friedrichs, so ours does the same here
    return RefineProblem.from_file(os.path.join(ROOT, "config", config)).with_overrides(
        grid_shape=shape, time_step="uniform", dissipation="llf")


def bench_problem(name, config, shape, accuracies, hj_steps, our_steps, repeats, precisions):
    problem = load(config, shape)
    cells = problem.grid.size
    v0 = problem.initial_values()
    rows = []
    for acc in accuracies:
        scheme, rk, stages = SETTINGS[acc]
        ours = time_ours(problem, scheme, rk, our_steps, warm=2)
        for x64 in precisions:
            jax.config.update("jax_enable_x64", x64)
            h = time_hj(problem.with_overrides(scheme=scheme, rk_order=rk), acc, hj_steps, repeats, v0)
            dv = float(np.max(np.abs(h["values_1"] - ours["values_1"].reshape(h["values_1"].shape))))
            row = {"problem": name, "cells": cells, "setting": acc, "ours": f"{scheme}+RK{rk}",
                   "hj_dtype": h["dtype"], "hj_step_s": h["step_s"], "hj_step_s_min": h["step_s_min"],
                   "hj_compile_s": round(h["compile_s"], 2), "our_step_s": ours["step_s"],
                   "our_step_s_min": ours["step_s_min"],
                   "ratio_ours_over_hj": ours["step_s"] / h["step_s"],
                   "hj_us_per_h": 1e6 * h["step_s"] / (cells * stages), "our_us_per_h": ours["us_per_h"],
                   "our_h_per_step": ours["hamiltonians_per_step"], "dt_hj": h["dt"], "dt_ours": ours["dt"],
                   "max_abs_dV_one_step": dv}
            rows.append(row)
            print(f"  {acc:9s} hj[{h['dtype']}] {h['step_s'] * 1e3:9.3f} ms/step (compile {h['compile_s']:.1f} s, "
                  f"dt {h['dt']:.5f})  ours {ours['step_s'] * 1e3:9.3f} ms/step (dt {ours['dt']:.5f})  "
                  f"ours/hj {row['ratio_ours_over_hj']:.2f}  us/H hj {row['hj_us_per_h']:.4f} ours "
                  f"{row['our_us_per_h']:.4f}  max|dV| 1 step {dv:.2e}", flush=True)
    jax.config.update("jax_enable_x64", False)
    return rows


def kernel_run(shape, accuracy="low", chunk=0.1, t_max=10.0, stable_for=1.0, march_alpha=False):
    """hj_reachability to a stable kernel from l (viability: V = min(V, l)), hj's default
    dissipation (march_alpha False) and no Hamiltonian clamp."""
    jax.config.update("jax_enable_x64", False)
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="cruise 75x75 only (smoke run)")
    ap.add_argument("--no-quad", action="store_true", help="skip quadcopter 31x25x41x25")
    ap.add_argument("--x64", action="store_true", help="also time hj_reachability in float64")
    ap.add_argument("--kernel-run", action="store_true",
                    help="also run hj 'low' to a stable kernel on quadcopter (--kernel-shape)")
    ap.add_argument("--kernel-shape", default="31,25,41,25")
    ap.add_argument("--kernel-accuracy", default="low", choices=sorted(SETTINGS))
    ap.add_argument("--kernel-alpha", default="hj", choices=("hj", "march"),
                    help="dissipation of the kernel run: hj's default partial_max_magnitudes or our alpha")
    ap.add_argument("--json", help="write the rows to this JSON file")
    args = ap.parse_args()
    print(f"jax {jax.__version__} ({jax.devices()[0].platform}), hj_reachability {hj.__version__}, "
          f"load average {os.getloadavg()[0]:.2f}, {os.cpu_count()} cores", flush=True)
    precisions = (False, True) if args.x64 else (False,)
    problems = [("cruise 75x75", "cruise.yaml", [75, 75], 20, 10)]
    if not args.quick:
        problems.append(("cruise 201x201", "cruise.yaml", [201, 201], 10, 6))
        if not args.no_quad:
            problems.append(("quadcopter 31x25x41x25", "quadcopter.yaml", [31, 25, 41, 25], 4, 3))
    rows = []
    for name, cfg, shape, hj_steps, our_steps in problems:
        print(name, flush=True)
        rows += bench_problem(name, cfg, shape, ("very_high", "low"), hj_steps, our_steps, 3, precisions)
    kernel = None
    if args.kernel_run:
        kernel = kernel_run([int(s) for s in args.kernel_shape.split(",")], args.kernel_accuracy,
                            march_alpha=args.kernel_alpha == "march")
        print(f"  -> kernel {kernel['kernel']} of {kernel['cells']} cells at t={kernel['t_final']} s "
              f"({'stable' if kernel['stable'] else 'eroded to 0' if kernel['kernel'] == 0 else 'still changing'}), "
              f"{kernel['wall_s']} s wall", flush=True)
    print(f"load average at the end {os.getloadavg()[0]:.2f}\n")
    print("| problem | cells | setting | hj dtype | hj s/step | ours s/step | ours/hj | hj µs/H | ours µs/H "
          "| hj compile s | max abs dV, 1 step |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['problem']} | {r['cells']:,d} | {r['setting']} ({r['ours']}) | {r['hj_dtype']} "
              f"| {r['hj_step_s']:.3g} | {r['our_step_s']:.3g} | {r['ratio_ours_over_hj']:.2f} "
              f"| {r['hj_us_per_h']:.3g} | {r['our_us_per_h']:.3g} | {r['hj_compile_s']} "
              f"| {r['max_abs_dV_one_step']:.1e} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"rows": rows, "kernel_run": kernel, "jax": jax.__version__,
                       "hj_reachability": hj.__version__}, fh, indent=1)


if __name__ == "__main__":
    main()
