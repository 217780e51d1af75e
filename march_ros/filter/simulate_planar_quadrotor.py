"""In-process planar-quadrotor (6-D) closed loop with the real SafetyFilter (no ROS).

The 6-D counterpart of :mod:`march_ros.filter.simulate_quadcopter`: the plant step is the RK4
step of march_ros/plants/planar_quadrotor.py and the nominal law the aggressive corner-to-corner
law of march_ros/nominal_controllers/planar_quadrotor.py. A violation is the state leaving the box
``x_min <= x <= x_max, z_min <= z <= z_max`` at any step. Used by
test/filter/test_planar_quadrotor_monte_carlo.py.
"""
from __future__ import annotations

import numpy as np

from ..value_grid import ValueGrid
from .safety_filter import FilterConfig, SafetyFilter

__all__ = ["simulate_planar_quadrotor_unfiltered", "simulate_planar_quadrotor_filtered"]


def _box(vg: ValueGrid):
    from ..systems.planar_quadrotor import PlanarQuadrotor

    p = {**PlanarQuadrotor.default_params, **(vg.system_params or {})}
    return PlanarQuadrotor(**p)


def simulate_planar_quadrotor_unfiltered(vg: ValueGrid, starts, phases, steps: int, dt: float,
                                         nominal_params: dict | None = None) -> dict:
    """The aggressive nominal law straight to the plant, vectorised over the starts."""
    from ..nominal_controllers.planar_quadrotor import planar_quadrotor_nominal_control_batch
    from ..plants.planar_quadrotor import planar_quadrotor_step_batch

    params = dict(vg.system_params or {})
    system = _box(vg)
    x = np.array(starts, dtype=float)
    ph = np.asarray(phases, dtype=float)
    low = system.failure_margin([x[:, i] for i in range(6)])
    for k in range(steps):
        u = planar_quadrotor_nominal_control_batch(x, k * dt + ph, {**params, **(nominal_params or {})})
        x = planar_quadrotor_step_batch(x, u, dt, params)
        low = np.minimum(low, system.failure_margin([x[:, i] for i in range(6)]))
    viol = low < 0
    return {"violating_starts": int(viol.sum()), "violating": viol, "min_margin": low, "steps": steps * len(x)}


def simulate_planar_quadrotor_filtered(vg: ValueGrid, starts, phases, steps: int, dt: float,
                                       config: FilterConfig | None = None,
                                       nominal_params: dict | None = None) -> dict:
    """Each start through nominal -> SafetyFilter.filter -> clamp -> RK4 plant step, ``steps`` times."""
    from ..nominal_controllers.planar_quadrotor import planar_quadrotor_nominal_control
    from ..plants.planar_quadrotor import planar_quadrotor_step

    params = dict(vg.system_params or {})
    system = _box(vg)
    cfg = config or FilterConfig(system="planar_quadrotor", system_params=params)
    sf = SafetyFilter(cfg, vg)
    ulo, uhi = np.asarray(vg.control_lo, dtype=float), np.asarray(vg.control_hi, dtype=float)
    n = len(starts)
    low = np.full(n, np.inf)
    first_viol_step = np.full(n, -1)
    reasons: dict[str, int] = {}
    npar = {**params, **(nominal_params or {})}
    for i in range(n):
        x = tuple(float(v) for v in starts[i])
        for k in range(steps):
            un = planar_quadrotor_nominal_control(x, k * dt + float(phases[i]), npar)
            d = sf.filter(np.array(x), un, 0.0)
            reasons[d.reason] = reasons.get(d.reason, 0) + 1
            x = planar_quadrotor_step(x, np.clip(d.u_safe, ulo, uhi), dt, params)
            m = float(system.failure_margin([np.array(v) for v in x]))
            low[i] = min(low[i], m)
            if m < 0 and first_viol_step[i] < 0:
                first_viol_step[i] = k + 1
    viol = first_viol_step >= 0
    return {"violating_starts": int(viol.sum()), "violating": viol, "min_margin": low,
            "first_violation_step": first_viol_step, "reasons": reasons,
            "interventions": sf.interventions, "fallbacks": sf.fallbacks, "steps": steps * n}
