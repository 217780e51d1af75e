"""Is the refined quadcopter kernel viable, and is its V a CBF the one-step QP can hold?

Three measurements on a refined grid of config/quadcopter_neural.yaml (README "quadcopter safety"):

1. Nodes. At every kernel node (V >= 0): the one-step CBF-QP is infeasible there when
   max_u gradV.(f + g u) < -gamma V with the filter's own (central-difference) gradient; the
   march certified the band (|V| < eps) with the upwind WENO5 + local Lax-Friedrichs Hamiltonian
   H_num = H(pbar) + sum_i alpha_i (p+_i - p-_i) / 2 >= -tol. Printed: how many band nodes are
   QP-infeasible and how much of their H_num is the dissipation term.
2. Starts (the cell-wise samples of the Monte Carlo): V on a finer grid (--fine, refined or loaded).
3. The same starts in continuous time: a viability witness, i.e. a maneuver that keeps 1 <= z <= 9
   for 6 s (RK4, 10 ms): coast t0 in {0, .1, .2, .4} s, then a time-optimal flip to upright with
   one rotor at c T_max (c in {.25, .5, .75, 1}, shortest way or forced +/-), then a PD hover at
   z_t in {3, 5, 7} once |phi| < phi_sw in {.15, .4, .8} (432 maneuvers per start). A witness
   proves viability; no witness proves nothing (the family is small).

    PYTHONPATH=. .venv/bin/python bench/quadcopter_kernel_check.py [--grid-file q21.npz] [--fine-file q31.npz] [--n 1000]

``--results`` writes bench/results/quadcopter_kernel_check.json (bench/results.py).
"""
from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from march_ros.filter.simulate_quadcopter import sample_kernel_cells  # noqa: E402
from march_ros.filter.value_function import ValueFunction, gradient_grids  # noqa: E402
from march_ros.hamiltonian import HamiltonianEvaluator  # noqa: E402
from march_ros.plants.quadcopter import quadcopter_step_batch  # noqa: E402
from march_ros.problem import RefineProblem  # noqa: E402
from march_ros.systems import make_system  # noqa: E402
from march_ros.value_grid import ValueGrid  # noqa: E402

MANEUVERS = np.array(list(itertools.product([0.25, 0.5, 0.75, 1.0], [0.0, 0.1, 0.2, 0.4], [0.15, 0.4, 0.8],
                                            [0, 1, -1], [3.0, 5.0, 7.0])))


def _grid(path: str, shape: str):
    if path:
        return ValueGrid.load(path)
    t0 = time.perf_counter()
    problem = RefineProblem.from_file(str(ROOT / "config" / "quadcopter_neural.yaml")).with_overrides(
        grid_shape=[int(v) for v in shape.split(",")])
    vg = problem.value_grid(problem.solve())
    print(f"refined {shape} in {time.perf_counter() - t0:.0f} s")
    return vg


def node_statistics(vg: ValueGrid, gamma: float, eps: float) -> list[list]:
    """Prints the node statistics; returns them as rows (grid, nodes, count, QP-infeasible, share, min H_num)."""
    g, dyn = vg.grid, make_system(vg.system, vg.system_params)
    V = np.asarray(vg.values, float)
    flat = V.reshape(-1)
    cells = np.flatnonzero(flat >= 0)
    x = g.coordinates(cells, g.unravel(cells))
    grads = [gr.reshape(-1)[cells] for gr in gradient_grids(g, V)]
    h_central = np.asarray(dyn.hamiltonian(x, grads))
    ev = HamiltonianEvaluator(g, dyn, "weno5", "linear")
    h_num = ev.evaluate(flat, cells).hamiltonian
    pm, pp = ev.derivatives(flat, cells)
    h_bar = np.asarray(dyn.hamiltonian(x, [0.5 * (a + b) for a, b in zip(pm, pp)]))
    v = flat[cells]
    band = v < eps
    infeasible = h_central + gamma * v < 0
    up = (np.abs(x[2]) <= 0.8) & (np.abs(x[3]) <= 3.0)
    print(f"grid {list(g.shape)}: {cells.size} kernel nodes, {int(band.sum())} in the band 0 <= V < {eps}, "
          f"{int((~band).sum())} above (never marched: V_0)")
    rows = []
    for name, sel in (("band", band), ("band, upright", band & up), ("band, not upright", band & ~up),
                      ("above the band", ~band)):
        rows.append(["x".join(map(str, g.shape)), name, int(sel.sum()), int((sel & infeasible).sum()),
                     f"{np.mean(infeasible[sel]):.1%}" if sel.any() else "", float(f"{h_num[sel].min():.3g}")
                     if sel.any() else ""])
        print(f"  {name:<18} nodes {int(sel.sum()):>7}  one-step QP infeasible at the node "
              f"{int((sel & infeasible).sum()):>6} ({np.mean(infeasible[sel]):.1%})  min H_num {h_num[sel].min():.3g}")
    sel = band & infeasible
    if sel.any():
        lf = (h_num - h_bar)[sel]
        print(f"  QP-infeasible band nodes: median H_num {np.median(h_num[sel]):.2g}, median H(pbar) "
              f"{np.median(h_bar[sel]):.2g}, median max_u gradV.(f+gu) {np.median(h_central[sel]):.2g}, "
              f"median LF term {np.median(lf):.2g} (> 0 at {np.mean(lf > 0):.0%})")
    return rows


