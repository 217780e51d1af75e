"""Checks of a refined 6-D planar-quadrotor grid that do not use the solver: braking witnesses and the filter.

    .venv/bin/python bench/planar_quadrotor_checks.py out/pq_21.npz --results planar_quadrotor_checks_21

* Braking witnesses (march_ros/nominal_controllers/planar_braking.py, RK4 at 100 Hz for 10 s): random
  kernel nodes on the boundary (an axis neighbour outside the kernel) and one cell deeper (the whole
  radius-1 cross inside), as test/models/test_planar_quadrotor_witnesses.py does on 9^6.
* Filter Monte Carlo (march_ros/filter/simulate_planar_quadrotor.py, the real SafetyFilter code,
  in-process): starts jittered in cells whose 64 corners are >= ``--margin``, the aggressive
  corner-to-corner nominal law, with and without the filter, as
  test/filter/test_planar_quadrotor_monte_carlo.py does on 9^6. A violation is a state leaving the box.

Counts only; no timing is asserted or compared.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.results import run_start, write_results  # noqa: E402


def _shells(kernel: np.ndarray, periodic) -> tuple[np.ndarray, np.ndarray]:
    """(boundary, inner): kernel nodes with an axis neighbour outside the kernel, and nodes whose
    radius-1 cross lies inside it (a bounded edge stands in for the missing neighbour; periodic
    axes wrap)."""
    inner = kernel.copy()
    for d, p in enumerate(periodic):  # the cross is the intersection of the three-node segments along each axis
        inner &= ndimage.minimum_filter1d(kernel, 3, axis=d, mode="wrap" if p else "nearest")
    return kernel & ~inner, inner


def sample_nodes(grid, mask: np.ndarray, k: int, seed: int) -> np.ndarray:
    """States (k, ndim) of up to ``k`` distinct random nodes of ``mask`` (seeded)."""
    flat = np.flatnonzero(mask)
    pick = np.random.default_rng(seed).choice(flat, size=min(k, flat.size), replace=False)
    idx = np.unravel_index(pick, mask.shape)
    return np.column_stack([grid.axes[d][idx[d]] for d in range(mask.ndim)])


def filter_monte_carlo(vg, n: int, seed: int = 11, margin: float = 0.1, steps: int = 250, config=None):
    """test/filter/test_planar_quadrotor_monte_carlo.py's Monte Carlo on ``vg``: ``n`` starts in cells whose
    corners are all >= ``margin``, 0.01 s steps, with and without the filter (``config``: a FilterConfig, or
    the filter's defaults). Returns ``(unfiltered, filtered)`` as the simulate functions give them."""
    from march_ros.filter.simulate_planar_quadrotor import (simulate_planar_quadrotor_filtered,
                                                            simulate_planar_quadrotor_unfiltered)
    from march_ros.filter.simulate_quadcopter import sample_kernel_cells

    starts = sample_kernel_cells(vg, n, seed=seed, margin=margin)
    phases = np.random.default_rng(seed).uniform(0.0, 8.0, len(starts))
    return (simulate_planar_quadrotor_unfiltered(vg, starts, phases, steps, 0.01),
            simulate_planar_quadrotor_filtered(vg, starts, phases, steps, 0.01, config=config))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("grid", help="a refined planar_quadrotor .npz (march refine --config ... --out)")
    ap.add_argument("--witnesses", type=int, default=150, help="nodes per shell (boundary, inner)")
    ap.add_argument("--starts", type=int, default=40, help="Monte Carlo starts")
    ap.add_argument("--steps", type=int, default=250, help="steps of 0.01 s per start")
    ap.add_argument("--margin", type=float, default=0.1, help="starts in cells whose corners are all >= this")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--lookahead-horizon", type=float, default=None,
                    help="the filter's fallback planner horizon in s (FilterConfig.lookahead_horizon; default: its "
                         "default)")
    ap.add_argument("--results", metavar="NAME", help="write bench/results/NAME.json")
    args = ap.parse_args()

    from march_ros.filter.safety_filter import FilterConfig
    from march_ros.nominal_controllers.planar_braking import braking_witnesses
    from march_ros.value_grid import ValueGrid

    start = run_start()
    vg = ValueGrid.load(args.grid)
    if vg.system != "planar_quadrotor":
        ap.error(f"{args.grid}: system {vg.system!r}, expected planar_quadrotor")
    meta = vg.meta or {}
    kernel = vg.values >= 0
    boundary, inner = _shells(kernel, vg.grid.periodic)
    rows = []
    t0 = time.perf_counter()
    for name, mask, seed in (("boundary", boundary, 1), ("one cell deeper", inner, 2)):
        starts = sample_nodes(vg.grid, mask, args.witnesses, seed)
        w = braking_witnesses(starts, vg.system_params)
        rows.append([f"braking witnesses, kernel nodes: {name}", f"{int(mask.sum()):,}",
                     f"{int(w['witness'].sum())} of {len(starts)}"])
        print(rows[-1], flush=True)
    horizon = {} if args.lookahead_horizon is None else {"lookahead_horizon": args.lookahead_horizon}
    config = FilterConfig(system="planar_quadrotor", system_params=dict(vg.system_params or {}), **horizon)
    bare, filtered = filter_monte_carlo(vg, args.starts, args.seed, args.margin, args.steps, config)
    n = len(filtered["violating"])
    reasons = ", ".join(f"{k} {v}" for k, v in sorted(filtered["reasons"].items()))
    rows.append(["filter Monte Carlo: starts leaving the box without the filter", n, int(bare["violating_starts"])])
    rows.append(["filter Monte Carlo: starts leaving the box with the filter", n, int(filtered["violating_starts"])])
    rows.append(["filter Monte Carlo: smallest box margin with the filter [m]", n,
                 round(float(filtered["min_margin"].min()), 4)])
    rows.append(["filter Monte Carlo: filter steps by outcome", n, reasons])
    for r in rows[-4:]:
        print(r, flush=True)
    print(f"{time.perf_counter() - t0:.1f} s", flush=True)
    if args.results:
        shape = "x".join(str(n) for n in vg.grid.shape)
        notes = (f"{args.grid}: planar quadrotor {shape}, {int(kernel.sum()):,} kernel cells, certified "
                 f"{meta.get('certified')}; witnesses: RK4 at 100 Hz for 10 s; Monte Carlo: {args.steps} steps "
                 f"of 0.01 s, starts in cells with corners >= {args.margin}, seed {args.seed}, the filter's lookahead_horizon "
                 f"{config.lookahead_horizon:g} s")
        path = write_results(args.results, {"checks": {"columns": ["check", "population", "result"], "rows": rows}},
                             notes=notes, argv=sys.argv, start=start)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
