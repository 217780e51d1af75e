"""Independent certificate of a value grid: Hamiltonians recomputed on every cell it depends on.

The cells checked are the *certified region*: the whole zero superlevel set
``{V >= 0}`` and the failure side above the band floor ``-below < V < 0`` (with
``outside_cells``, only the failure-side cells within that many cells of the
kernel), which holds every cell the kernel's stencils read that a solver
resolves. There is no upper limit: a leaky cell deep inside the kernel fails the
certificate however thin the band a solver used, so a certificate cannot be made
to pass by giving it a thinner band: a failure side shallower than the stencil
reaches at the boundary's slope (:func:`failure_side_depth`) fails it too. Leaky
cells are reported inside the band (``V < eps``) and above it separately; a
non-finite value or Hamiltonian fails it.
"""
from __future__ import annotations

import itertools
import math

import numpy as np

from .dilation import near_kernel_mask
from .dynamics import ControlAffineDynamics
from .flat_leaks import zero_level_steepness
from .grid import Grid
from .hamiltonian import HamiltonianEvaluator
from .result import TOL_RATE_FRACTION, Certificate

try:
    import numba as nb
except ImportError:  # pragma: no cover
    nb = None

__all__ = ["certify", "certified_region", "fast_cells", "clamped_fast_cells", "failure_side_depth", "boundary_slope", "rate_scale", "flat_leaky_cells",
           "TOL_RATE_FRACTION", "certificate_settings", "certify_value_grid",
           "constraint_margin", "edge_exits", "IncrementalCertifier", "certifier_key"]


def certified_region(grid: Grid, values: np.ndarray, below: float, outside_cells: int | None = None,
                     tube: np.ndarray | None = None) -> np.ndarray:
    """Mask of the cells a certified ``values`` must hold non-leaky: ``V >= 0``, and ``-below < V < 0``
    (within ``outside_cells`` cells of a kernel cell when that is set).

    ``tube``: ``near_kernel_mask(grid, outside_cells, values)`` when the caller has it already (a solver
    keeps it while the kernel stays); computed here otherwise."""
    v = np.asarray(values, dtype=np.float64)
    failure_side = (v < 0) & (v > -float(below))
    if outside_cells is not None:
        if tube is None:
            tube = near_kernel_mask(grid, int(outside_cells), v)
        failure_side &= tube.reshape(v.shape)
    return (v >= 0) | failure_side


def fast_cells(rate: np.ndarray, values: np.ndarray, tol: float, below: float) -> tuple[int, np.ndarray]:
    """The cells of the whole grid that move faster than ``tol`` (``rate < -tol``; flat ``rate`` and
    ``values`` of every cell), split as :func:`certified_region` splits the region: how many lie in
    the kernel (``V >= 0``), and which lie on the failure side above the floor (``-below < V < 0``;
    sorted flat indices). The ``outside_cells`` test of the latter is the caller's, so that a few of
    them cost a few cross tests instead of the tube of the whole kernel. A NaN rate is not fast, a
    rate of ``-inf`` is (the comparison decides, as numpy's would)."""
    _, inside, side, _ = _split_fast(rate, values, tol, below, False)
    return inside, side


def _clamped_fast_cells_py(ham, v, tol, below, check_finite, first, side):
    """``first = min(ham, 0)`` written as it goes (numpy's ``minimum``: ``+0`` for ``-0``); the cells
    with ``first < -tol`` counted where ``V >= 0`` and written to ``side`` where ``-below < V < 0``.
    Returns the two counts and, with ``check_finite``, how many ``ham`` are not finite (those count
    as not moving; without it they go through the comparison like any other value)."""
    inside = 0
    k = 0
    bad = 0
    for c in range(v.size):
        h = ham[c]
        if check_finite and not np.isfinite(h):
            bad += 1
            first[c] = h
            continue
        r = h if h < 0.0 else 0.0
        first[c] = r
        if r < -tol:
            x = v[c]
            if x >= 0:
                inside += 1
            elif x > -below:
                side[k] = c
                k += 1
    return inside, k, bad


_clamped_fast_cells = nb.njit(cache=True)(_clamped_fast_cells_py) if nb is not None else None


def _one_edge_loss_py(b, coef, const, ulo, uhi, out):
    """The fractional knapsack of :func:`restricted_control_loss` for cells on one edge, cell by cell:
    ``out[t]`` = what ``max b[t].u`` over the box loses under ``coef[t].u + const[t] <= 0``."""
    m, nu = b.shape
    red = np.empty(nu)
    cost = np.empty(nu)
    ratio = np.empty(nu)
    order = np.empty(nu, dtype=np.int64)
    for t in range(m):
        excess = 0.0
        for j in range(nu):
            bb, aa = b[t, j], coef[t, j]
            if bb > 0:
                u0 = uhi[j]
            elif bb < 0:
                u0 = ulo[j]
            else:
                u0 = ulo[j] if aa > 0 else uhi[j]
            other = ulo[j] if u0 == uhi[j] else uhi[j]
            excess += aa * u0
            red[j] = aa * (u0 - other)  # how much moving u_j to its other bound lowers the outward speed
            cost[j] = bb * (u0 - other)  # and what it costs in b.u (>= 0)
            ratio[j] = cost[j] / red[j] if red[j] > 0 else np.inf
        rem = excess + const[t]
        rem = rem if rem > 0 else 0.0
        lost = 0.0
        for i in range(nu):  # the controls by cost per unit of outward speed (insertion sort, ties by index)
            order[i] = i
            k = i
            while k > 0 and ratio[order[k - 1]] > ratio[order[k]]:
                order[k - 1], order[k] = order[k], order[k - 1]
                k -= 1
        for k in range(nu):
            j = order[k]
            rj = red[j]
            take = 0.0
            if rj > 0:
                take = rem / rj
                take = 0.0 if take < 0 else (1.0 if take > 1 else take)
            lost += take * cost[j]
            rem -= take * rj
        out[t] = lost


_one_edge_loss = nb.njit(cache=True, nogil=True)(_one_edge_loss_py) if nb is not None else None


