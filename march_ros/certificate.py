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

import numpy as np

from .dilation import near_kernel_mask
from .dynamics import ControlAffineDynamics
from .grid import Grid
from .hamiltonian import HamiltonianEvaluator
from .result import Certificate

__all__ = ["certify", "certified_region", "failure_side_depth", "certificate_settings", "certify_value_grid",
           "constraint_margin"]


def certified_region(grid: Grid, values: np.ndarray, below: float, outside_cells: int | None = None) -> np.ndarray:
    """Mask of the cells a certified ``values`` must hold non-leaky: ``V >= 0``, and ``-below < V < 0``
    (within ``outside_cells`` cells of a kernel cell when that is set)."""
    v = np.asarray(values, dtype=np.float64)
    failure_side = (v < 0) & (v > -float(below))
    if outside_cells is not None:
        failure_side &= near_kernel_mask(grid, int(outside_cells), v).reshape(v.shape)
    return (v >= 0) | failure_side


def certify(grid: Grid, dynamics: ControlAffineDynamics, values: np.ndarray, scheme: str = "weno5",
            eps: float = 1.0, tol: float = 1e-3, boundary: str = "linear",
            exclude: np.ndarray | None = None, below: float | None = None,
            dissipation: str = "auto", outside_cells: int | None = None,
            constraint: np.ndarray | None = None) -> Certificate:
    """Count the cells of the certified region whose numerical Hamiltonian is below ``-tol``.

    ``constraint``: the failure margin ``l`` on the grid (``l < 0`` is the failure set); a kernel
    cell with ``l < 0`` fails the certificate (the safe set must lie inside the constraint set;
    a flat plateau of positive values over failure states has no leaky cell).

    ``below`` (default ``eps``) is the depth of the failure side that is checked; ``eps`` only
    splits the count into leaky cells inside the band (``V < eps``) and above it.
    ``outside_cells`` limits the failure side to cells within that many cells of a kernel cell,
    as the solvers' setting of that name does. ``exclude`` (e.g. oracle-certified cells) are not
    counted. The failure side must be at least :func:`failure_side_depth` deep (else it fails,
    saying so). It shares no state with the solver that made ``values``: every cell of the region
    is evaluated afresh, with the given scheme, dissipation and tolerance.
    """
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
    ev = HamiltonianEvaluator(grid, dynamics, scheme, boundary, dissipation=dissipation)
    flat = np.ascontiguousarray(v).reshape(-1)
    ham = ev.evaluate(flat, cells).hamiltonian if cells.size else np.zeros(0)
    needed = failure_side_depth(grid, np.where(np.isfinite(v), v, 0.0), ev.radius)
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
                       unsafe_kernel_cells=unsafe, constraint_checked=constraint is not None)


def failure_side_depth(grid: Grid, values: np.ndarray, radius: int) -> float:
    """How deep the failure side must be resolved: ``radius`` cells of the boundary's slope.

    The slope is the median change of ``values`` between neighbouring cells (along an axis,
    wrapping periodic axes) on opposite sides of the zero level. A kernel cell's stencil reads
    ``radius`` cells into the failure side; a band floor shallower than that freezes those
    cells near zero, flattens the boundary, and Hamiltonians computed there can no longer see
    a leak (docs/algorithm.md). 0 when nothing crosses zero.
    """
    v = np.asarray(values, dtype=np.float64)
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
    return float(radius * np.median(jumps)) if jumps.size else 0.0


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
    eps = float(eps or cert.get("eps") or settings.get("eps") or 1.0)
    below = float(below or cert.get("below") or max(float(settings.get("band_floor") or 0.0), eps))
    tol = float(tol if tol is not None else cert.get("tol", settings.get("tol", 1e-3)))
    # files written before the dissipation setting have settings without it: they were llf
    dissipation = resolve_dissipation(dissipation or settings.get("dissipation", "llf" if settings else "auto"),
                                      scheme)
    return {"scheme": scheme, "eps": eps, "below": below, "tol": tol, "dissipation": dissipation,
            "boundary": settings.get("boundary", "linear"), "outside_cells": cert.get("outside_cells")}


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


def certify_value_grid(vg, dynamics: ControlAffineDynamics, max_tol: float | None = None, **overrides):
    """Recompute the certificate of a :class:`~march_ros.value_grid.ValueGrid` from its values alone,
    with :func:`certificate_settings` (``overrides`` replace the file's) and the constraint of
    :func:`constraint_margin`. ``max_tol`` caps the tolerance the file asks for (a consumer's own
    limit). Returns ``(Certificate, settings)``."""
    s = certificate_settings(vg.meta, **overrides)
    if max_tol is not None and s["tol"] > max_tol:
        s["tol"] = float(max_tol)
    c = certify(vg.grid, dynamics, vg.values, s["scheme"], s["eps"], s["tol"], s["boundary"], below=s["below"],
                dissipation=s["dissipation"], outside_cells=s["outside_cells"],
                constraint=constraint_margin(vg.grid, dynamics, vg.meta))
    return c, s
