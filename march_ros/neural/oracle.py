"""Certification oracle for Algorithm 1 step 2: a sound cell-wise CBF check of an MLP ``h``.

For every band cell (``|V_0| < eps``; a cell is the box of half a grid spacing
around its grid point) this computes a lower bound, valid over the WHOLE box,
of

    c(x) = max_u  grad h(x) . (f(x) + g(x) u) + gamma h(x)

and certifies the cell when the bound is >= 0. The certified mask is the set
C that ``RefineProblem.solve(certified=C)`` removes from Q_0.

How the bound is built (all vectorised over a batch of cells):

1. Interval bound propagation (IBP) of the box through the features
   ``(z, v_z, sin phi, cos phi, omega)`` (exact interval sin / cos) and the
   tanh layers gives an interval for ``h`` and for every pre-activation.
2. Backward interval propagation of ``dh/ds`` through the layers, with the
   interval of ``tanh' = 1 - tanh^2`` over each pre-activation interval, gives
   an interval for the input gradient; the chain rule through the features
   (``dh/dphi = cos phi dh/dsin - sin phi dh/dcos`` in interval arithmetic) gives
   intervals for ``grad h`` in state coordinates.
3. ``h`` is also bounded by the mean-value form ``h(x_c) + [grad h] . (x - x_c)``;
   the intersection with the IBP interval is used.
4. The quadcopter's ``f`` and ``g`` over the box in interval arithmetic
   (``v_z``, ``omega`` intervals, ``cos phi`` over the phi interval).
5. ``max_u`` is bounded below by fixing ``u``: for each of the 9 controls with
   every component in {lo, mid, hi} the interval lower bound of ``c(x, u)`` over
   the box is computed, and the largest is kept (any fixed ``u`` bounds the max
   from below, so the max over candidates does too).

Everything is float64; the final bound is lowered by a rounding margin of
``1e-9 (1 + sum of |terms|)`` so that float rounding cannot turn a tiny
negative into a certificate. Optionally each cell is split into ``splits**4``
sub-boxes (a cell is certified only when every sub-box is), which tightens the
bounds at ``splits**4`` times the cost.
"""
from __future__ import annotations

import time

import numpy as np

from ..grid import Grid
from .mlp import MLP, STATE_DIM

__all__ = ["interval_sin", "interval_cos", "ibp_value_gradient", "cell_condition_lower_bound",
           "certify_band", "quadcopter_interval_terms"]

TWO_PI = 2.0 * np.pi


# ---- interval helpers -------------------------------------------------------
def _imul(al, au, bl, bu):
    """Interval product [al, au] * [bl, bu] (elementwise)."""
    p1, p2, p3, p4 = al * bl, al * bu, au * bl, au * bu
    return (np.minimum(np.minimum(p1, p2), np.minimum(p3, p4)),
            np.maximum(np.maximum(p1, p2), np.maximum(p3, p4)))


def _scale(al, au, c):
    """Interval [al, au] times a scalar or array ``c``."""
    a, b = al * c, au * c
    return np.minimum(a, b), np.maximum(a, b)


def _contains_point(lo, hi, c):
    """Whether some ``c + 2 pi k`` lies in ``[lo, hi]``."""
    k = np.ceil((lo - c) / TWO_PI)
    return c + TWO_PI * k <= hi


def interval_sin(lo, hi):
    """Tight interval of ``sin`` over ``[lo, hi]`` (elementwise)."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    sl, sh = np.sin(lo), np.sin(hi)
    out_lo, out_hi = np.minimum(sl, sh), np.maximum(sl, sh)
    full = (hi - lo) >= TWO_PI
    out_hi = np.where(full | _contains_point(lo, hi, 0.5 * np.pi), 1.0, out_hi)
    out_lo = np.where(full | _contains_point(lo, hi, -0.5 * np.pi), -1.0, out_lo)
    return out_lo, out_hi


def interval_cos(lo, hi):
    """Tight interval of ``cos`` over ``[lo, hi]`` (elementwise)."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    cl, ch = np.cos(lo), np.cos(hi)
    out_lo, out_hi = np.minimum(cl, ch), np.maximum(cl, ch)
    full = (hi - lo) >= TWO_PI
    out_hi = np.where(full | _contains_point(lo, hi, 0.0), 1.0, out_hi)
    out_lo = np.where(full | _contains_point(lo, hi, np.pi), -1.0, out_lo)
    return out_lo, out_hi