def _split_fast(ham, values, tol, below, check_finite):
    """:func:`_clamped_fast_cells_py` on flat float64 copies: ``(first, inside, side, bad)``."""
    ham = np.ascontiguousarray(ham, dtype=np.float64).reshape(-1)
    v = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
    if _clamped_fast_cells is None:  # pragma: no cover
        first = np.minimum(ham, 0.0)
        finite = np.isfinite(ham) if check_finite else np.ones(ham.size, dtype=bool)
        fast = finite & (first < -tol)
        side = np.flatnonzero(fast & (v < 0) & (v > -below))
        return first, int(np.count_nonzero(fast & (v >= 0))), side, int(np.count_nonzero(~finite))
    first = np.empty(v.size)
    side = np.empty(v.size, dtype=np.int64)
    inside, k, bad = _clamped_fast_cells(ham, v, float(tol), float(below), bool(check_finite), first, side)
    return first, int(inside), side[:k], int(bad)


def clamped_fast_cells(hamiltonian: np.ndarray, values: np.ndarray, tol: float,
                       below: float) -> tuple[np.ndarray, int, np.ndarray, int]:
    """:func:`fast_cells` of ``min(0, H)`` in the same pass that computes it, for the global solver's
    step: ``(min(0, H), cells in the kernel, failure-side cells, non-finite H)``. With any non-finite H
    the caller raises (the other results are then not to be used)."""
    return _split_fast(hamiltonian, values, tol, below, True)


def certify(grid: Grid, dynamics: ControlAffineDynamics, values: np.ndarray, scheme: str = "weno5",
            eps: float = 1.0, tol: float = 1e-3, boundary: str = "linear",
            exclude: np.ndarray | None = None, below: float | None = None,
            dissipation: str = "auto", outside_cells: int | None = None,
            constraint: np.ndarray | None = None) -> Certificate:
    """Count the cells of the certified region whose numerical Hamiltonian is below ``-tol``.

    ``constraint``: the failure margin ``l`` on the grid (``l < 0`` is the failure set); a kernel
    cell with ``l < 0`` fails the certificate (the safe set must lie inside the constraint set;
    a flat plateau of positive values over failure states has no leaky cell). A kernel cell on a
    non-periodic edge of the grid where every admissible control leaves the grid fails it too
    (:func:`edge_exits`: the ghost values past the edge say nothing about the states beyond it).

    ``below`` (default ``eps``) is the depth of the failure side that is checked; ``eps`` only
    splits the count into leaky cells inside the band (``V < eps``) and above it.
    ``outside_cells`` limits the failure side to cells within that many cells of a kernel cell,
    as the solvers' setting of that name does. ``exclude`` (e.g. oracle-certified cells) are not
    counted. The failure side must be at least :func:`failure_side_depth` deep (else it fails,
    saying so). It shares no state with the solver that made ``values``: every cell of the region
    is evaluated afresh, with the given scheme, dissipation and tolerance.
    """
    v, flat, cells, excluded, nonfinite_values, below = _region(grid, values, eps, below, outside_cells, exclude)
    ev = HamiltonianEvaluator(grid, dynamics, scheme, boundary, dissipation=dissipation)
    ham = ev.evaluate(flat, cells).hamiltonian if cells.size else np.zeros(0)
    return _assemble(grid, v, flat, cells, ham, ev.radius, scheme, eps, tol, below, outside_cells, excluded,
                     nonfinite_values, constraint, _edge_analysis(grid, dynamics, v), ev)


def _region(grid: Grid, values, eps, below, outside_cells, exclude):
    """The values (shaped and flat), the sorted flat cells of the certified region (``exclude``
    removed), how many were excluded, how many values are not finite, and ``below``."""
    v = np.asarray(values, dtype=np.float64)
    if v.shape != grid.shape:
        raise ValueError(f"values: shape {v.shape} does not match grid shape {grid.shape}")
    below = float(eps if below is None else below)
    nonfinite_values = int(np.count_nonzero(~np.isfinite(v)))
    region = certified_region(grid, np.where(np.isfinite(v), v, -np.inf), below, outside_cells)
    excluded = 0
    if exclude is not None:
        ex = np.asarray(exclude, dtype=bool) & region
        excluded = int(ex.sum())
        region &= ~ex
    cells = np.flatnonzero(region.reshape(-1))
    flat = np.ascontiguousarray(v).reshape(-1)
    return v, flat, cells, excluded, nonfinite_values, below


