"""Global (warm-startable) HJ reachability: every cell, every step, to convergence."""
from __future__ import annotations

import numpy as np

from ..certificate import clamped_fast_cells, fast_cells
from ..result import IterationStats, RefineResult
from ..time_integration import euler_update_all, kernel_update, tvd_rk_update
from .base import Solver

__all__ = ["GlobalReachability"]


class GlobalReachability(Solver):
    """Vanilla viability iteration on the whole grid, warm-started from given values.

    Converged when the last step did not change the kernel and, at the values returned, no cell
    above the band floor
    (``V > -band_below``: the whole superlevel set, whatever ``eps`` is) moved faster than
    ``tol`` (``max |min(0, H_num)| < tol``; with ``outside_cells`` the failure side is the
    tube within that many cells of the kernel, as for the march). Cells deeper in the
    failure set are not judged.
    """

    name = "global"

    def run(self, initial_values: np.ndarray) -> RefineResult:
        s = self.settings
        t0 = self.now()
        v = self.start(initial_values)
        cells = np.arange(self.grid.size, dtype=np.int64)
        rates = self.evaluator.cfl_rates(cells)
        self.require_finite(rates, cells, "CFL rates")
        step = self.time_steps(rates)
        dt = float(np.min(step))
        kernel_mask = v >= 0
        stats: list[IterationStats] = []
        bar = self._bar()
        stop = "max_iterations"
        changed = True  # the kernel changed in the previous step (none taken yet)
        tube = None  # the outside_cells tube of kernel_mask when made (_moving), kept while the kernel stays
        for it in range(int(s.max_iterations)):
            ti = self.now()
            ham = self.evaluator.evaluate(v, cells).hamiltonian
            first, inside, side, bad = clamped_fast_cells(ham, v, s.tol, self.below)  # min(0, H) and its split
            if bad:
                self.require_finite(ham, cells)
            moving, tube = self._count_moving(v, inside, side, tube)
            if moving == 0 and not changed and self.deepen(v) is not None:
                moving, tube = self._moving(v, first, tube)  # the floor went down
            if moving == 0 and not changed:  # the values as they are: no judged cell moves
                st = IterationStats(it, int(cells.size), 0, int(cells.size), int(kernel_mask.sum()), 0.0,
                                    self.now() - ti, check=True)
                stats.append(st)
                self._report(st, bar)
                stop = "converged"
                break
            if s.rk_order == 1:  # one compiled pass: the update, the kernel mask and its count
                changed, kernel = euler_update_all(v, first, step, kernel_mask)
                count = cells.size
            else:
                count = tvd_rk_update(v, cells, self.rate, step, s.rk_order, first_rate=first,
                                      whole_grid=True) + cells.size
                changed, kernel = kernel_update(v, kernel_mask)
            if changed:
                tube = None
            st = IterationStats(it, int(cells.size), moving, int(count), kernel, dt, self.now() - ti)
            stats.append(st)
            self._report(st, bar)
        if not kernel_mask.any():
            stop = "empty_kernel"
        return self._finish(v, stop, stats, t0, bar)

    def _moving(self, v: np.ndarray, first: np.ndarray, tube: np.ndarray | None) -> tuple[int, np.ndarray | None]:
        """How many cells of the certified region (:meth:`region_mask`) move faster than ``tol``, and the
        :meth:`kernel_tube` of ``v`` (``tube``: the one kept for this kernel, or None).

        With ``outside_cells``, the failure-side cells among them are tested against the kernel one
        by one (:meth:`in_reach`) while that reads fewer cells than the grid has; only more of them
        make the tube, which is then kept while the kernel stays. The count is the same either way."""
        inside, side = fast_cells(first, v, self.settings.tol, self.below)
        return self._count_moving(v, inside, side, tube)

    def _count_moving(self, v: np.ndarray, inside: int, side: np.ndarray,
                      tube: np.ndarray | None) -> tuple[int, np.ndarray | None]:
        """:meth:`_moving` from the split of the fast cells: ``inside`` of them in the kernel, ``side`` the
        failure-side ones above the floor."""
        if self.reach is None or side.size == 0:
            return inside + int(side.size), tube
        if tube is None and side.size * (2 * self.reach + 1) < self.grid.size:
            return inside + int(self.in_reach(side, v).size), None
        if tube is None:
            tube = self.kernel_tube(v)
        return inside + int(np.count_nonzero(tube[side])), tube