def _tanh_prime_interval(zl, zu):
    """Interval of ``1 - tanh(z)^2`` for ``z`` in ``[zl, zu]``: peak 1 at 0, decreasing in |z|."""
    dl, du = 1.0 - np.tanh(zl) ** 2, 1.0 - np.tanh(zu) ** 2
    straddle = (zl <= 0.0) & (zu >= 0.0)
    hi = np.where(straddle, 1.0, np.maximum(dl, du))
    lo = np.minimum(dl, du)
    return np.maximum(lo, 0.0), hi


# ---- IBP through the MLP ---------------------------------------------------
def ibp_value_gradient(mlp: MLP, lo: np.ndarray, hi: np.ndarray):
    """Sound intervals of ``h`` and ``grad h`` over the boxes ``[lo, hi]`` (N, 4) each.

    Returns ``(h_lo, h_hi, g_lo, g_hi)`` with shapes (N,), (N,), (N, 4), (N, 4);
    the gradient is w.r.t. the state coordinates ``(z, v_z, phi, omega)``.
    ``h`` is the intersection of plain IBP and the mean-value form.
    """
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    if lo.ndim != 2 or lo.shape[1] != STATE_DIM or lo.shape != hi.shape:
        raise ValueError(f"ibp: lo and hi must both have shape (N, {STATE_DIM}), got {lo.shape}, {hi.shape}")
    if np.any(lo > hi):
        raise ValueError("ibp: every box needs lo <= hi")
    off, sc = mlp.x_offset, mlp.x_scale
    sin_l, sin_h = interval_sin(lo[:, 2], hi[:, 2])
    cos_l, cos_h = interval_cos(lo[:, 2], hi[:, 2])
    fl = np.stack([(lo[:, 0] - off[0]) / sc[0], (lo[:, 1] - off[1]) / sc[1], sin_l, cos_l,
                   (lo[:, 3] - off[3]) / sc[3]], axis=1)
    fh = np.stack([(hi[:, 0] - off[0]) / sc[0], (hi[:, 1] - off[1]) / sc[1], sin_h, cos_h,
                   (hi[:, 3] - off[3]) / sc[3]], axis=1)
    # forward
    al, ah = fl, fh
    pre = []
    for w, b in zip(mlp.weights[:-1], mlp.biases[:-1]):
        c, r = 0.5 * (al + ah), 0.5 * (ah - al)
        zc, zr = c @ w.T + b, r @ np.abs(w).T
        zl, zu = zc - zr, zc + zr
        pre.append((zl, zu))
        al, ah = np.tanh(zl), np.tanh(zu)
    w, b = mlp.weights[-1], mlp.biases[-1]
    c, r = 0.5 * (al + ah), 0.5 * (ah - al)
    h_lo = (c @ w.T + b - r @ np.abs(w).T)[:, 0]
    h_hi = (c @ w.T + b + r @ np.abs(w).T)[:, 0]
    # backward: delta = dh/da_k as an interval
    n = lo.shape[0]
    dl = np.broadcast_to(w, (n, w.shape[1])).copy()
    du = dl.copy()
    for k in range(len(pre) - 1, -1, -1):
        tl, tu = _tanh_prime_interval(*pre[k])
        ml, mu = _imul(dl, du, tl, tu)
        wk = mlp.weights[k]
        mc, mr = 0.5 * (ml + mu), 0.5 * (mu - ml)
        c2, r2 = mc @ wk, mr @ np.abs(wk)
        dl, du = c2 - r2, c2 + r2
    # dl, du: dh/ds over the box, (N, 5); chain rule to the state
    g_lo = np.empty((n, STATE_DIM))
    g_hi = np.empty((n, STATE_DIM))
    g_lo[:, 0], g_hi[:, 0] = dl[:, 0] / sc[0], du[:, 0] / sc[0]
    g_lo[:, 1], g_hi[:, 1] = dl[:, 1] / sc[1], du[:, 1] / sc[1]
    g_lo[:, 3], g_hi[:, 3] = dl[:, 4] / sc[3], du[:, 4] / sc[3]
    a_l, a_h = _imul(cos_l, cos_h, dl[:, 2], du[:, 2])
    b_l, b_h = _imul(sin_l, sin_h, dl[:, 3], du[:, 3])
    g_lo[:, 2], g_hi[:, 2] = a_l - b_h, a_h - b_l
    # mean-value form for h: h(x_c) + [grad h] . (x - x_c)
    xc = 0.5 * (lo + hi)
    rad = 0.5 * (hi - lo)
    hc = mlp.value(xc)
    spread = np.sum(np.maximum(np.abs(g_lo), np.abs(g_hi)) * rad, axis=1)
    h_lo = np.maximum(h_lo, hc - spread)
    h_hi = np.minimum(h_hi, hc + spread)
    return h_lo, h_hi, g_lo, g_hi