def _assemble(grid: Grid, v, flat, cells, ham, radius: int, scheme, eps, tol, below, outside_cells, excluded,
              nonfinite_values, constraint, edges, ev) -> Certificate:
    """The certificate from the Hamiltonians ``ham`` of the region's ``cells``, the edge analysis ``edges``
    (:func:`_edge_analysis`) and the evaluator ``ev`` (shared by :func:`certify` and
    :class:`IncrementalCertifier`, so both count alike)."""
    unverified, undecided = -1, ""  # -1: not decided, for the reason ``undecided``
    edge_cells = edges["cells"]
    if edge_cells.size == 0 or not np.any(edges["leaves"] & ~edges["forced"]):
        unverified = 0
    elif ev.dissipation != "llf":  # the restricted control term is that of the local LF Hamiltonian
        undecided = f"dissipation {ev.dissipation}: set solver.dissipation: llf"
    elif ev.boundary != "linear":  # the ghost values bend away from zero: a kink at the edge that the
        # dissipation term reads as a valley, and which can hold V up there
        undecided = f"boundary {ev.boundary}: set solver.boundary: linear"
    else:
        at = np.searchsorted(cells, edge_cells)  # kernel cells lie in the region
        if np.all(at < cells.size) and np.array_equal(cells[np.minimum(at, cells.size - 1)], edge_cells):
            unverified = edge_unverified(edges, ham[at], ev.derivatives(flat, edge_cells), tol)
        else:
            undecided = "some are excluded from the check: do not exclude kernel cells on the grid's edges"
    slope = boundary_slope(grid, np.where(np.isfinite(v), v, 0.0))
    needed = depth_cells(radius) * slope
    scale = rate_scale(ev, flat, slope)  # (a NaN or infinite value is never within one slope of zero)
    flat_leaky = flat_leaky_cells(grid, ev, flat, cells, ham, tol) if cells.size else 0
    unsafe = 0
    if constraint is not None:
        lc = np.broadcast_to(np.asarray(constraint, dtype=np.float64), v.shape)
        unsafe = int(np.count_nonzero((v >= 0) & ~(lc >= 0)))
    bad = ~np.isfinite(ham)
    leaky = (ham < -tol) | bad  # a NaN Hamiltonian is never "not leaky"
    above = flat[cells] >= eps
    return Certificate(band_cells=int(cells.size), leaky_cells=int(np.count_nonzero(leaky)),
                       min_hamiltonian=float(np.nanmin(ham)) if ham.size and not bad.all() else 0.0,
                       tol=float(tol), eps=float(eps), scheme=scheme, excluded_cells=excluded,
                       below=below, outside_cells=None if outside_cells is None else int(outside_cells),
                       leaky_in_band=int(np.count_nonzero(leaky & ~above)),
                       leaky_above_band=int(np.count_nonzero(leaky & above)),
                       nonfinite_cells=int(np.count_nonzero(bad)) + nonfinite_values,
                       kernel_cells=int(np.count_nonzero(v >= 0)), depth_needed=float(needed),
                       unsafe_kernel_cells=unsafe, constraint_checked=constraint is not None,
                       edge_kernel_cells=edges["n"], edge_exit_cells=int(np.count_nonzero(edges["leaves"])),
                       forced_exit_cells=int(np.count_nonzero(edges["forced"])),
                       forced_exit_edges=[list(e) for e in edges["detail"]], edge_unverified_cells=unverified,
                       edge_undecided=undecided, rate_scale=scale, flat_leaky_cells=flat_leaky)


def _box_points(ulo: np.ndarray, uhi: np.ndarray) -> list[np.ndarray]:
    """Candidate controls of the box: its centre and, with at most 4 controls, its vertices."""
    points = [0.5 * (ulo + uhi)]
    if ulo.size <= 4:
        points += [np.array(vtx) for vtx in itertools.product(*zip(ulo, uhi))]
    return points


def _stays_in(edges: list, n: int, u: np.ndarray) -> np.ndarray:
    """Of the ``n`` edge cells, those where control ``u`` (one for all, or one row per cell) keeps every
    outward speed of every edge they lie on at or below 0 (``edges``: :func:`_edge_analysis`'s per-edge
    tuples)."""
    ok = np.ones(n, dtype=bool)
    for _d, _sign, at, coef, const, _low, _high in edges:
        speed = coef @ u if u.ndim == 1 else np.einsum("ij,ij->i", coef, u[at])
        ok[at] &= speed + const <= 0
    return ok


def _corner_rows(edges: list, c: int) -> tuple[np.ndarray, np.ndarray]:
    """The half-spaces ``A u <= b`` that keep edge cell ``c`` (a position in the edge cells) from leaving
    through each edge it lies on (``edges``: :func:`_edge_analysis`'s per-edge tuples)."""
    rows_a, rows_b = [], []
    for _d, _sign, at, coef, const, _low, _high in edges:
        i = np.searchsorted(at, c)
        if i < at.size and at[i] == c:
            rows_a.append(coef[i])
            rows_b.append(-const[i])
    return np.array(rows_a), np.array(rows_b)


