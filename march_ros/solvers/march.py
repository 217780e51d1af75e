"""HJ Boundary March (Algorithm 1 of the thesis), computed only on Q_k.

    Q_0   = {|V_0| < eps} \\ C        (band: -band_below < V < eps when band_below is set)
    loop: H = H_num(V_k) on Q_k;  Q_k^- = {x in Q_k : H < -tol}
          V_{k+1} = V_k + dt * min(0, H)   on Q_k^- only (TVD-RK stages on Q_k^-)
          Q_{k+1} = dilate(Q_k^-) within {|V_{k+1}| < eps}
    until Q_k^- is empty ("no_leaks"); an empty kernel is a failure ("empty_kernel").

``dilate`` is the cross of the scheme's stencil radius: exactly the cells whose
Hamiltonian can change when Q_k^- changes. Each iteration's time step comes
from the CFL bound of Q_k alone (``time_step: local``: each cell's own bound). Every per-iteration cost is in the number of
cells of Q_k (the kernel count is kept incrementally; the one O(grid) pass per
iteration is a byte scan of the dilation mark).
"""
from __future__ import annotations

import numpy as np

from ..result import IterationStats, RefineResult
from ..time_integration import tvd_rk_update
from .base import Solver

__all__ = ["BoundaryMarch"]


class BoundaryMarch(Solver):
    """Refine a candidate value function by marching its leaky boundary inward."""

    name = "march"

    def run(self, initial_values: np.ndarray, certified: np.ndarray | None = None) -> RefineResult:
        """March from ``initial_values``; ``certified`` is an optional mask C removed from Q_0."""
        s = self.settings
        t0 = self.now()
        v = self.check_values(initial_values).reshape(-1)
        band0 = s.in_band(v)
        if certified is not None:
            band0 &= ~self.check_mask(certified, "certified")
        q = np.flatnonzero(band0)
        kernel = int(np.count_nonzero(v >= 0))
        mark = np.zeros(self.grid.size, dtype=bool)
        stats: list[IterationStats] = []
        bar = self._bar()
        stop = "max_iterations"
        for it in range(int(s.max_iterations)):
            if q.size == 0:
                stop = "no_leaks"
                break
            ti = self.now()
            ev = self.evaluator.evaluate(v, q)
            rate = np.minimum(ev.hamiltonian, 0.0)
            leaky = ev.hamiltonian < -s.tol
            qm = q[leaky]
            count = q.size
            dt = 0.0
            if qm.size:
                step = self.time_steps(ev.cfl_rate, leaky)
                dt = float(np.min(step))
                before = int(np.count_nonzero(v[qm] >= 0))
                count += tvd_rk_update(v, qm, self.rate, step, s.rk_order, first_rate=rate[leaky])
                kernel += int(np.count_nonzero(v[qm] >= 0)) - before
            st = IterationStats(it, int(q.size), int(qm.size), int(count), kernel, dt, self.now() - ti)
            stats.append(st)
            self._report(st, bar)
            if qm.size == 0:
                stop = "no_leaks"
                break
            q = self.evaluator.neighbours_in_band(qm, v, -s.below, s.eps, mark)
        if kernel == 0:
            stop = "empty_kernel"
        return self._finish(v, stop, stats, t0, bar)