# ---- the quadcopter's f and g over a box -----------------------------------
def quadcopter_interval_terms(params: dict, lo: np.ndarray, hi: np.ndarray):
    """Interval pieces of the quadcopter's ``f + g u`` over boxes ``[lo, hi]`` (N, 4).

    Returns a dict with intervals (pairs of (N,) arrays):
    ``vz`` (= z'), ``vdrift`` (= -(Cd_v/m) v_z - g), ``cos_m`` (= cos(phi)/m),
    ``om`` (= phi'), ``odrift`` (= -(Cd_phi/Iyy) omega) and the scalar ``arm_I`` (= l/Iyy).
    """
    m, cdv, grav = params["mass"], params["Cd_v"], params["gravity"]
    iyy, cdp, arm = params["Iyy"], params["Cd_phi"], params["arm"]
    vz = (lo[:, 1], hi[:, 1])
    vd = _scale(lo[:, 1], hi[:, 1], -cdv / m)
    vd = (vd[0] - grav, vd[1] - grav)
    cl, ch = interval_cos(lo[:, 2], hi[:, 2])
    om = (lo[:, 3], hi[:, 3])
    od = _scale(lo[:, 3], hi[:, 3], -cdp / iyy)
    return {"vz": vz, "vdrift": vd, "cos_m": (cl / m, ch / m), "om": om, "odrift": od,
            "arm_I": arm / iyy}


def _control_candidates(ulo: np.ndarray, uhi: np.ndarray) -> np.ndarray:
    levels = [np.array([ulo[j], 0.5 * (ulo[j] + uhi[j]), uhi[j]]) for j in range(len(ulo))]
    grid = np.meshgrid(*levels, indexing="ij")
    return np.stack([g.reshape(-1) for g in grid], axis=1)  # (9, 2)


def cell_condition_lower_bound(mlp: MLP, dynamics, lo: np.ndarray, hi: np.ndarray, gamma: float):
    """Sound lower bound over each box of ``max_u grad h . (f + g u) + gamma h``.

    ``lo``, ``hi``: (N, 4) box corners. Returns ``(bound (N,), best_u (N, 2))``
    where ``best_u`` is the fixed control that achieved the bound.
    """
    if getattr(dynamics, "name", None) != "quadcopter":
        raise ValueError(f"oracle: interval dynamics exist for 'quadcopter' only, got "
                         f"{getattr(dynamics, 'name', dynamics)!r}")
    gamma = float(gamma)
    if not np.isfinite(gamma) or gamma < 0:
        raise ValueError(f"oracle: gamma must be a finite number >= 0, got {gamma}")
    h_lo, h_hi, g_lo, g_hi = ibp_value_gradient(mlp, lo, hi)
    t = quadcopter_interval_terms(dynamics.params, lo, hi)
    # u-independent part: p_z v_z + p_v vdrift + p_phi omega + p_om odrift + gamma h
    terms = [_imul(g_lo[:, 0], g_hi[:, 0], *t["vz"]),
             _imul(g_lo[:, 1], g_hi[:, 1], *t["vdrift"]),
             _imul(g_lo[:, 2], g_hi[:, 2], *t["om"]),
             _imul(g_lo[:, 3], g_hi[:, 3], *t["odrift"]),
             (gamma * h_lo, gamma * h_hi)]
    base = sum(tl for tl, _ in terms)
    mag = sum(np.maximum(np.abs(tl), np.abs(th)) for tl, th in terms)
    # p_v cos(phi)/m (T1 + T2) and p_om (l/Iyy) (T2 - T1)
    pc = _imul(g_lo[:, 1], g_hi[:, 1], *t["cos_m"])
    po = (g_lo[:, 3] * t["arm_I"], g_hi[:, 3] * t["arm_I"])
    cands = _control_candidates(np.atleast_1d(dynamics.control_lo), np.atleast_1d(dynamics.control_hi))
    best = np.full(lo.shape[0], -np.inf)
    best_u = np.zeros((lo.shape[0], 2))
    best_mag = np.zeros(lo.shape[0])
    for u in cands:
        s, d = u[0] + u[1], u[1] - u[0]
        a = _scale(*pc, s)
        b = _scale(*po, d)
        val = base + a[0] + b[0]
        m2 = mag + np.maximum(np.abs(a[0]), np.abs(a[1])) + np.maximum(np.abs(b[0]), np.abs(b[1]))
        better = val > best
        best = np.where(better, val, best)
        best_mag = np.where(better, m2, best_mag)
        best_u[better] = u
    return best - 1e-9 * (1.0 + best_mag), best_u


