"""In-process quadcopter closed loop with the real SafetyFilter (no ROS).

The quadcopter counterpart of :mod:`march_ros.filter.simulate`: the plant step
is the RK4 step of march_ros/plants/quadcopter.py and the nominal law is
that of march_ros/nominal_controllers/quadcopter.py, so the in-process
loop differs from the DDS loop only by transport delay. Used by
test/filter/test_quadcopter_monte_carlo.py.
"""
from __future__ import annotations

import numpy as np

from ..value_grid import ValueGrid
from .safety_filter import FilterConfig, SafetyFilter
from .simulate import run_split

__all__ = ["sample_kernel_cells", "simulate_quadcopter_unfiltered", "simulate_quadcopter_filtered",
           "simulate_quadcopter_filtered_parallel"]


def sample_kernel_cells(vg: ValueGrid, k: int, seed: int = 0, margin: float = 0.0,
                        region: tuple | None = None) -> np.ndarray:
    """``k`` random states in grid cells whose corner values are *all* >= ``margin``.

    A cell is chosen uniformly among those cells, the state uniformly inside it
    (jitter within the cell), so every start lies in a cell the refined grid
    holds entirely inside its kernel. Periodic axes wrap (the last cell joins
    the last node to the first). ``region = (lo, hi)`` (per axis, None = no
    bound) keeps only cells lying entirely inside that box.
    """
    g = vg.grid
    V = np.asarray(vg.values, dtype=float)
    ok = V >= margin
    cells = ok.copy()
    for ax in range(V.ndim):
        shifted = np.roll(ok, -1, axis=ax)
        cells &= shifted
        if not g.periodic[ax]:  # no cell beyond the last node of a bounded axis
            idx = [slice(None)] * V.ndim
            idx[ax] = -1
            cells[tuple(idx)] = False
    # every corner of the cell at index i is i + {0,1}^n: AND over the corners
    corner_ok = ok.copy()
    for corner in np.ndindex(*([2] * V.ndim)):
        shifted = ok
        for ax, c in enumerate(corner):
            if c:
                shifted = np.roll(shifted, -1, axis=ax)
        corner_ok &= shifted
    cells &= corner_ok
    lo, h = np.array(g.lo, dtype=float), np.array(g.spacing, dtype=float)
    if region is not None:
        rlo, rhi = region
        for ax in range(V.ndim):
            node = lo[ax] + h[ax] * np.arange(V.shape[ax])
            keep = np.ones(V.shape[ax], dtype=bool)
            if rlo is not None and rlo[ax] is not None:
                keep &= node >= rlo[ax] - 1e-12
            if rhi is not None and rhi[ax] is not None:
                keep &= node + h[ax] <= rhi[ax] + 1e-12
            shape = [1] * V.ndim
            shape[ax] = -1
            cells &= keep.reshape(shape)
    flat = np.flatnonzero(cells)
    if flat.size == 0:
        raise ValueError(f"margin/region: no grid cell (in the region) has all corner values >= {margin}")
    rng = np.random.default_rng(seed)
    pick = np.array(np.unravel_index(rng.choice(flat, size=k, replace=True), V.shape)).T
    x = lo + (pick + rng.uniform(0.0, 1.0, size=pick.shape)) * h
    per = np.array(g.periodic, dtype=bool)
    hi = np.array(g.hi, dtype=float)
    x[:, per] = lo[per] + np.mod(x[:, per] - lo[per], hi[per] - lo[per])
    return x


def _band(vg: ValueGrid):
    p = vg.system_params or {}
    return float(p.get("z_min", 1.0)), float(p.get("z_max", 9.0))


def simulate_quadcopter_unfiltered(vg: ValueGrid, starts, phases, steps: int, dt: float,
                                   nominal_params: dict | None = None) -> dict:
    """The aggressive nominal law straight to the plant, vectorised over the starts."""
    from ..nominal_controllers.quadcopter import quadcopter_nominal_control_batch
    from ..plants.quadcopter import quadcopter_step_batch

    params = dict(vg.system_params or {})
    x = np.array(starts, dtype=float)
    ph = np.asarray(phases, dtype=float)
    zmin, zmax = x[:, 0].copy(), x[:, 0].copy()
    for k in range(steps):
        u = quadcopter_nominal_control_batch(x, k * dt + ph, {**params, **(nominal_params or {})})
        x = quadcopter_step_batch(x, u, dt, params)
        zmin, zmax = np.minimum(zmin, x[:, 0]), np.maximum(zmax, x[:, 0])
    lo, hi = _band(vg)
    viol = (zmin < lo) | (zmax > hi)
    return {"violating_starts": int(viol.sum()), "violating": viol, "min_z": zmin, "max_z": zmax,
            "steps": steps * len(x)}