def _edge_analysis(grid: Grid, dynamics: ControlAffineDynamics, values: np.ndarray) -> dict:
    """The kernel cells (``V >= 0``) on a non-periodic edge of the grid, and whether the system can stay
    in the grid there. The certificate's Hamiltonians read ghost values past an edge (the ``boundary``
    continuation) that say nothing about the states beyond it, so the grid can show such a cell safe
    only while some admissible control keeps the state from leaving through that edge. For each edge
    cell and each edge ``e`` it lies on (axis ``d``, outward sign ``s``), the outward speed is
    ``s (f_d + g_d u + k_d w)``; the worst disturbance ``w`` pushes it out. A cell is **forced out**
    when no control of the box keeps every outward speed ``<= 0``: on one edge
    ``s f_d + min_u s g_d u + max_w s k_d w > 0``; at a corner (several edges) the same as a linear
    feasibility problem (a witness control first, then ``scipy.optimize.linprog``). Returns a dict:
    ``n`` edge kernel cells, their sorted flat ``cells``, ``count`` (edges each lies on), ``edges`` (per
    edge: axis, sign, positions in ``cells``, coefficients of u, constant, least and largest outward
    speed), the masks ``forced`` and ``leaves`` (some control or disturbance leaves; forced cells
    included), ``detail`` (as :func:`edge_exits` gives it), and ``g``, ``ulo``, ``uhi`` at the cells
    (None when there is none)."""
    v = np.asarray(values, dtype=np.float64).reshape(grid.shape)
    on = []  # per non-periodic edge: (axis, sign, sorted flat cells of the kernel on it); only edge slices are read
    for d in range(grid.ndim):
        if grid.periodic[d]:
            continue
        for sign, index in ((-1, 0), (1, grid.shape[d] - 1)):
            face = np.take(v, index, axis=d) >= 0  # NaN is not in the kernel
            idx = list(np.nonzero(face))
            if idx[0].size:
                idx.insert(d, np.full(idx[0].size, index, dtype=np.int64))
                on.append((d, sign, np.ravel_multi_index(idx, grid.shape)))
    if not on:
        return {"n": 0, "cells": np.zeros(0, dtype=np.int64), "count": np.zeros(0, dtype=np.int64), "edges": [],
                "one_coef": None, "one_const": None,
                "forced": np.zeros(0, dtype=bool),
                "leaves": np.zeros(0, dtype=bool), "detail": [], "g": None, "ulo": None, "uhi": None}
    cells = np.unique(np.concatenate([c for _, _, c in on]))
    n = cells.size
    x = grid.coordinates(cells)

    def rows(a, width):
        return [[np.broadcast_to(np.asarray(a[i][j], dtype=np.float64), (n,)) for j in range(width)]
                for i in range(grid.ndim)]

    f = [np.broadcast_to(np.asarray(fi, dtype=np.float64), (n,)) for fi in dynamics.f(x)]
    nu, nd = dynamics.control_dim, dynamics.disturbance_dim
    g = rows(dynamics.g(x), nu)
    k = rows(dynamics.k(x), nd) if nd else None
    ulo, uhi = (np.atleast_1d(np.asarray(b, dtype=np.float64)) for b in (dynamics.control_lo, dynamics.control_hi))
    wlo, whi = (np.atleast_1d(np.asarray(b, dtype=np.float64)) for b in (dynamics.disturbance_lo,
                                                                        dynamics.disturbance_hi))
    count = np.zeros(n, dtype=np.int64)  # edges each cell lies on
    a = []  # per edge: (axis, sign, cell positions, coefficients of u (n_e, nu), constant (n_e,), max outward)
    for d, sign, edge_cells in on:
        at = np.searchsorted(cells, edge_cells)
        count[at] += 1
        coef = np.stack([sign * g[d][j][at] for j in range(nu)], axis=1) if nu else np.zeros((at.size, 0))
        const = sign * f[d][at]
        for j in range(nd):
            kj = sign * k[d][j][at]
            const = const + np.maximum(kj * wlo[j], kj * whi[j])
        low = const + np.sum(np.minimum(coef * ulo, coef * uhi), axis=1)
        high = const + np.sum(np.maximum(coef * ulo, coef * uhi), axis=1)
        a.append((d, sign, at, coef, const, low, high))
    forced = np.zeros(n, dtype=bool)
    leaves = np.zeros(n, dtype=bool)
    for d, sign, at, coef, const, low, high in a:
        forced[at] |= ~(low <= 0)  # one edge alone already forces the state out (NaN counts as out)
        forced[at] |= ~(np.all(np.isfinite(coef), axis=1) & np.isfinite(const))  # non-finite dynamics: out
        leaves[at] |= ~(high <= 0)
    corners = np.flatnonzero((count > 1) & ~forced) if nu else np.zeros(0, dtype=np.int64)  # no control: one
    # edge at a time decides (the constants alone)
    if corners.size:
        # a witness first: a control of the box (its vertices, its centre, each edge's own inward-most control)
        # that keeps the state in through every edge of the corner; linprog decides the rest
        witness = np.zeros(n, dtype=bool)
        for u in _box_points(ulo, uhi):
            witness |= _stays_in(a, n, u)
        for d, sign, at, coef, const, low, high in a:  # each edge's minimiser, checked on every edge of the cell
            u_e = np.zeros((n, nu))
            u_e[at] = np.where(coef > 0, ulo, uhi)  # the control that pushes least outward through this edge
            witness[at[_stays_in(a, n, u_e)[at]]] = True
        corners = corners[~witness[corners]]
    if corners.size and nu:
        from scipy.optimize import linprog

        for c in corners:
            rows_a, rows_b = _corner_rows(a, c)
            res = linprog(np.zeros(nu), A_ub=rows_a, b_ub=rows_b,
                          bounds=list(zip(ulo, uhi)), method="highs")
            if res.status != 0:  # infeasible (2), or undecided: counted as forced out
                forced[c] = True
    names = list(getattr(dynamics, "axis_names", None) or [f"x{d}" for d in range(grid.ndim)])
    detail = []  # the cells each edge forces out on its own, then the corners only their edges together do
    alone = np.zeros(n, dtype=bool)
    for d, sign, at, coef, const, low, high in a:
        out = ~(low <= 0)
        alone[at] |= out
        if out.any():
            detail.append((str(names[d]), "lo" if sign < 0 else "hi", int(np.count_nonzero(out))))
    if np.any(forced & ~alone):
        detail.append(("corners", "", int(np.count_nonzero(forced & ~alone))))
    one_coef = np.zeros((n, nu))  # the half-space of each cell on one edge only, by cell
    one_const = np.zeros(n)
    for d, sign, at, coef, const, low, high in a:
        sel = count[at] == 1
        one_coef[at[sel]] = coef[sel]
        one_const[at[sel]] = const[sel]
    return {"n": int(n), "cells": cells, "count": count, "edges": a, "forced": forced, "leaves": leaves | forced,
            "detail": detail, "g": g, "ulo": ulo, "uhi": uhi, "one_coef": one_coef, "one_const": one_const}


def edge_exits(grid: Grid, dynamics: ControlAffineDynamics, values: np.ndarray) -> tuple[int, int, int, list]:
    """The kernel cells (``V >= 0``) on a non-periodic edge of the grid, and whether the system can stay
    in the grid there (:func:`_edge_analysis`, the rule of docs/algorithm.md "Grid edges"). Returns
    ``(edge kernel cells, of them where some control or disturbance leaves the grid, of them forced out,
    [(axis name, "lo"/"hi", cells that edge alone forces out) for each edge with any, then ("corners",
    "", cells only their edges together force out)])``."""
    e = _edge_analysis(grid, dynamics, values)
    return e["n"], int(np.count_nonzero(e["leaves"])), int(np.count_nonzero(e["forced"])), e["detail"]