# ---- the band oracle -------------------------------------------------------
def _cell_boxes(grid: Grid, cells: np.ndarray, splits: int):
    idx = grid.unravel(cells)
    x = np.stack(grid.coordinates(cells, idx), axis=1)
    h = grid.spacing
    if splits == 1:
        return x - 0.5 * h, x + 0.5 * h
    k = np.arange(splits)
    offs = np.stack(np.meshgrid(*[k] * grid.ndim, indexing="ij"), axis=-1).reshape(-1, grid.ndim)
    sub = h / splits
    lo = (x[:, None, :] - 0.5 * h) + offs[None, :, :] * sub
    return lo.reshape(-1, grid.ndim), (lo + sub).reshape(-1, grid.ndim)


def certify_band(mlp: MLP, dynamics, grid: Grid, values: np.ndarray, eps: float,
                 gamma: float | None = None, band: np.ndarray | None = None,
                 batch: int = 20000, splits: int = 1):
    """Algorithm 1 step 2: the oracle-certified mask C over the band ``|V_0| < eps``.

    Args:
        mlp: the barrier network ``h``.
        dynamics: the quadcopter (``march_ros.systems.quadcopter.Quadcopter``).
        grid: the 4-D grid ``values`` lives on.
        values: ``V_0`` on the grid (e.g. :func:`march_ros.neural.source.mlp_initial_values`).
        eps: band half-width; cells with ``|V_0| < eps`` are checked.
        gamma: the CBF rate; default the network's training gamma (metadata).
        band: optional boolean mask of the cells to check instead of ``|V_0| < eps``.
        batch: cells per vectorised batch.
        splits: split each cell into ``splits**4`` sub-boxes (>= 1).

    Returns ``(certified, stats)``: a boolean mask of ``grid.shape`` (True only on
    checked cells whose bound is >= 0) and a dict with ``cells_checked``,
    ``certified``, ``fraction``, ``seconds``, ``gamma``, ``eps``, ``splits``.
    """
    t0 = time.perf_counter()
    if grid.ndim != STATE_DIM:
        raise ValueError(f"oracle: grid must be 4-D (z, v_z, phi, omega), got {grid.ndim}-D")
    values = np.asarray(values, dtype=np.float64)
    if values.shape != grid.shape:
        raise ValueError(f"oracle: values shape {values.shape} != grid shape {grid.shape}")
    if gamma is None:
        gamma = mlp.gamma
        if gamma is None:
            raise ValueError("oracle: gamma not given and the network's metadata has none; pass gamma=")
    if not (isinstance(splits, (int, np.integer)) and splits >= 1):
        raise ValueError(f"oracle: splits must be an integer >= 1, got {splits!r}")
    if batch < 1:
        raise ValueError(f"oracle: batch must be >= 1, got {batch}")
    if band is None:
        eps = float(eps)
        if not eps > 0:
            raise ValueError(f"oracle: eps must be > 0, got {eps}")
        band = np.abs(values) < eps
    else:
        band = np.asarray(band, dtype=bool)
        if band.shape != grid.shape:
            raise ValueError(f"oracle: band mask shape {band.shape} != grid shape {grid.shape}")
    cells = np.flatnonzero(band.reshape(-1))
    ok = np.zeros(cells.size, dtype=bool)
    per = max(1, int(batch) // (splits ** STATE_DIM))
    for s in range(0, cells.size, per):
        chunk = cells[s:s + per]
        lo, hi = _cell_boxes(grid, chunk, splits)
        lb, _ = cell_condition_lower_bound(mlp, dynamics, lo, hi, gamma)
        lb = lb.reshape(chunk.size, -1).min(axis=1)
        ok[s:s + per] = lb >= 0.0
    certified = np.zeros(grid.size, dtype=bool)
    certified[cells[ok]] = True
    n = int(cells.size)
    stats = {"cells_checked": n, "certified": int(ok.sum()),
             "fraction": float(ok.sum() / n) if n else 0.0,
             "seconds": time.perf_counter() - t0, "gamma": float(gamma),
             "eps": None if eps is None else float(eps), "splits": int(splits)}
    return certified.reshape(grid.shape), stats
