"""HJ Boundary March (Algorithm 1 of the thesis), computed only on Q_k.

    Q_0   = {|V_0| < eps} \\ C        (band: -band_below < V < eps when band_below is set)
    loop: H = H_num(V_k) on Q_k;  Q_k^- = {x in Q_k : H < -tol}
          V_{k+1} = V_k + dt * min(0, H)   on Q_k^- only (TVD-RK stages on Q_k^-)
          Q_{k+1} = dilate(Q_k^-) within {V_{k+1} > -band_below}
    until Q_k^- is empty; then the sweep: every cell of {V > -band_below} \\ C
    not evaluated so far (the cells above the band), and the layer a deeper floor adds
    when the boundary steepened past it; the march goes on from any leaky cell it
    finds and stops ("no_leaks") when nothing leaks; an empty kernel is a failure
    ("empty_kernel").

``eps`` only chooses Q_0: the dilation is not cut off above (a cell of any value
whose stencil holds a lowered cell is evaluated), and the sweep evaluates the
superlevel cells that were never reached, so a candidate that is wrong deep
inside (or a kernel that must shrink by more than ``eps``) is found and marched
too. At the stop every cell of ``{V > -band_below} \\ C`` has been evaluated
non-leaky and nothing its Hamiltonian reads has changed since: the condition the
certificate checks (:mod:`march_ros.certificate`).

With ``outside_cells`` the band on the failure side is also a tube: a cell with
V < 0 stays in it only while a kernel cell lies within that many cells. The
kernel only shrinks, so the tube only shrinks; a cell it leaves is lowered to the
band floor and counts as lowered (its neighbours are re-evaluated and checked),
and each candidate set is filtered in its own size.

``dilate`` is the cross of the scheme's stencil radius: exactly the cells whose
Hamiltonian can change when Q_k^- changes. With ``halo`` set smaller, the march
dilates by that radius (fewer cells re-checked per iteration); when that finds no
leaks, the next iteration is a *check*: Q = the cells whose stencil (full radius)
holds a cell lowered since they were last evaluated. Every other evaluated cell was
non-leaky and nothing its Hamiltonian reads has changed since, so a check with no
leaky cell means no evaluated cell leaks. A check with leaky cells updates them
like any iteration and the radius-``halo`` march goes on. Each iteration's time
step comes from the CFL bound of Q_k alone (``time_step: local``: each cell's own
bound). Every per-iteration cost is in the number of cells of Q_k (the kernel count
is kept incrementally; the grid-sized passes are the byte scan of the dilation
mark, or for a set of 1/8 of the grid or more the dense dilation, one scan of the
per-cell flags per check and per epoch of 255 iterations, and one scan of the grid
for the sweep). The bookkeeping is three bytes per cell
(:class:`~march_ros.dilation.CellFlags`: flags for evaluated, stale, lowered since
the last check, and one-byte stamps of the last evaluation and lowering within an
epoch of iterations) besides the values and the dilation's byte mark; an iteration
writes one stamp per evaluated and lowered cell.
"""
from __future__ import annotations

import numpy as np

from .. import dilation
from ..result import IterationStats, RefineResult
from ..time_integration import euler_update_leaky, tvd_rk_update
from .base import Solver

__all__ = ["BoundaryMarch", "FLOAT32_MIN_CELLS"]

#: ``precision: float32``: the float32 phase lasts while the active sets hold at least this many cells (smaller
#: ones cost about as much in float64, and the march's tail of small sets is shorter in float64)
FLOAT32_MIN_CELLS = 50_000