def restricted_control_loss(edges: dict, rows: np.ndarray, b: np.ndarray, exact: bool = True,
                            hamiltonian: np.ndarray | None = None, tol: float = 0.0) -> np.ndarray:
    """What the control term ``max b.u`` over the control box loses when the controls are restricted to
    those that keep the state in the grid through every edge the cell lies on, at the edge cells of
    ``edges`` (:func:`_edge_analysis`) at sorted positions ``rows``; ``b = g^T p_bar`` is ``(len(rows), nu)``.
    Returns ``(len(rows),)``: ``inf`` where no control stays in (forced out). On one edge the restricted
    maximum is a fractional knapsack over the controls, in closed form. At a corner the best candidate of
    the box that stays in (:func:`_box_points`) bounds it from below; with ``exact`` the corners where that
    bound leaves ``hamiltonian - loss`` (at ``rows``) below ``-tol`` are solved as a linear programme
    (``scipy.optimize.linprog``). Without ``exact`` a corner that no candidate decides counts as forced out
    (a loss at least the true one: the march's rule, see :class:`march_ros.grid_edges.GridEdgeConstraint`)."""
    rows = np.asarray(rows, dtype=np.int64)
    m = rows.size
    loss = np.zeros(m)
    if m == 0 or edges["g"] is None:
        return loss
    ulo, uhi, a = edges["ulo"], edges["uhi"], edges["edges"]
    nu = ulo.size
    if nu == 0:
        return loss
    loss[edges["forced"][rows]] = np.inf
    full = np.sum(np.maximum(b * ulo, b * uhi), axis=1)
    count = edges["count"][rows]
    r = np.flatnonzero((count == 1) & ~edges["forced"][rows])  # one half-space: the fractional knapsack,
    if r.size:  # in closed form (compiled when numba imports: the same code for the march and the certificate)
        lost = np.empty(r.size)
        (_one_edge_loss or _one_edge_loss_py)(
            np.ascontiguousarray(b[r], dtype=np.float64), np.ascontiguousarray(edges["one_coef"][rows[r]]),
            np.ascontiguousarray(edges["one_const"][rows[r]]), np.ascontiguousarray(ulo, dtype=np.float64),
            np.ascontiguousarray(uhi, dtype=np.float64), lost)
        loss[r] = lost
    corners = np.flatnonzero((count > 1) & ~edges["forced"][rows])
    if corners.size == 0:
        return loss
    best = np.full(corners.size, -np.inf)  # a lower bound first: the best candidate of the box that stays in
    crows = rows[corners]
    sub = []  # per edge: the corners on it (positions in corners) and their half-spaces
    for _d, _sign, at, coef, const, _low, _high in a:  # (each edge's positions are sorted)
        if at.size == 0:
            continue
        i = np.minimum(np.searchsorted(at, crows), at.size - 1)
        hit = np.flatnonzero(at[i] == crows)
        sub.append((hit, coef[i[hit]], const[i[hit]]))
    for u in _box_points(ulo, uhi):
        ok = np.ones(corners.size, dtype=bool)
        for j, coef, const in sub:
            ok[j] &= coef @ u + const <= 0
        best = np.where(ok, np.maximum(best, b[corners] @ u), best)
    bound = full[corners] - best
    if not exact:
        loss[corners] = bound  # inf where no candidate stays in
        return loss
    ham = np.asarray(hamiltonian, dtype=np.float64)[corners] if hamiltonian is not None else np.full(corners.size,
                                                                                                   -np.inf)
    enough = ham - bound >= -tol
    loss[corners[enough]] = bound[enough]
    todo = corners[~enough]
    if todo.size:
        from scipy.optimize import linprog

        for t in todo:
            rows_a, rows_b = _corner_rows(a, int(rows[t]))
            res = linprog(-b[t], A_ub=rows_a, b_ub=rows_b, bounds=list(zip(ulo, uhi)), method="highs")
            loss[t] = full[t] - (-res.fun) if res.status == 0 else np.inf
    return loss


def control_coefficients(edges: dict, rows: np.ndarray, derivatives) -> np.ndarray:
    """``b = g^T p_bar`` ``(len(rows), nu)`` at the edge cells of ``edges`` at positions ``rows``, from
    their left and right derivatives ``derivatives = (p_minus, p_plus)`` (one column per row)."""
    pm, pp = derivatives
    pbar = 0.5 * (np.asarray(pm) + np.asarray(pp))
    g, nu = edges["g"], edges["ulo"].size
    if nu == 0:
        return np.zeros((rows.size, 0))
    return np.stack([sum(pbar[i] * g[i][j][rows] for i in range(len(g))) for j in range(nu)], axis=1)


def edge_unverified(edges: dict, hamiltonian: np.ndarray, derivatives, tol: float) -> int:
    """Of the kernel cells on an edge, those where no control both keeps the state in the grid and keeps V
    from falling: the local LF Hamiltonian ``hamiltonian`` (the certificate's, at ``edges["cells"]``) less
    :func:`restricted_control_loss` (``b``: :func:`control_coefficients` of ``derivatives``, the left and
    right derivatives at ``edges["cells"]``) is below ``-tol``, or no control stays in. Each fails the
    certificate (docs/algorithm.md "Grid edges")."""
    cells = edges["cells"]
    if cells.size == 0 or edges["g"] is None:
        return 0
    rows = np.flatnonzero(edges["leaves"] & ~edges["forced"])
    if edges["ulo"].size == 0 or rows.size == 0:
        return 0
    pm, pp = derivatives
    b = control_coefficients(edges, rows, (np.asarray(pm)[:, rows], np.asarray(pp)[:, rows]))
    ham = np.asarray(hamiltonian, dtype=np.float64)[rows]
    restricted = ham - restricted_control_loss(edges, rows, b, True, ham, tol)
    return int(np.count_nonzero(~(restricted >= -tol)))


def certifier_key(grid: Grid, dynamics: ControlAffineDynamics, scheme: str, boundary: str, dissipation: str) -> str:
    """Everything a cell's numerical Hamiltonian depends on besides its stencil values: the grid, the
    system (how it is rebuilt, its parameters, control and disturbance boxes), the scheme, the
    boundary extrapolation and the numerical Hamiltonian."""
    import json

    from .hamiltonian import resolve_dissipation
    from .systems import system_spec

    def box(a):
        return np.atleast_1d(np.asarray(a, dtype=float)).tolist()

    return json.dumps({"grid": grid.to_dict(), "system": system_spec(dynamics), "params": dynamics.params,
                       "control": [box(dynamics.control_lo), box(dynamics.control_hi)],
                       "disturbance": [box(dynamics.disturbance_lo), box(dynamics.disturbance_hi)],
                       "scheme": scheme, "boundary": boundary, "dissipation": resolve_dissipation(dissipation, scheme)},
                      sort_keys=True, default=str)


