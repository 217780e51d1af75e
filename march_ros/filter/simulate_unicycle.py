"""In-process unicycle closed loop with the real SafetyFilter and an obstacle that appears mid-run (no ROS).

Each start drives toward its goal with the goal-seeking law of
march_ros/nominal_controllers/unicycle.py (it ignores obstacles), through
:class:`~march_ros.filter.safety_filter.SafetyFilter`, with the exact step and
the collision margin of march_ros/plants/unicycle.py. At ``switch_step`` an
obstacle appears: from then on collisions count against it too, and the filter
uses the grid refined with it (swapped in at once: the refinement's own
latency is not simulated here; bench/obstacle_rerefine.py measures it).

A start whose state at the switch is outside the new grid's kernel (for
example, the obstacle appeared on top of the robot) cannot be saved by any
controller. It is reported as such (``outside_at_switch``), and its outcome is
kept apart from the others.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..nominal_controllers.unicycle import goal_seeking_control
from ..plants.unicycle import UnicycleModel, unicycle_step
from ..value_grid import ValueGrid
from .safety_filter import FilterConfig, SafetyFilter
from .simulate import run_jobs
from .value_function import ValueFunction

__all__ = ["simulate_unicycle", "simulate_unicycle_parallel"]


def simulate_unicycle(before: ValueGrid, after: ValueGrid, config: str, obstacle: dict, starts, goals,
                      steps: int, dt: float, switch_step: int, filter_config: FilterConfig | None = None,
                      use_filter: bool = True) -> dict:
    """Run every start for ``steps`` steps; ``obstacle`` (a problem-file obstacle) appears at ``switch_step``.

    Returns per start: ``collided`` (the margin went below 0 at some step), ``min_margin``,
    ``outside_at_switch`` (the state at the switch is outside ``after``'s kernel, or inside the new
    obstacle), and the summed filter decisions ``reasons``.
    """
    base = UnicycleModel(config)
    full = UnicycleModel(config, extra_obstacles=[obstacle])
    cfg = filter_config or FilterConfig(system="unicycle")
    if not cfg.system_params:  # the system of the problem file (the grids were refined for it)
        cfg = dataclasses.replace(cfg, system_params=dict(base.system.params))
    # both grids come certified from the solver: their certificate is not recomputed per run
    ok = {"passed": True, "reasons": []}
    sf_before, sf_after = SafetyFilter(cfg), SafetyFilter(cfg)
    sf_before.set_grid(before, verified=ok)
    sf_after.set_grid(after, verified=ok)
    v_after = ValueFunction(after)
    n = len(starts)
    collided = np.zeros(n, dtype=bool)
    outside = np.zeros(n, dtype=bool)
    min_margin = np.full(n, np.inf)
    reasons: dict[str, int] = {}
    for i, (x0, goal) in enumerate(zip(starts, goals)):
        x = (float(x0[0]), float(x0[1]), float(x0[2]))
        for k in range(steps):
            model, sf = (base, sf_before) if k < switch_step else (full, sf_after)
            if k == switch_step:
                outside[i] = v_after.value(np.array(x)) < cfg.margin or full.margin(x) < 0
            u_nom = np.array(goal_seeking_control(x, goal))
            if use_filter:
                d = sf.filter(np.array(x), u_nom, 0.0)
                reasons[d.reason] = reasons.get(d.reason, 0) + 1
                u = d.u_safe
            else:
                u = u_nom
            uc, _ = model.clip(u)
            x = unicycle_step(x, uc, dt)
            m = model.margin(x)
            if m < min_margin[i]:
                min_margin[i] = m
        collided[i] = min_margin[i] < 0
    return {"collided": collided, "outside_at_switch": outside, "min_margin": min_margin, "reasons": reasons}


def _worker(args):
    before_path, after_path, config, obstacle, starts, goals, steps, dt, switch_step, cfg_kwargs, use_filter = args
    before, after = ValueGrid.load(before_path), ValueGrid.load(after_path)
    cfg = FilterConfig(**cfg_kwargs) if cfg_kwargs is not None else None
    return simulate_unicycle(before, after, config, obstacle, starts, goals, steps, dt, switch_step, cfg,
                             use_filter)


def simulate_unicycle_parallel(before_path: str, after_path: str, config: str, obstacle: dict, starts, goals,
                               steps: int, dt: float, switch_step: int, cfg_kwargs: dict | None = None,
                               use_filter: bool = True, workers: int = 2) -> dict:
    """:func:`simulate_unicycle` split over ``workers`` spawned processes (grids loaded from files)."""
    starts, goals = np.asarray(starts, float), np.asarray(goals, float)
    chunks = np.array_split(np.arange(len(starts)), workers)
    parts, reasons = run_jobs(_worker, [(before_path, after_path, config, obstacle, starts[c], goals[c], steps, dt,
                                         switch_step, cfg_kwargs, use_filter) for c in chunks])
    return {key: np.concatenate([p[key] for p in parts]) for key in ("collided", "outside_at_switch", "min_margin")} \
        | {"reasons": reasons}
