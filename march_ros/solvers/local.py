"""Local reachability: update only changed cells and their neighbours."""
from __future__ import annotations

import numpy as np

from ..result import IterationStats, RefineResult
from ..time_integration import tvd_rk_update
from .base import Solver

__all__ = ["LocalReachability"]


class LocalReachability(Solver):
    """Active-set viability iteration (Bansal et al.-style local updates).

    The active set starts at the changed cells (default: every cell whose
    value is above ``-band_below``); each step lowers the cells of the active set
    that still fall faster than ``tol`` (``H_num < -tol``), and the next active
    set is the stencil dilation of those changed cells, excluding cells already
    deeper than ``-band_below`` in the failure set (and, with ``outside_cells``,
    failure-side cells further than that from the kernel, lowered to the band floor
    as the march does). Unlike the march there is no upper band limit: the whole
    safe side keeps being updated while it moves.
    """

    name = "local"

    def run(self, initial_values: np.ndarray, changed: np.ndarray | None = None) -> RefineResult:
        s = self.settings
        t0 = self.now()
        v = self.start(initial_values)
        if changed is None:
            q = self.in_reach(np.flatnonzero(v > -self.below), v)
        else:
            q = self.in_reach(self.evaluator.neighbours(np.flatnonzero(self.check_mask(changed, "changed"))), v)
        kernel = int(np.count_nonzero(v >= 0))
        mark = np.zeros(self.grid.size, dtype=bool)
        stats: list[IterationStats] = []
        bar = self._bar()
        stop = "max_iterations"
        for it in range(int(s.max_iterations)):
            if q.size == 0:
                old = self.deepen(v)  # the boundary steepened past the floor: resolve the new layer too
                if old is None:
                    stop = "converged"
                    break
                q = np.flatnonzero(self.region_mask(v) & (v <= -old))
                continue
            ti = self.now()
            ev = self.evaluator.evaluate(v, q)
            self.require_finite(ev.hamiltonian, q)
            moving = ev.hamiltonian < -s.tol
            moved = q[moving]  # the changed cells: updated, then they and their neighbours stay active
            step = self.time_steps(ev.cfl_rate, moving)
            dt = float(np.min(step)) if np.size(step) else 0.0
            count = q.size
            leaky = int(moved.size)
            if moved.size:
                was_kernel = v[moved] >= 0
                count += tvd_rk_update(v, moved, self.rate, step, s.rk_order,
                                       first_rate=np.minimum(ev.hamiltonian[moving], 0.0))
                left = moved[was_kernel & (v[moved] < 0)]
                kernel -= int(left.size)
                moved = self.leave_tube(v, left, moved, mark)  # cells the shrinking tube leaves: to the floor
            st = IterationStats(it, int(q.size), leaky, int(count), kernel, dt, self.now() - ti)
            stats.append(st)
            self._report(st, bar)
            q = self.band_neighbours(moved, v, np.inf, mark)
        if kernel == 0:
            stop = "empty_kernel"
        return self._finish(v, stop, stats, t0, bar)