class IncrementalCertifier:
    """:func:`certify` of a sequence of value grids, re-evaluating only what can have changed.

    A cell's numerical Hamiltonian is a function of the values in its stencil cross (radius ``r``
    of the scheme; past a non-periodic edge the ghost values come from the edge cell and its
    neighbour, both in the cross) and of its own state, through the system, the scheme, the
    boundary rule and the dissipation (:func:`certifier_key`, fixed per instance). This object keeps
    the Hamiltonians it computed and the values they were computed from. For the next grid it
    compares the values bit for bit, and evaluates afresh every cell of the new certified region
    whose cross holds a changed value, that has no stored Hamiltonian, or whose stored one came from
    the other compiled build than :func:`certify` would use for this region (the serial and threaded
    builds differ by ulps; within one build a cell's result does not depend on the other cells of
    the call). The region, the failure-side depth, the constraint and every count are computed on
    the whole grid by the same code as :func:`certify`, so the certificate is field for field the
    one :func:`certify` returns (``test/engine/test_incremental_certificate.py`` checks this, planted
    defects included). Only Hamiltonians this object computed itself are reused: it takes no
    claim about which cells changed from anyone.

    Reuse needs the inputs of a cell's evaluation to be those :func:`certify` gives it: the
    compiled backend with the system's compiled cell dynamics (a cell's f, g, k from its coordinates
    alone, any grid size), or a dynamics table filled whole by one call at the first evaluation, as
    :func:`certify`'s own table is (grids of at most
    :data:`~march_ros.dynamics_table.FILL_ALL_CELLS` cells). Otherwise (:attr:`incremental` is
    False) every call is a full :func:`certify`.
    """

    def __init__(self, grid: Grid, dynamics: ControlAffineDynamics, scheme: str = "weno5", boundary: str = "linear",
                 dissipation: str = "auto", dynamics_source: str = "auto"):
        self.grid = grid
        self.dynamics = dynamics
        self.scheme = scheme
        self.boundary = boundary
        self.dissipation = dissipation
        self.key = certifier_key(grid, dynamics, scheme, boundary, dissipation)
        self.evaluator = HamiltonianEvaluator(grid, dynamics, scheme, boundary, dissipation=dissipation,
                                              dynamics_source=dynamics_source)
        self._values: np.ndarray | None = None  # the values the stored Hamiltonians were computed from
        self._ham = np.zeros(grid.size)
        self._build = np.zeros(grid.size, dtype=np.uint8)  # 0: none stored; else the build (_build_id)
        #: cells evaluated by the last call, and how many of the region's Hamiltonians were reused
        self.evaluated = 0
        self.reused = 0
        #: the region's cells and their Hamiltonians in the last call (what certify computes)
        self.cells = np.zeros(0, dtype=np.int64)
        self.hamiltonians = np.zeros(0)

    def matches(self, grid: Grid, dynamics: ControlAffineDynamics, scheme: str, boundary: str,
                dissipation: str) -> bool:
        """Whether this certifier computes Hamiltonians as ``certify`` with these arguments would."""
        return certifier_key(grid, dynamics, scheme, boundary, dissipation) == self.key

    @property
    def incremental(self) -> bool:
        """Whether Hamiltonians are reused: the compiled backend with compiled cell dynamics, or with a
        dynamics table filled whole at the first evaluation (as :func:`certify`'s own table is: the
        same ``f``, ``g``, ``k`` call on the same cells gives the same numbers)."""
        from .dynamics_table import FILL_ALL_CELLS

        ev = self.evaluator
        if ev.backend != "numba":
            return False
        return ev.compiled_dynamics or (self.grid.size <= FILL_ALL_CELLS and ev.table is not None)

    @staticmethod
    def _build_id(n: int) -> int:
        """The build :func:`certify` runs for a region of ``n`` cells: 1 serial, 2 threaded."""
        from .fused_derivatives import threaded_build

        return 2 if threaded_build(n) else 1

    def certify(self, values: np.ndarray, eps: float = 1.0, tol: float = 1e-3, exclude: np.ndarray | None = None,
                below: float | None = None, outside_cells: int | None = None,
                constraint: np.ndarray | None = None) -> Certificate:
        """:func:`certify` of ``values`` with this instance's grid, system, scheme, boundary and dissipation."""
        from .dilation import dilate

        ev = self.evaluator
        if not self.incremental:  # certify's own evaluation, every time
            self._values = None
            c = certify(self.grid, self.dynamics, values, self.scheme, eps, tol, self.boundary, exclude, below,
                        self.dissipation, outside_cells, constraint)
            self.evaluated, self.reused = int(c.band_cells), 0
            self.cells, self.hamiltonians = np.zeros(0, dtype=np.int64), np.zeros(0)
            return c
        v, flat, cells, excluded, nonfinite_values, below = _region(self.grid, values, eps, below, outside_cells,
                                                                    exclude)
        build = self._build_id(cells.size)
        if self._values is not None:
            changed = np.flatnonzero(flat.view(np.int64) != self._values.view(np.int64))  # bit for bit (NaN, -0.0)
            if changed.size:
                self._build[dilate(self.grid, ev.radius, changed)] = 0  # their stored values are stale
        else:
            self._build[:] = 0
        fresh = cells[self._build[cells] != build]
        if fresh.size:
            # the build certify would run on the whole region, whatever the number of fresh cells
            self._ham[fresh] = ev.evaluate(flat, fresh, threaded=build == 2).hamiltonian
            self._build[fresh] = build
        self._values = flat.copy()
        self.evaluated, self.reused = int(fresh.size), int(cells.size - fresh.size)
        ham = self._ham[cells]
        self.cells, self.hamiltonians = cells, ham
        return _assemble(self.grid, v, flat, cells, ham, ev.radius, self.scheme, eps, tol, below, outside_cells,
                         excluded, nonfinite_values, constraint, _edge_analysis(self.grid, self.dynamics, v), ev)


#: the failure side is resolved at least this many cells of the boundary's slope deep, whatever the
#: stencil radius: with the first-order scheme (radius 1) a floor of one or two slopes froze the failure
#: cells the upwind stencils of leaky boundary cells read, the boundary ended flatter (its slope halved),
#: and certified kernels held cells more than one cell outside the exact kernel (cruise 75x75: 26 and 12
#: cells at floors of 0.81 and 1.0, about two slopes; none at 2.0, 2.7 slopes, or deeper)
MIN_DEPTH_CELLS = 3

