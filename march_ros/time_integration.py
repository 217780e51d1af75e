"""TVD Runge-Kutta updates restricted to a set of cells, and the CFL time step.

The update is done in place on the flat value array: only the given cells
change, and each stage evaluates Hamiltonians only there (so a stage costs
``len(cells)`` Hamiltonians). Orders 1, 2, 3 are the Shu-Osher TVD schemes.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

__all__ = ["tvd_rk_update", "RK_ORDERS", "TIME_STEPS", "cfl_time_step", "local_time_steps"]

RK_ORDERS = (1, 2, 3)

#: ``uniform``: one step per iteration from the CFL bound of the active cells;
#: ``local``: every cell its own CFL step (steady-state iteration: the fixed
#: point, hence the kernel, is the same; intermediate values are not a time slice)
TIME_STEPS = ("uniform", "local")

Rate = Callable[[np.ndarray, np.ndarray], np.ndarray]


def cfl_time_step(cfl: float, cfl_rate: float, max_dt: float | None = None) -> float:
    """``cfl / max(sum_i alpha_i / h_i)``, optionally capped at ``max_dt``."""
    dt = cfl / cfl_rate if cfl_rate > 0 else np.inf
    if max_dt is not None:
        dt = min(dt, max_dt)
    if not np.isfinite(dt):
        raise ValueError("time step: the dynamics are zero everywhere active; set max_dt")
    return float(dt)


def local_time_steps(cfl: float, cfl_rate: np.ndarray, max_dt: float | None = None) -> np.ndarray:
    """Per-cell steps ``cfl / (sum_i alpha_i / h_i)`` (0 where nothing moves), optionally capped."""
    rate = np.asarray(cfl_rate, dtype=float)
    dt = np.divide(cfl, rate, out=np.zeros_like(rate), where=rate > 0)
    if max_dt is not None:
        np.minimum(dt, max_dt, out=dt)
    return dt


def tvd_rk_update(values: np.ndarray, cells: np.ndarray, rate: Rate, dt, order: int,
                  first_rate: np.ndarray | None = None) -> int:
    """Advance ``values`` (flat, in place) at ``cells`` by one TVD-RK step of ``order``.

    ``rate(values, cells)`` returns the time derivative at ``cells``; pass
    ``first_rate`` when the first stage was already evaluated. ``dt`` is a
    number or one step per cell (local time stepping). Returns the
    number of Hamiltonians evaluated here.
    """
    if order not in RK_ORDERS:
        raise ValueError(f"rk_order: must be one of {RK_ORDERS}, got {order!r}")
    count = 0
    if first_rate is None:
        first_rate = rate(values, cells)
        count += cells.size
    v0 = values[cells]
    values[cells] = v0 + dt * first_rate
    if order == 1:
        return count
    k = rate(values, cells)
    count += cells.size
    if order == 2:
        values[cells] = 0.5 * v0 + 0.5 * (values[cells] + dt * k)
        return count
    values[cells] = 0.75 * v0 + 0.25 * (values[cells] + dt * k)
    k = rate(values, cells)
    count += cells.size
    values[cells] = v0 / 3.0 + (2.0 / 3.0) * (values[cells] + dt * k)
    return count