class BoundaryMarch(Solver):
    """Refine a candidate value function by marching its leaky boundary inward."""

    name = "march"

    def run(self, initial_values: np.ndarray, certified: np.ndarray | None = None,
            warm_from: np.ndarray | None = None, warm_floor: float | None = None) -> RefineResult:
        """March from ``initial_values``; ``certified`` is an optional mask C (e.g. oracle-certified
        cells) removed from Q_0: those cells are evaluated later, by a dilation or the sweep, like
        the cells above the band, so the result does not rest on the oracle.

        ``warm_from``: values that passed the certificate with these settings and band floor
        ``warm_floor`` (e.g. the grid in use before an obstacle was added; ``initial_values`` is then
        ``min(warm_from, l_new)``). Q_0 is the cells that differ from it and the cells whose stencil
        holds one; every other cell above the old floor read only unchanged values when it was
        certified, so it counts as evaluated non-leaky and the sweep skips it. The result is
        certified afresh by the caller like any other."""
        s = self.settings
        t0 = self.now()
        v = self.start(initial_values)
        if certified is not None:
            certified = self.check_mask(certified, "certified")
        prev = None if warm_from is None else self.check_values(warm_from).reshape(-1)
        mark = np.zeros(self.grid.size, dtype=bool)
        q = self._band_cells(v, certified) if prev is None else self._changed_cells(v, prev, certified, mark)
        kernel = int(np.count_nonzero(v >= 0))
        stats: list[IterationStats] = []
        bar = self._bar()
        stop = "max_iterations"
        radius = self.evaluator.radius
        halo = radius if s.halo is None else min(int(s.halo), radius)
        small = halo < radius
        # per cell a flag byte (evaluated yet, stale, lowered since the last check) and the iterations of
        # its last evaluation and lowering within an epoch (dilation.CellFlags)
        flags = dilation.CellFlags(self.grid, radius)
        if prev is not None:  # the cells certified before count as evaluated; the changed ones as lowered
            flags.evaluated(np.flatnonzero(prev > -(self.below if warm_floor is None else float(warm_floor))))
            if small:
                flags.lowered(np.flatnonzero(v != prev))
        check = True  # Q_0 evaluates the whole band
        # the common steady-state setting: the RK1 step is one compiled pass that also writes the flags
        rk1 = s.rk_order == 1
        # precision float32: float32 Hamiltonians while the sets are large, until the march would stop; ``pending``:
        # some cell's last evaluation was in float32, so the whole region is evaluated in float64 (_to_float64)
        # before the march may stop
        single = s.precision == "float32"
        pending = False
        try:
            for it in range(int(s.max_iterations)):
                if q.size == 0 and not check:  # the small-halo march found no leaks: check what it may have missed
                    q = self._check_cells(v, mark, flags)
                    check = True
                if q.size == 0:  # nothing leaks among the evaluated cells: the sweep evaluates the rest
                    q, check = self._sweep(v, flags), True
                if single and (q.size == 0 or q.size < FLOAT32_MIN_CELLS):  # the float32 phase ends
                    single = False
                if pending and not single:  # every cell of the region again, in float64
                    q, check, pending = self._to_float64(v), True, False
                if q.size == 0:  # an empty band or check and an empty sweep: nothing left that can leak
                    stop = "no_leaks"
                    break
                ti = self.now()
                self.evaluator.single = single
                ev = self.evaluator.evaluate(v, q)
                if single and not np.isfinite(np.sum(ev.hamiltonian)):  # float32 overflowed: float64 from here on
                    single = self.evaluator.single = False
                    if pending:  # (a superset of q)
                        q, check, pending = self._to_float64(v), True, False
                    ev = self.evaluator.evaluate(v, q)
                pending = pending or single
                self.evaluator.single = False  # the later stages of RK2 and RK3 (Solver.rate) in float64
                before = v[q] if self.reach is not None else None  # (a copy) to find the cells that leave the kernel
                if rk1:
                    qm, gained, dt = euler_update_leaky(v, q, ev.hamiltonian, ev.cfl_rate, s.tol, s.cfl, s.max_dt,
                                                        s.time_step == "local", marks=flags.iteration_marks(small),
                                                        non_finite=self.require_finite)
                    stages = 0
                else:
                    self.require_finite(ev.hamiltonian, q)
                    qm, gained, dt, stages = self._rk_step(v, q, ev)
                kernel += gained
                leaky = int(qm.size)
                if before is not None and gained < 0:  # cells left the kernel: the tube shrinks
                    tube = self.leave_tube(v, q[(before >= 0) & (v[q] < 0)], qm, mark)
                    if tube is not qm and small and rk1:  # the cells lowered to the floor are lowered too
                        flags.lowered(tube)
                    qm = tube
                if not rk1:
                    flags.evaluated(q)
                    if small:
                        flags.lowered(qm)
                st = IterationStats(it, int(q.size), leaky, int(q.size + stages), kernel, dt, self.now() - ti,
                                    check=check, precision="float32" if single else "float64")
                stats.append(st)
                self._report(st, bar)
                if qm.size == 0 and check:  # no evaluated cell leaks: stop unless the sweep finds cells to evaluate
                    q = self._sweep(v, flags)
                    if q.size == 0 and pending:  # the float32 phase's stop is not the march's: float64 from here
                        q, single, pending = self._to_float64(v), False, False
                    if q.size == 0:
                        stop = "no_leaks"
                        break
                    continue
                q = self.band_neighbours(qm, v, np.inf, mark, radius=halo)
                check = not small  # with the full radius every iteration is a check
        finally:
            self.evaluator.single = False
            self.evaluator.release_float32()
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
        """Flat cells of the band of ``v`` that are not in C (Q_0)."""
        band = self.band_mask(v)
        if certified is not None:
            band &= ~certified
        return np.flatnonzero(band)

    def _changed_cells(self, v: np.ndarray, prev: np.ndarray, certified: np.ndarray | None,
                       mark: np.ndarray) -> np.ndarray:
        """Q_0 of a warm start: the cells above the floor that differ from ``prev`` and the cells whose
        stencil holds one (not in C)."""
        changed = np.flatnonzero(v != prev)
        if changed.size == 0:
            return changed
        near = self.band_neighbours(changed, v, np.inf, mark)
        mark[near] = True  # the union, sorted, in the grid's size (no sort of the two lists)
        mark[changed[self.region_mask(v)[changed]]] = True
        if certified is not None:
            mark &= ~certified.reshape(-1)
        cells = np.flatnonzero(mark)
        mark[cells] = False
        return cells

    def _to_float64(self, v: np.ndarray) -> np.ndarray:
        """The end of the float32 phase (``precision: float32``): every cell of the certified region,
        to be evaluated in float64, so that each holds a float64 Hamiltonian computed after its last
        float32 one (a float32 non-leaky cell may leak in float64; the march goes on from any that do)."""
        return np.flatnonzero(self.region_mask(v))

    def _sweep(self, v: np.ndarray, flags: dilation.CellFlags):
        """The sweep: the cells of the certified region (``V > -below``, the tube, C included) never
        evaluated yet, i.e. the superlevel cells above the band that no dilation reached. When the
        boundary has steepened past the band floor (:meth:`deepen`), the floor goes down and the
        cells of the new layer are evaluated too. The march stops at a sweep that finds nothing
        to evaluate (after the first, only a deeper floor adds cells)."""
        old = self.deepen(v)
        region = self.region_mask(v)
        todo = region & flags.never_evaluated()
        if old is not None:
            todo |= region & (v <= -old)
        return np.flatnonzero(todo)

    def _check_cells(self, v, mark, flags: dilation.CellFlags) -> np.ndarray:
        """The cells above the band floor whose full-radius stencil holds a cell lowered
        since the cell was last evaluated (candidates: the stencil-radius dilation of the cells
        lowered since the previous check, the check iteration included)."""
        cells = self.band_neighbours(flags.take_lowered(), v, np.inf, mark)
        return flags.stale(cells)