def witness_margins(starts: np.ndarray, params: dict, horizon: float = 6.0, dt: float = 0.01) -> np.ndarray:
    """Best min(z - z_min, z_max - z) over the maneuver family, per start (> 0: a witness)."""
    tmax, arm, iyy, m, grav = (params[k] for k in ("T_max", "arm", "Iyy", "mass", "gravity"))
    out = np.empty(len(starts))
    B = len(MANEUVERS)
    for c0 in range(0, len(starts), 50):
        xs = starts[c0:c0 + 50]
        k = len(xs)
        x = np.repeat(xs, B, axis=0)
        c, t0, sw, d, zt = np.tile(MANEUVERS, (k, 1)).T
        best = np.full(len(x), np.inf)
        hover = np.zeros(len(x), bool)
        a_max = c * tmax * arm / iyy
        for s in range(int(round(horizon / dt))):
            z, vz, phi, om = x.T
            phi = (phi + np.pi) % (2 * np.pi) - np.pi
            e = np.where((d > 0) & (phi > 0), phi - 2 * np.pi, np.where((d < 0) & (phi < 0), phi + 2 * np.pi, phi))
            sgn = -np.sign(e + om * np.abs(om) / (2 * a_max))
            sgn = np.where(sgn == 0, 1.0, sgn)
            flip = np.column_stack([np.where(sgn < 0, c * tmax, 0.0), np.where(sgn > 0, c * tmax, 0.0)])
            thrust = m * (grav + 3.0 * (zt - z) - 3.0 * vz) / np.maximum(np.cos(phi), 0.3)
            tau = -30.0 * phi - 10.0 * om
            pd = np.clip(np.column_stack([0.5 * thrust - tau / 2, 0.5 * thrust + tau / 2]), 0.0, tmax)
            t = s * dt
            hover |= (np.abs(phi) < sw) & (np.abs(om) < 3.0) & (t >= t0)
            u = np.where(hover[:, None], pd, np.where((t < t0)[:, None], 0.0, flip))
            x = quadcopter_step_batch(x, u, dt, params)
            best = np.minimum(best, np.minimum(x[:, 0] - params["z_min"], params["z_max"] - x[:, 0]))
        out[c0:c0 + k] = best.reshape(k, B).max(axis=1)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--grid-file", default="")
    ap.add_argument("--grid", default="21,17,31,17")
    ap.add_argument("--fine-file", default="")
    ap.add_argument("--fine", default="31,25,41,25")
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=42)
    ap.add_argument("--margin", type=float, default=0.1)
    ap.add_argument("--gamma", type=float, default=1.0)
    ap.add_argument("--results", action="store_true", help="write bench/results/quadcopter_kernel_check.json")
    args = ap.parse_args()
    from bench.results import run_start

    start = run_start()
    vg = _grid(args.grid_file, args.grid)
    eps = float((vg.meta.get("certificate") or {}).get("eps", 1.5)) if isinstance(vg.meta, dict) else 1.5
    nodes = node_statistics(vg, args.gamma, eps)
    fine = _grid(args.fine_file, args.fine)
    nodes += node_statistics(fine, args.gamma, eps)
    params = {**make_system("quadcopter", vg.system_params).params}
    starts = sample_kernel_cells(vg, args.n, seed=args.seed, margin=args.margin)
    v_fine = ValueFunction(fine).value(starts)
    wit = witness_margins(starts, params)
    up = (np.abs(starts[:, 2]) <= 0.8) & (np.abs(starts[:, 3]) <= 3.0)
    print(f"{args.n} starts from the {list(vg.grid.shape)} kernel (corner V >= {args.margin}, seed {args.seed}):")
    start_rows = []
    for name, sel in (("all", np.ones(len(starts), bool)), ("upright", up), ("not upright", ~up)):
        start_rows.append([name, int(sel.sum()), int((v_fine[sel] >= 0).sum()), int((wit[sel] > 0).sum()),
                           round(float(wit[sel].min()), 2) if sel.any() else ""])
        print(f"  {name:<12} {int(sel.sum()):>5}: inside the {list(fine.grid.shape)} kernel "
              f"{int((v_fine[sel] >= 0).sum()):>5}, viability witness {int((wit[sel] > 0).sum()):>5} "
              f"(smallest witness margin {wit[sel].min():.2f} m)")
    if args.results:
        from bench.results import write_results

        path = write_results("quadcopter_kernel_check", {
            "nodes": {"columns": ["grid", "kernel nodes", "count", "one-step QP infeasible at the node", "share",
                                  "min H_num"], "rows": nodes},
            "starts": {"columns": ["starts", "count", f"inside the {'x'.join(map(str, fine.grid.shape))} kernel",
                                   "viability witness", "smallest witness margin [m]"], "rows": start_rows}},
            start=start, notes=f"config/quadcopter_neural.yaml; band 0 <= V < {eps:g}, gamma {args.gamma:g}; "
                               f"{args.n} starts from the {'x'.join(map(str, vg.grid.shape))} kernel (corner V >= "
                               f"{args.margin}, seed {args.seed})")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
