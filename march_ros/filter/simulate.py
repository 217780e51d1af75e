"""In-process cruise closed-loop simulation with the real SafetyFilter (no ROS).

Used by the Monte Carlo test, the demo and the benchmarks. The plant step is
the exact double-integrator step of march_ros/plants/cruise.py and the
nominal law is the law of march_ros/nominal_controllers/cruise.py, so
the in-process loop differs from the DDS loop only by transport delay.
"""
from __future__ import annotations

import numpy as np

from ..value_grid import ValueGrid
from .safety_filter import FilterConfig, SafetyFilter

__all__ = ["sample_kernel_starts", "kernel_edge_starts", "simulate_filtered", "simulate_unfiltered", "simulate_filtered_parallel"]


def sample_kernel_starts(vg: ValueGrid, k: int, seed: int = 0, min_value: float = 0.0) -> np.ndarray:
    """``k`` uniform random states with interpolated V >= min_value (inside the refined kernel)."""
    from .value_function import ValueFunction

    vf = ValueFunction(vg)
    rng = np.random.default_rng(seed)
    lo, hi = np.array(vg.grid.lo), np.array(vg.grid.hi)
    out = []
    while sum(len(o) for o in out) < k:
        x = rng.uniform(lo, hi, size=(4 * k, lo.size))
        out.append(x[vf.value(x) >= min_value])
    return np.concatenate(out)[:k]


def kernel_edge_starts(vg: ValueGrid) -> np.ndarray:
    """The grid nodes on the edge of the served kernel: V >= 0 with a face neighbour V < 0 (or the grid edge).

    These are the hardest starts the filter is asked to keep: the kernel's own boundary cells.
    """
    from scipy import ndimage

    kern = np.asarray(vg.values) >= 0.0
    edge = kern & ~ndimage.binary_erosion(kern, border_value=1)
    mesh = np.stack(np.meshgrid(*vg.grid.axes, indexing="ij"), axis=-1)
    return mesh[edge]


def _nominal_params(phase: float, params: dict | None) -> dict:
    p = dict(params or {})
    p["phase"] = float(phase) + float(p.get("phase", 0.0))
    return p


def simulate_filtered(vg: ValueGrid, starts: np.ndarray, phases: np.ndarray, steps: int, dt: float,
                      config: FilterConfig | None = None, nominal_params: dict | None = None,
                      r_band=(40.0, 60.0), keep_trajectories: bool = False, delay_steps: int = 0) -> dict:
    """Run each start through nominal -> SafetyFilter.filter -> exact plant step for ``steps`` steps.

    ``delay_steps``: the command computed from the state of step ``k`` drives the plant from step
    ``k + delay_steps`` on (the loop latency in plant periods; the first command drives the plant from
    the start, as the plant node starts on its first command).

    Besides leaving ``r_band`` (a violation), each start records whether its trajectory ever left the
    *exact* viability kernel (``left_kernel``, :func:`~march_ros.systems.cruise_exact_kernel`): a state
    outside it violates later whatever the controller does, so this shows a lost start within the first
    steps instead of seconds later.
    """
    from ..plants.cruise import cruise_step
    from ..nominal_controllers.cruise import nominal_control

    from ..systems import cruise_exact_kernel

    sf = SafetyFilter(config or FilterConfig(), vg)
    exact = vg.rebuild_system()
    mass = float(vg.system_params.get("mass", 1650.0))
    lo, hi = float(sf._active.lo[0]), float(sf._active.hi[0])
    viol = np.zeros(len(starts), dtype=bool)
    left = np.zeros(len(starts), dtype=bool)
    rmin = np.full(len(starts), np.inf)
    rmax = np.full(len(starts), -np.inf)
    reasons: dict[str, int] = {}
    trajs = []
    u_nom = np.zeros(1)
    for i, (x0, ph) in enumerate(zip(starts, phases)):
        p = _nominal_params(ph, nominal_params)
        x = (float(x0[0]), float(x0[1]))
        traj = [x] if keep_trajectories else None
        sent: list[float] = []
        vs, rs = np.empty(steps), np.empty(steps)
        for k in range(steps):
            u_nom[0] = nominal_control(x, k * dt, p)
            d = sf.filter(np.array(x), u_nom, 0.0)
            reasons[d.reason] = reasons.get(d.reason, 0) + 1
            sent.append(min(max(float(d.u_safe[0]), lo), hi))
            u = sent[max(0, k - delay_steps)]
            x = cruise_step(x, u, dt, mass)
            vs[k], rs[k] = x
            r = x[1]
            if r < rmin[i]:
                rmin[i] = r
            if r > rmax[i]:
                rmax[i] = r
            if traj is not None:
                traj.append(x)
        viol[i] = rmin[i] < r_band[0] or rmax[i] > r_band[1]
        left[i] = not bool(cruise_exact_kernel(exact, vs, rs).all())
        if traj is not None:
            trajs.append(np.array(traj))
    return {"violating_starts": int(viol.sum()), "violating": viol, "left_kernel": left,
            "left_kernel_starts": int(left.sum()), "min_r": rmin, "max_r": rmax,
            "reasons": reasons, "interventions": sf.interventions, "fallbacks": sf.fallbacks,
            "steps": steps * len(starts), "trajectories": trajs}