#: the same for a radius-1 stencil (the first-order scheme, the most diffusive): on the double
#: integrator (61x61, a floor of ``k`` slopes, ``band_below: auto``) certified kernels held 2 (upwind)
#: and 12 (llf) cells more than one cell outside the exact kernel at 3 slopes, none at 4 or 5; the
#: kernel shrinks towards the exact one with depth (1,187, 1,159, 1,145 cells against 1,129, upwind).
#: ENO2, WENO3 and WENO5 held none at 3 slopes on the four systems of test_soundness_sweep.py
MIN_DEPTH_CELLS_FIRST_ORDER = 5


def failure_side_depth(grid: Grid, values: np.ndarray, radius: int) -> float:
    """How deep the failure side must be resolved: ``max(radius, MIN_DEPTH_CELLS)`` cells of the
    boundary's slope (:data:`MIN_DEPTH_CELLS_FIRST_ORDER` for a radius-1 stencil).

    The slope is the median change of ``values`` between neighbouring cells (along an axis,
    wrapping periodic axes) on opposite sides of the zero level. A kernel cell's stencil reads
    ``radius`` cells into the failure side; a band floor shallower than that freezes those
    cells near zero, flattens the boundary, and Hamiltonians computed there can no longer see
    a leak (docs/algorithm.md). 0 when nothing crosses zero.
    """
    return depth_cells(radius) * boundary_slope(grid, values)


def depth_cells(radius: int) -> int:
    """How many of the boundary's slopes deep the failure side is resolved, for a stencil of ``radius``."""
    return max(int(radius), MIN_DEPTH_CELLS_FIRST_ORDER if int(radius) <= 1 else MIN_DEPTH_CELLS)


def boundary_slope(grid: Grid, values: np.ndarray) -> float:
    """The median change of ``values`` between neighbouring cells (along an axis, wrapping periodic
    axes) on opposite sides of the zero level; 0 when nothing crosses zero."""
    v = np.asarray(values, dtype=np.float64)
    if _jumps_across is not None:  # one pass, no grid-sized temporaries; the same jumps, the same median
        flat = np.ascontiguousarray(v).reshape(-1)
        args = (flat, np.asarray(grid.shape, dtype=np.int64), grid.strides, np.asarray(grid.periodic, dtype=np.bool_))
        jumps = np.empty(_jumps_across(*args, np.empty(0)))
        _jumps_across(*args, jumps)
        jumps = jumps[np.isfinite(jumps)]
        return float(np.median(jumps)) if jumps.size else 0.0
    found = []
    for d in range(v.ndim):
        if grid.periodic[d]:
            a, b = v, np.roll(v, -1, axis=d)
        else:
            a = np.take(v, np.arange(v.shape[d] - 1), axis=d)
            b = np.take(v, np.arange(1, v.shape[d]), axis=d)
        across = (a >= 0) != (b >= 0)
        found.append(np.abs(a - b)[across])
    jumps = np.concatenate(found) if found else np.zeros(0)
    jumps = jumps[np.isfinite(jumps)]
    return float(np.median(jumps)) if jumps.size else 0.0


def rate_scale(evaluator: HamiltonianEvaluator, flat: np.ndarray, slope: float) -> float:
    """The fastest rate at which V changes at its zero level: the median CFL rate ``sum_i alpha_i / h_i``
    of the cells of the grid within one ``slope`` of zero, times ``slope`` (the boundary's median change
    per cell). A Hamiltonian there is at most about this large; a leak tolerance that is not a small
    part of it hides leaks (:data:`TOL_RATE_FRACTION`). 0 when no cell is that close to zero."""
    if not slope > 0:
        return 0.0
    near = np.flatnonzero(np.abs(flat) <= slope)  # NaN and inf compare false
    if near.size == 0:
        return 0.0
    return float(np.median(evaluator.cfl_rates(near)) * slope)


def flat_leaky_cells(grid: Grid, evaluator: HamiltonianEvaluator, flat: np.ndarray, cells: np.ndarray,
                     ham: np.ndarray, tol: float) -> int:
    """How many of ``cells`` (with Hamiltonians ``ham``) lie at the zero level (an axis neighbour on the
    other side of zero) and leak faster than :data:`TOL_RATE_FRACTION` of their own rate, the CFL rate
    times the cell's largest change of V to an axis neighbour, while ``H >= -tol``.

    Where V is flat along part of its zero level, a Hamiltonian of ``-tol`` moves the boundary there
    many times faster than where V is steep, and an absolute tolerance hides those leaks (a candidate
    ``l exp(-3 v)`` on the double integrator ended with 283 cells more than one cell outside the exact
    kernel, every Hamiltonian above ``-tol``). Only cells with ``-tol <= H < 0`` are looked at (a NaN or
    infinite H is not one); the steepness comes from :mod:`march_ros.flat_leaks`. The solvers do not use
    this test (docs/numerics.md, "Leak tolerance")."""
    pick = np.flatnonzero((ham < 0) & (ham >= -tol))
    if pick.size == 0:
        return 0
    steep = zero_level_steepness(grid, flat, cells[pick])
    sel = np.flatnonzero(steep >= 0)
    if sel.size == 0:
        return 0
    rate = evaluator.cfl_rates(cells[pick[sel]]) * steep[sel]
    return int(np.count_nonzero(ham[pick[sel]] < -TOL_RATE_FRACTION * rate))