def simulate_quadcopter_filtered(vg: ValueGrid, starts, phases, steps: int, dt: float,
                                 config: FilterConfig | None = None, nominal_params: dict | None = None) -> dict:
    """Each start through nominal -> SafetyFilter.filter -> clamp -> RK4 plant step, ``steps`` times."""
    from ..nominal_controllers.quadcopter import quadcopter_nominal_control
    from ..plants.quadcopter import quadcopter_step

    params = dict(vg.system_params or {})
    cfg = config or FilterConfig(system="quadcopter")
    sf = SafetyFilter(cfg, vg)
    ulo, uhi = np.asarray(vg.control_lo, dtype=float), np.asarray(vg.control_hi, dtype=float)
    zlo, zhi = _band(vg)
    n = len(starts)
    viol = np.zeros(n, dtype=bool)
    zmin, zmax = np.full(n, np.inf), np.full(n, -np.inf)
    first_viol_step = np.full(n, -1)
    reasons: dict[str, int] = {}
    times: dict[str, list] = {}
    npar = {**params, **(nominal_params or {})}
    for i in range(n):
        x = tuple(float(v) for v in starts[i])
        for k in range(steps):
            un = quadcopter_nominal_control(x, k * dt + float(phases[i]), npar)
            d = sf.filter(np.array(x), un, 0.0)
            reasons[d.reason] = reasons.get(d.reason, 0) + 1
            times.setdefault(d.reason, []).append(d.compute_time)
            x = quadcopter_step(x, np.clip(d.u_safe, ulo, uhi), dt, params)
            z = x[0]
            zmin[i], zmax[i] = min(zmin[i], z), max(zmax[i], z)
            if (z < zlo or z > zhi) and first_viol_step[i] < 0:
                first_viol_step[i] = k + 1
        viol[i] = first_viol_step[i] >= 0
    return {"violating_starts": int(viol.sum()), "violating": viol, "min_z": zmin, "max_z": zmax,
            "first_violation_step": first_viol_step, "reasons": reasons,
            "compute_time": {k: np.array(v) for k, v in times.items()},
            "interventions": sf.interventions, "fallbacks": sf.fallbacks, "steps": steps * n}


def _worker(args):
    path, starts, phases, steps, dt, cfg_kwargs, nominal_params = args
    return simulate_quadcopter_filtered(ValueGrid.load(path), starts, phases, steps, dt,
                                        FilterConfig(**cfg_kwargs), nominal_params)


def simulate_quadcopter_filtered_parallel(grid_path: str, starts, phases, steps: int, dt: float,
                                          cfg_kwargs: dict | None = None, nominal_params: dict | None = None,
                                          workers: int = 2) -> dict:
    """:func:`simulate_quadcopter_filtered` split over ``workers`` spawned processes."""
    cfg = {"system": "quadcopter", **(cfg_kwargs or {})}
    parts, reasons = run_split(_worker, grid_path, starts, phases, steps, dt, cfg, nominal_params, workers)
    times: dict[str, list] = {}
    for p in parts:
        for k, v in p["compute_time"].items():
            times.setdefault(k, []).append(v)
    cat = lambda key: np.concatenate([p[key] for p in parts])  # noqa: E731
    return {"violating_starts": sum(p["violating_starts"] for p in parts), "violating": cat("violating"),
            "min_z": cat("min_z"), "max_z": cat("max_z"), "first_violation_step": cat("first_violation_step"),
            "reasons": reasons, "compute_time": {k: np.concatenate(v) for k, v in times.items()},
            "interventions": sum(p["interventions"] for p in parts),
            "fallbacks": sum(p["fallbacks"] for p in parts), "steps": sum(p["steps"] for p in parts)}