def _worker(args, delay_steps: int = 0):
    path, starts, phases, steps, dt, cfg_kwargs, nominal_params = args
    res = simulate_filtered(ValueGrid.load(path), starts, phases, steps, dt, FilterConfig(**cfg_kwargs),
                            nominal_params, delay_steps=delay_steps)
    res.pop("trajectories")
    return res


def run_split(worker, grid_path: str, starts, phases, steps, dt, cfg_kwargs: dict, nominal_params,
              workers: int) -> tuple[list[dict], dict[str, int]]:
    """Run ``worker`` on ``workers`` chunks of the starts (spawned processes unless 1).

    Returns each chunk's result and the summed filter decision counts (``reasons``).
    """
    starts, phases = np.asarray(starts), np.asarray(phases)
    chunks = np.array_split(np.arange(len(starts)), workers)
    return run_jobs(worker, [(grid_path, starts[c], phases[c], steps, dt, dict(cfg_kwargs), nominal_params)
                             for c in chunks])


def run_jobs(worker, jobs: list) -> tuple[list[dict], dict[str, int]]:
    """``worker(job)`` for each job, in spawned processes (one per job) unless there is one job.

    Returns the results and their summed filter decision counts (each result's ``reasons``).
    """
    import multiprocessing as mp

    if len(jobs) == 1:
        parts = [worker(jobs[0])]
    else:
        with mp.get_context("spawn").Pool(len(jobs)) as pool:
            parts = pool.map(worker, jobs)
    reasons: dict[str, int] = {}
    for p in parts:
        for k, v in p["reasons"].items():
            reasons[k] = reasons.get(k, 0) + v
    return parts, reasons


def simulate_filtered_parallel(grid_path: str, starts, phases, steps, dt, cfg_kwargs: dict | None = None,
                               nominal_params: dict | None = None, workers: int = 2, delay_steps: int = 0) -> dict:
    """:func:`simulate_filtered` split over ``workers`` spawned processes (grid loaded from ``grid_path``)."""
    import functools

    parts, reasons = run_split(functools.partial(_worker, delay_steps=int(delay_steps)), grid_path, starts, phases, steps, dt, cfg_kwargs or {}, nominal_params,
                               workers)
    return {"violating_starts": sum(p["violating_starts"] for p in parts),
            "violating": np.concatenate([p["violating"] for p in parts]),
            "left_kernel_starts": sum(p["left_kernel_starts"] for p in parts),
            "left_kernel": np.concatenate([p["left_kernel"] for p in parts]),
            "min_r": np.concatenate([p["min_r"] for p in parts]),
            "max_r": np.concatenate([p["max_r"] for p in parts]),
            "reasons": reasons, "interventions": sum(p["interventions"] for p in parts),
            "fallbacks": sum(p["fallbacks"] for p in parts), "steps": sum(p["steps"] for p in parts)}


def simulate_unfiltered(starts: np.ndarray, phases: np.ndarray, steps: int, dt: float, mass: float = 1650.0,
                        u_max: float = 4855.95, nominal_params: dict | None = None, r_band=(40.0, 60.0)) -> dict:
    """The nominal controller straight to the plant, vectorised over all starts."""
    from ..plants.cruise import cruise_step_batch
    from ..nominal_controllers.cruise import nominal_control_batch

    x = np.array(starts, dtype=float)
    rmin, rmax = x[:, 1].copy(), x[:, 1].copy()
    base = dict(nominal_params or {})
    ph = np.asarray(phases, dtype=float) + float(base.pop("phase", 0.0))
    base["phase"] = 0.0
    for k in range(steps):
        u = np.clip(nominal_control_batch(x, k * dt + ph, base), -u_max, u_max)
        x = cruise_step_batch(x, u, dt, mass)
        rmin = np.minimum(rmin, x[:, 1])
        rmax = np.maximum(rmax, x[:, 1])
    viol = (rmin < r_band[0]) | (rmax > r_band[1])
    return {"violating_starts": int(viol.sum()), "violating": viol, "min_r": rmin, "max_r": rmax,
            "steps": steps * len(starts)}
