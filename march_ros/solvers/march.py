"""HJ Boundary March (Algorithm 1 of the thesis), computed only on Q_k.

    Q_0   = {|V_0| < eps} \\ C        (band: -band_below < V < eps when band_below is set)
    loop: H = H_num(V_k) on Q_k;  Q_k^- = {x in Q_k : H < -tol}
          V_{k+1} = V_k + dt * min(0, H)   on Q_k^- only (TVD-RK stages on Q_k^-)
          Q_{k+1} = dilate(Q_k^-) within {|V_{k+1}| < eps}
    until Q_k^- is empty ("no_leaks"); an empty kernel is a failure ("empty_kernel").

``dilate`` is the cross of the scheme's stencil radius: exactly the cells whose
Hamiltonian can change when Q_k^- changes. With ``halo`` set smaller, the march
first dilates by that radius (fewer cells re-checked per iteration); when that
finds no leaks, every band cell is evaluated once (an iteration of its own in the
stats) and the march goes on from the leaky ones with the full radius, so it
stops on the same condition: no band cell leaks. Each iteration's time step comes
from the CFL bound of Q_k alone (``time_step: local``: each cell's own bound). Every per-iteration cost is in the number of
cells of Q_k (the kernel count is kept incrementally; the one O(grid) pass per
iteration is a byte scan of the dilation mark).
"""
from __future__ import annotations

import numpy as np

from ..result import IterationStats, RefineResult
from ..time_integration import euler_update_leaky, tvd_rk_update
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
        if certified is not None:
            certified = self.check_mask(certified, "certified")
        q = self._band_cells(v, certified)
        kernel = int(np.count_nonzero(v >= 0))
        mark = np.zeros(self.grid.size, dtype=bool)
        stats: list[IterationStats] = []
        bar = self._bar()
        stop = "max_iterations"
        halo = self.evaluator.radius if s.halo is None else min(int(s.halo), self.evaluator.radius)
        for it in range(int(s.max_iterations)):
            if q.size == 0 and halo < self.evaluator.radius:
                q, halo = self._recheck_band(v, certified, it, kernel, stats, bar), self.evaluator.radius
                continue
            if q.size == 0:
                stop = "no_leaks"
                break
            ti = self.now()
            ev = self.evaluator.evaluate(v, q)
            if s.rk_order == 1:  # the common steady-state setting: one compiled pass
                qm, gained, dt = euler_update_leaky(v, q, ev.hamiltonian, ev.cfl_rate, s.tol, s.cfl, s.max_dt,
                                                    s.time_step == "local")
                stages = 0
            else:
                qm, gained, dt, stages = self._rk_step(v, q, ev)
            kernel += gained
            st = IterationStats(it, int(q.size), int(qm.size), int(q.size + stages), kernel, dt, self.now() - ti)
            stats.append(st)
            self._report(st, bar)
            if qm.size == 0 and halo < self.evaluator.radius:
                q = np.zeros(0, dtype=np.int64)  # the next iteration re-checks the whole band
                continue
            if qm.size == 0:
                stop = "no_leaks"
                break
            q = self.evaluator.neighbours_in_band(qm, v, -s.below, s.eps, mark, radius=halo)
        if kernel == 0:
            stop = "empty_kernel"
        return self._finish(v, stop, stats, t0, bar)

    def _rk_step(self, v, q, ev):
        """TVD-RK step of any order on the leaky cells of ``q`` (first stage: ``ev``).

        Returns ``(leaky cells, change of the kernel count, smallest dt, Hamiltonians of the later stages)``."""
        s = self.settings
        leaky = ev.hamiltonian < -s.tol
        qm = q[leaky]
        if qm.size == 0:
            return qm, 0, 0.0, 0
        step = self.time_steps(ev.cfl_rate, leaky)
        before = int(np.count_nonzero(v[qm] >= 0))
        stages = tvd_rk_update(v, qm, self.rate, step, s.rk_order, first_rate=np.minimum(ev.hamiltonian[leaky], 0.0))
        return qm, int(np.count_nonzero(v[qm] >= 0)) - before, float(np.min(step)), stages

    def _band_cells(self, v: np.ndarray, certified: np.ndarray | None) -> np.ndarray:
        """Flat cells of the band of ``v`` that are not in C (Q_0, and the whole-band re-check)."""
        band = self.settings.in_band(v)
        if certified is not None:
            band &= ~certified
        return np.flatnonzero(band)

    def _recheck_band(self, v, certified, it, kernel, stats, bar) -> np.ndarray:
        """Evaluate every band cell (not in C) once; return the leaky ones (one stats row)."""
        s = self.settings
        ti = self.now()
        cells = self._band_cells(v, certified)
        ham = self.evaluator.evaluate(v, cells).hamiltonian if cells.size else np.zeros(0)
        leaky = cells[ham < -s.tol]
        st = IterationStats(it, int(cells.size), int(leaky.size), int(cells.size), kernel, 0.0, self.now() - ti)
        stats.append(st)
        self._report(st, bar)
        return leaky
