"""Global (warm-startable) HJ reachability: every cell, every step, to convergence."""
from __future__ import annotations

import numpy as np

from ..result import IterationStats, RefineResult
from ..time_integration import tvd_rk_update
from .base import Solver

__all__ = ["GlobalReachability"]


class GlobalReachability(Solver):
    """Vanilla viability iteration on the whole grid, warm-started from given values.

    Converged when, in one step, the kernel did not change and no cell near
    the zero level set (the band ``-band_below < V < eps``) moved faster than ``tol``
    (``max |min(0, H_num)| < tol``; with ``outside_cells`` the band's failure side is the
    tube within that many cells of the kernel, as for the march). Far from the zero level, first-order
    dissipation keeps lowering values for ever, so that region is not judged.
    """

    name = "global"

    def run(self, initial_values: np.ndarray) -> RefineResult:
        s = self.settings
        t0 = self.now()
        v = self.check_values(initial_values).reshape(-1)
        cells = np.arange(self.grid.size, dtype=np.int64)
        step = self.time_steps(self.evaluator.cfl_rates(cells))
        dt = float(np.min(step))
        kernel_mask = v >= 0
        stats: list[IterationStats] = []
        bar = self._bar()
        stop = "max_iterations"
        for it in range(int(s.max_iterations)):
            ti = self.now()
            first = self.rate(v, cells)
            near = self.band_mask(v)
            moving = int(np.count_nonzero(first[near] < -s.tol))
            count = tvd_rk_update(v, cells, self.rate, step, s.rk_order, first_rate=first) + cells.size
            new_kernel = v >= 0
            changed = bool(np.any(new_kernel != kernel_mask))
            kernel_mask = new_kernel
            st = IterationStats(it, int(cells.size), moving, int(count), int(kernel_mask.sum()), dt,
                                self.now() - ti)
            stats.append(st)
            self._report(st, bar)
            if moving == 0 and not changed:
                stop = "converged"
                break
        if not kernel_mask.any():
            stop = "empty_kernel"
        return self._finish(v, stop, stats, t0, bar)