def _jumps_across_py(v, shape, strides, periodic, out):
    """``|a - b|`` of every pair of neighbours along an axis (periodic axes: the wrapping pair too) on
    opposite sides of zero (``(a >= 0) != (b >= 0)``), into ``out`` when it is large enough; returns how
    many there are (call once with an empty ``out`` to size it). Axis by axis, the flat C-order grid as
    (outer, n, inner) blocks: no index arithmetic per cell. Not fastmath: NaNs compare as numpy's."""
    write = out.size > 0
    k = 0
    for d in range(shape.size):
        n = shape[d]
        inner = strides[d]
        outer = v.size // (n * inner)
        for o in range(outer):
            base = o * n * inner
            for i in range(n):
                if i < n - 1:
                    off = inner
                elif periodic[d]:
                    off = -(n - 1) * inner
                else:
                    continue
                row = base + i * inner
                for j in range(row, row + inner):
                    a = v[j]
                    b = v[j + off]
                    if (a >= 0) != (b >= 0):
                        if write:
                            out[k] = abs(a - b)
                        k += 1
    return k


_jumps_across = nb.njit(cache=True, fastmath=False)(_jumps_across_py) if nb is not None else None


def certificate_settings(meta: dict, scheme: str | None = None, eps: float | None = None,
                         below: float | None = None, tol: float | None = None,
                         dissipation: str | None = None) -> dict:
    """The settings a value grid's certificate is recomputed with, from its metadata (``meta`` of a
    :class:`~march_ros.value_grid.ValueGrid`: the run's scheme, dissipation, boundary, tolerance,
    band floor and tube); each keyword given replaces the file's value."""
    from .hamiltonian import resolve_dissipation

    meta = meta if isinstance(meta, dict) else {}
    cert = meta.get("certificate") or {}
    settings = meta.get("settings") or {}
    scheme = scheme or meta.get("scheme") or "weno5"
    try:
        eps = float(eps or cert.get("eps") or settings.get("eps") or 1.0)
        below = float(below or cert.get("below") or max(float(settings.get("band_floor") or 0.0), eps))
        tol = float(tol if tol is not None else cert.get("tol", settings.get("tol", 1e-3)))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"certificate settings: eps, below and tol must be numbers ({exc}; the file's meta "
                         "'certificate'/'settings', or the option given)") from None
    from .finite_differences import get_scheme
    from .hamiltonian import BOUNDARY_CONDITIONS

    boundary = settings.get("boundary", "linear")
    try:
        get_scheme(scheme)
        # files written before the dissipation setting have settings without it: they were llf
        dissipation = resolve_dissipation(dissipation or settings.get("dissipation", "llf" if settings else "auto"),
                                          scheme)
        if boundary not in BOUNDARY_CONDITIONS:
            raise ValueError(f"boundary: unknown boundary condition {boundary!r}; choose one of "
                             f"{list(BOUNDARY_CONDITIONS)}")
    except (TypeError, ValueError) as exc:
        raise ValueError(f"certificate settings: {exc} (the file's meta 'scheme'/'settings', or the option "
                         "given)") from None
    outside = cert.get("outside_cells")
    # a NaN or infinite setting would turn the comparisons that count leaks and depths off
    for key, value, least in (("tol", tol, 0.0), ("eps", eps, None), ("below", below, 0.0)):
        if not (math.isfinite(value) and (value > 0 if least is None else value >= least)):
            raise ValueError(f"certificate {key}: must be a finite number {'> 0' if least is None else '>= 0'}, "
                             f"got {value!r} (the file's meta 'certificate'/'settings', or the option given)")
    if outside is not None and (isinstance(outside, bool) or not isinstance(outside, int) or outside < 1):
        raise ValueError(f"certificate outside_cells: must be a whole number >= 1 or null, got {outside!r} "
                         "(the file's meta 'certificate')")
    return {"scheme": scheme, "eps": eps, "below": below, "tol": tol, "dissipation": dissipation,
            "boundary": boundary, "outside_cells": outside}


def constraint_margin(grid: Grid, dynamics: ControlAffineDynamics, meta: dict | None = None):
    """The failure margin ``l`` on the grid a value grid's kernel must respect: the system's
    ``failure_margin`` joined with the obstacles its metadata records (``meta["obstacles"]``);
    None when the system has no failure margin and nothing is recorded."""
    from .obstacles import obstacle_margin, parse_obstacles

    x = grid.mesh()
    fm = getattr(dynamics, "failure_margin", None)
    out = None if fm is None else np.broadcast_to(np.asarray(fm(x), dtype=np.float64), grid.shape)
    obstacles = (meta or {}).get("obstacles") if isinstance(meta, dict) else None
    if obstacles:
        axes = list(dynamics.axis_names)
        pa = (meta.get("obstacle_axes") or axes[:2])
        i, j = axes.index(pa[0]), axes.index(pa[1])
        om = obstacle_margin(parse_obstacles(obstacles, "meta.obstacles"), x[i], x[j])
        out = om if out is None else np.minimum(out, om)
    return out


def certify_value_grid(vg, dynamics: ControlAffineDynamics, max_tol: float | None = None,
                       certifier: IncrementalCertifier | None = None, **overrides):
    """Recompute the certificate of a :class:`~march_ros.value_grid.ValueGrid` from its values alone,
    with :func:`certificate_settings` (``overrides`` replace the file's) and the constraint of
    :func:`constraint_margin`. ``max_tol`` caps the tolerance the file asks for (a consumer's own
    limit). ``certifier``: an :class:`IncrementalCertifier` the consumer keeps (the same certificate,
    re-evaluating only the cells whose stencil changed since the last grid it certified); used only
    when it :meth:`~IncrementalCertifier.matches` the grid, system and settings. Returns
    ``(Certificate, settings)``."""
    dynamics.check_grid(vg.grid, "ValueGrid.grid")
    s = certificate_settings(vg.meta, **overrides)
    if max_tol is not None and not s["tol"] <= max_tol:
        s["tol"] = float(max_tol)
    constraint = constraint_margin(vg.grid, dynamics, vg.meta)
    if certifier is not None and certifier.matches(vg.grid, dynamics, s["scheme"], s["boundary"], s["dissipation"]):
        c = certifier.certify(vg.values, s["eps"], s["tol"], below=s["below"], outside_cells=s["outside_cells"],
                              constraint=constraint)
    else:
        c = certify(vg.grid, dynamics, vg.values, s["scheme"], s["eps"], s["tol"], s["boundary"], below=s["below"],
                    dissipation=s["dissipation"], outside_cells=s["outside_cells"], constraint=constraint)
    return c, s
