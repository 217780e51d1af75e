"""Certification oracle for Algorithm 1 step 2: a sound cell-wise CBF check of an MLP ``h``.

For every band cell (``|V_0| < eps``; a cell is the box of half a grid spacing
around its grid point) this computes a lower bound, valid over the WHOLE box,
of

    c(x) = max_u  grad h(x) . (f(x) + g(x) u) + gamma h(x)

and certifies the cell when the bound is >= 0. The certified mask is the set
C that ``RefineProblem.solve(certified=C)`` removes from Q_0.

How the bound is built (all vectorised over a batch of cells):

1. Interval bound propagation (IBP) of the box through the tanh layers gives an
   interval for ``h`` and for every pre-activation; the first layer is exact per
   neuron (its phi part ``W[:,2] sin phi + W[:,3] cos phi`` is one sinusoid).
2. Backward interval propagation of ``dh/ds`` through the layers, with the
   interval of ``tanh' = 1 - tanh^2`` over each pre-activation interval, gives
   an interval for the input gradient; the chain rule through the features
   (``dh/dphi = cos phi dh/dsin - sin phi dh/dcos`` in interval arithmetic) gives
   intervals for ``grad h`` in state coordinates.
3. Forward-mode interval propagation of first and second state derivatives
   (``tanh'`` and ``tanh''`` over each pre-activation interval) gives an interval
   Hessian; ``grad h`` is intersected with ``grad h(x_c) + [Hess h] (x - x_c)`` and
   ``h`` with the mean-value and second-order Taylor forms around the centre.
4. The quadcopter's ``f`` and ``g`` over the box in interval arithmetic
   (``v_z``, ``omega`` intervals, ``cos phi`` over the phi interval).
5. ``max_u`` is bounded below by fixing ``u``: for each of the 9 controls with
   every component in {lo, mid, hi} a lower bound of ``c(x, u)`` over the box is
   computed, and the largest is kept (any fixed ``u`` bounds the max from below,
   so the max over candidates does too). For each ``u`` the bound is the better
   of (a) direct interval evaluation of ``grad h . (f + g u) + gamma h`` and
   (b) the centred form ``c(x_c, u) - sum_a max|[d c / d x_a]| r_a`` with
   ``d c / d x = Hess h (f + g u) + (d (f + g u) / d x)^T grad h + gamma grad h``
   in interval arithmetic (the interval Hessian of step 3).

6. Branch and bound (``depth``): a cell whose bound is negative is bisected on
   every axis (16 sub-boxes) and certified when all of them are, up to ``depth``
   levels; a box whose centre violates the condition is refuted at once (it can
   never be certified, and that is a true leak at a sampled point).

Everything is float64; each bound is lowered by a rounding margin of
``1e-9 (1 + sum of |terms|)`` so that float rounding cannot turn a tiny
negative into a certificate. ``backend="numba"`` (default when installed) runs
the same enclosures box by box in ``_oracle_kernel`` (about 8x faster than the
numpy reference). Only the quadcopter's interval dynamics exist.

Note: C certifies the CBF condition of the network ``h`` on each cell. The march
works on ``V_0`` = signed distance to ``{h < 0}`` (thesis 5.2.1), whose zero
level set matches ``h``'s only to grid resolution; that is the thesis's
shortcut, not something this oracle proves about ``V_0``.

Command line: ``python -m march_ros.neural.oracle --config config/quadcopter.yaml
--net config/neural/quadcopter_ncbf.npz --eps 1.0 --depth 1`` prints JSON stats.
"""
from __future__ import annotations

import time

import numpy as np

from ..grid import Grid
from .mlp import MLP, STATE_DIM

__all__ = ["interval_sin", "interval_cos", "ibp_value_gradient", "cell_condition_lower_bound",
           "certify_band", "certify_for_problem", "quadcopter_interval_terms"]

TWO_PI = 2.0 * np.pi


# ---- interval helpers -------------------------------------------------------
def _imul(al, au, bl, bu):
    """Interval product [al, au] * [bl, bu] (elementwise)."""
    p1, p2, p3, p4 = al * bl, al * bu, au * bl, au * bu
    return (np.minimum(np.minimum(p1, p2), np.minimum(p3, p4)),
            np.maximum(np.maximum(p1, p2), np.maximum(p3, p4)))


def _imul_pos(al, au, tl, tu):
    """Interval product [al, au] * [tl, tu] when 0 <= tl <= tu (fewer operations)."""
    return np.minimum(al * tl, al * tu), np.maximum(au * tl, au * tu)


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


# ---- bound propagation through the MLP -------------------------------------
_TPP_ARG = float(np.arctanh(1.0 / np.sqrt(3.0)))   # tanh'' extremes at z = -+ this
_TPP_MAX = 4.0 / (3.0 * np.sqrt(3.0))             # |tanh''| <= 4 / (3 sqrt 3)


def _tpp(z):
    t = np.tanh(z)
    return -2.0 * t * (1.0 - t * t)


def _tanh_second_interval(zl, zu):
    """Interval of ``tanh''(z) = -2 tanh (1 - tanh^2)`` over ``[zl, zu]``."""
    a, b = _tpp(zl), _tpp(zu)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    hi = np.where((zl <= -_TPP_ARG) & (zu >= -_TPP_ARG), _TPP_MAX, hi)
    lo = np.where((zl <= _TPP_ARG) & (zu >= _TPP_ARG), -_TPP_MAX, lo)
    return lo, hi


def _sinusoid_interval(amp, shift, lo, hi):
    """Exact interval of ``amp * sin(phi + shift)`` for phi in ``[lo, hi]``; amp >= 0.

    ``amp`` and ``shift`` have shape (H,), ``lo``/``hi`` (N,); result (N, H).
    """
    sl, sh = interval_sin(lo[:, None] + shift[None, :], hi[:, None] + shift[None, :])
    return amp * sl, amp * sh


def _cmat(w, lo, hi):
    """Interval of ``w @ x`` over axis 1 of x: x interval (N, in, k) -> (N, out, k)."""
    c, r = 0.5 * (lo + hi), 0.5 * (hi - lo)
    cc = np.tensordot(c, w, axes=([1], [1])).transpose(0, 2, 1)
    rr = np.tensordot(r, np.abs(w), axes=([1], [1])).transpose(0, 2, 1)
    return cc - rr, cc + rr


# the 10 distinct entries (a <= b) of a symmetric 4 x 4 Hessian
_PA, _PB = np.triu_indices(STATE_DIM)
_PHIPHI = int(np.flatnonzero((_PA == 2) & (_PB == 2))[0])
_DIAG = np.flatnonzero(_PA == _PB)


def _first_layer(mlp: MLP, lo, hi):
    """Pre-activation of layer 0 and its first/second state derivatives, as intervals.

    ``W0 s(x)`` splits into an affine part in (z, v_z, omega) and the sinusoid
    ``W0[:,2] sin phi + W0[:,3] cos phi = R sin(phi + theta)``, whose interval
    (and that of its phi-derivatives) is computed exactly per neuron.
    """
    w, b = mlp.weights[0], mlp.biases[0]
    off, sc = mlp.x_offset, mlp.x_scale
    A = np.stack([w[:, 0] / sc[0], w[:, 1] / sc[1], w[:, 4] / sc[3]], axis=1)     # (H, 3)
    const = b - A @ np.array([off[0], off[1], off[3]])
    cl = np.stack([lo[:, 0], lo[:, 1], lo[:, 3]], axis=1)
    ch = np.stack([hi[:, 0], hi[:, 1], hi[:, 3]], axis=1)
    c, r = 0.5 * (cl + ch), 0.5 * (ch - cl)
    zc = c @ A.T + const
    zr = r @ np.abs(A).T
    amp = np.hypot(w[:, 2], w[:, 3])
    theta = np.arctan2(w[:, 3], w[:, 2])          # w2 sin p + w3 cos p = amp sin(p + theta)
    sl, sh = _sinusoid_interval(amp, theta, lo[:, 2], hi[:, 2])
    zl, zu = zc - zr + sl, zc + zr + sh
    n, hdim = lo.shape[0], w.shape[0]
    # d z / d x: columns (z, v_z, phi, omega); the phi column is amp cos(phi + theta)
    jl = np.zeros((n, hdim, STATE_DIM))
    ju = np.zeros((n, hdim, STATE_DIM))
    for col, a_col in ((0, 0), (1, 1), (3, 2)):
        jl[:, :, col] = A[:, a_col]
        ju[:, :, col] = A[:, a_col]
    pl, ph = _sinusoid_interval(amp, theta + 0.5 * np.pi, lo[:, 2], hi[:, 2])
    jl[:, :, 2], ju[:, :, 2] = pl, ph
    # d2 z / dx2: only (phi, phi) = -amp sin(phi + theta)
    hl = np.zeros((n, hdim, _PA.size))
    hu = np.zeros((n, hdim, _PA.size))
    hl[:, :, _PHIPHI], hu[:, :, _PHIPHI] = -sh, -sl
    return (zl, zu), (jl, ju), (hl, hu)


def _outer_interval(jl, ju):
    """Interval of ``J[..., a] J[..., b]`` for the 10 pairs a <= b; squares kept non-negative."""
    ol, ou = _imul(jl[..., _PA], ju[..., _PA], jl[..., _PB], ju[..., _PB])
    sq_hi = np.maximum(jl ** 2, ju ** 2)
    sq_lo = np.where((jl <= 0) & (ju >= 0), 0.0, np.minimum(jl ** 2, ju ** 2))
    ol[..., _DIAG] = sq_lo
    ou[..., _DIAG] = sq_hi
    return ol, ou


def ibp_value_gradient(mlp: MLP, lo: np.ndarray, hi: np.ndarray, hessian: bool = True,
                       return_hessian: bool = False):
    """Sound intervals of ``h`` and ``grad h`` over the boxes ``[lo, hi]`` (N, 4) each.

    Returns ``(h_lo, h_hi, g_lo, g_hi)`` with shapes (N,), (N,), (N, 4), (N, 4);
    the gradient is w.r.t. the state coordinates ``(z, v_z, phi, omega)``.

    Each is the intersection of several sound enclosures:
    * ``h``: plain interval propagation (IBP); the mean-value form
      ``h(x_c) + [grad h] . (x - x_c)``; and (with ``hessian``) the second-order
      form ``h(x_c) + grad h(x_c) . d + d^T [Hess h] d / 2``;
    * ``grad h``: backward interval propagation through ``tanh' = 1 - tanh^2``;
      forward-mode interval propagation; and (with ``hessian``) the mean-value
      form ``grad h(x_c) + [Hess h] (x - x_c)``, the interval Hessian coming from
      forward-mode propagation of second derivatives (``tanh''``).
    The first layer is exact per neuron (its phi part is one sinusoid).
    """
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    if lo.ndim != 2 or lo.shape[1] != STATE_DIM or lo.shape != hi.shape:
        raise ValueError(f"ibp: lo and hi must both have shape (N, {STATE_DIM}), got {lo.shape}, {hi.shape}")
    if np.any(lo > hi):
        raise ValueError("ibp: every box needs lo <= hi")
    n = lo.shape[0]
    (zl, zu), (jl, ju), (hl, hu) = _first_layer(mlp, lo, hi)
    pre = [(zl, zu)]
    nh = len(mlp.weights) - 1
    for k in range(nh):
        # activation of layer k and its derivatives (forward mode)
        tl, tu = _tanh_prime_interval(zl, zu)
        al, ah = np.tanh(zl), np.tanh(zu)
        jal, jau = _imul_pos(jl, ju, tl[..., None], tu[..., None])
        if hessian:
            ql, qu = _tanh_second_interval(zl, zu)
            ol, ou = _outer_interval(jl, ju)
            x1 = _imul(ql[..., None], qu[..., None], ol, ou)
            x2 = _imul_pos(hl, hu, tl[..., None], tu[..., None])
            hal, hau = x1[0] + x2[0], x1[1] + x2[1]
        w, b = mlp.weights[k + 1], mlp.biases[k + 1]
        c, r = 0.5 * (al + ah), 0.5 * (ah - al)
        zc, zr = c @ w.T + b, r @ np.abs(w).T
        zl, zu = zc - zr, zc + zr
        jl, ju = _cmat(w, jal, jau)
        if hessian:
            hl, hu = _cmat(w, hal, hau)
        if k + 1 < nh:
            pre.append((zl, zu))
    # output layer (linear): zl/zu, jl/ju, hl/hu now describe h itself (shape (N, 1, ...))
    h_lo, h_hi = zl[:, 0], zu[:, 0]
    g_lo, g_hi = jl[:, 0, :], ju[:, 0, :]
    # backward interval propagation of dh/d(pre-activation 0), then chain to the state
    w_out = mlp.weights[-1]
    dl = np.broadcast_to(w_out, (n, w_out.shape[1])).copy()
    du = dl.copy()
    for k in range(nh - 1, -1, -1):
        tl, tu = _tanh_prime_interval(*pre[k])
        ml, mu = _imul_pos(dl, du, tl, tu)
        if k == 0:
            break
        mc, mr = 0.5 * (ml + mu), 0.5 * (mu - ml)
        wk = mlp.weights[k]
        dl, du = mc @ wk - mr @ np.abs(wk), mc @ wk + mr @ np.abs(wk)
    # ml/mu: dh/dz0 (N, H0); dz0/dx interval from the first layer
    _, (j0l, j0u), _ = _first_layer(mlp, lo, hi)
    prod = _imul(ml[..., None], mu[..., None], j0l, j0u)
    g_lo = np.maximum(g_lo, prod[0].sum(axis=1))
    g_hi = np.minimum(g_hi, prod[1].sum(axis=1))
    xc = 0.5 * (lo + hi)
    rad = 0.5 * (hi - lo)
    hc, gc = mlp.value_and_gradient(xc)
    if hessian:
        hpair = np.maximum(np.abs(hl[:, 0]), np.abs(hu[:, 0]))    # (N, 10)
        habs = np.empty((n, STATE_DIM, STATE_DIM))
        habs[:, _PA, _PB] = hpair
        habs[:, _PB, _PA] = hpair
        gspread = np.einsum("nab,nb->na", habs, rad)
        g_lo = np.maximum(g_lo, gc - gspread)
        g_hi = np.minimum(g_hi, gc + gspread)
        h2 = np.sum(np.abs(gc) * rad, axis=1) + 0.5 * np.einsum("na,nab,nb->n", rad, habs, rad)
        h_lo = np.maximum(h_lo, hc - h2)
        h_hi = np.minimum(h_hi, hc + h2)
    spread = np.sum(np.maximum(np.abs(g_lo), np.abs(g_hi)) * rad, axis=1)
    h_lo = np.maximum(h_lo, hc - spread)
    h_hi = np.minimum(h_hi, hc + spread)
    if return_hessian:
        if not hessian:
            raise ValueError("ibp: return_hessian needs hessian=True")
        H_lo = np.empty((n, STATE_DIM, STATE_DIM))
        H_hi = np.empty((n, STATE_DIM, STATE_DIM))
        H_lo[:, _PA, _PB] = hl[:, 0]
        H_lo[:, _PB, _PA] = hl[:, 0]
        H_hi[:, _PA, _PB] = hu[:, 0]
        H_hi[:, _PB, _PA] = hu[:, 0]
        return h_lo, h_hi, g_lo, g_hi, H_lo, H_hi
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


def _resolve_backend(backend: str) -> str:
    from . import _oracle_kernel
    if backend not in ("auto", "numba", "numpy"):
        raise ValueError(f"oracle: backend must be 'auto', 'numba' or 'numpy', got {backend!r}")
    if backend == "auto":
        return "numba" if _oracle_kernel.available() else "numpy"
    if backend == "numba" and not _oracle_kernel.available():
        raise ValueError("oracle: backend 'numba' needs numba (pip install -r requirements.txt); "
                         "or use backend='numpy'")
    return backend


def cell_condition_lower_bound(mlp: MLP, dynamics, lo: np.ndarray, hi: np.ndarray, gamma: float,
                               backend: str = "numpy", _packed=None):
    """Sound lower bound over each box of ``max_u grad h . (f + g u) + gamma h``.

    ``lo``, ``hi``: (N, 4) box corners. Returns ``(bound (N,), best_u (N, 2))``
    where ``best_u`` is the fixed control that achieved the bound. ``backend``:
    ``numpy`` (the vectorised reference, default), ``numba`` (the compiled
    per-box kernel in ``_oracle_kernel``, same enclosures, ~8x faster) or ``auto``.
    """
    if getattr(dynamics, "name", None) != "quadcopter":
        raise ValueError(f"oracle: interval dynamics exist for 'quadcopter' only, got "
                         f"{getattr(dynamics, 'name', dynamics)!r}")
    gamma = float(gamma)
    if not np.isfinite(gamma) or gamma < 0:
        raise ValueError(f"oracle: gamma must be a finite number >= 0, got {gamma}")
    if _resolve_backend(backend) == "numba":
        lo = np.asarray(lo, dtype=np.float64)
        hi = np.asarray(hi, dtype=np.float64)
        if lo.ndim != 2 or lo.shape[1] != STATE_DIM or lo.shape != hi.shape:
            raise ValueError(f"ibp: lo and hi must both have shape (N, {STATE_DIM}), got {lo.shape}, {hi.shape}")
        if np.any(lo > hi):
            raise ValueError("ibp: every box needs lo <= hi")
        from . import _oracle_kernel
        packed = _packed if _packed is not None else _oracle_kernel.pack(mlp)
        return _oracle_kernel.bounds(mlp, packed, dynamics.params, np.atleast_1d(dynamics.control_lo),
                                     np.atleast_1d(dynamics.control_hi), lo, hi, gamma)
    h_lo, h_hi, g_lo, g_hi, H_lo, H_hi = ibp_value_gradient(mlp, lo, hi, return_hessian=True)
    P = dynamics.params
    t = quadcopter_interval_terms(P, lo, hi)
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
    # centred (mean-value) form of c(., u): c(x_c, u) + [grad_x c(., u)] . (x - x_c), with
    # grad_x c = Hess h (f + g u) + (d(f + g u)/dx)^T grad h + gamma grad h over the box
    xc = 0.5 * (lo + hi)
    rad = 0.5 * (hi - lo)
    hc, gc = mlp.value_and_gradient(xc)
    m, iyy = P["mass"], P["Iyy"]
    kv, ko, grav, arm_i = -P["Cd_v"] / m, -P["Cd_phi"] / iyy, P["gravity"], P["arm"] / iyy
    sin_l, sin_h = interval_sin(lo[:, 2], hi[:, 2])
    cos_c = np.cos(xc[:, 2])
    cands = _control_candidates(np.atleast_1d(dynamics.control_lo), np.atleast_1d(dynamics.control_hi))
    best = np.full(lo.shape[0], -np.inf)
    best_u = np.zeros((lo.shape[0], 2))
    for u in cands:
        s, d = u[0] + u[1], u[1] - u[0]
        a = _scale(*pc, s)
        b = _scale(*po, d)
        direct = base + a[0] + b[0]
        m_direct = mag + np.maximum(np.abs(a[0]), np.abs(a[1])) + np.maximum(np.abs(b[0]), np.abs(b[1]))
        direct = direct - 1e-9 * (1.0 + m_direct)
        # f + g u over the box (intervals) and at the centre
        cs = _scale(t["cos_m"][0], t["cos_m"][1], s)
        F = [t["vz"], (t["vdrift"][0] + cs[0], t["vdrift"][1] + cs[1]), t["om"],
             (t["odrift"][0] + arm_i * d, t["odrift"][1] + arm_i * d)]
        Fc = [xc[:, 1], kv * xc[:, 1] - grav + cos_c * s / m, xc[:, 3], ko * xc[:, 3] + arm_i * d]
        cc_terms = [gc[:, i] * Fc[i] for i in range(STATE_DIM)] + [gamma * hc]
        cc = sum(cc_terms)
        spread = np.zeros(lo.shape[0])
        for ax in range(STATE_DIM):
            tl = gamma * g_lo[:, ax]
            tu = gamma * g_hi[:, ax]
            for i in range(STATE_DIM):
                x = _imul(H_lo[:, ax, i], H_hi[:, ax, i], *F[i])
                tl, tu = tl + x[0], tu + x[1]
            if ax == 1:        # d z'/d v_z = 1, d v_z'/d v_z = -Cd_v/m
                tl, tu = tl + g_lo[:, 0], tu + g_hi[:, 0]
                x = _scale(g_lo[:, 1], g_hi[:, 1], kv)
                tl, tu = tl + x[0], tu + x[1]
            elif ax == 2:      # d v_z'/d phi = -sin(phi) (T1 + T2) / m
                x = _imul(g_lo[:, 1], g_hi[:, 1], *_scale(sin_l, sin_h, -s / m))
                tl, tu = tl + x[0], tu + x[1]
            elif ax == 3:      # d phi'/d omega = 1, d omega'/d omega = -Cd_phi/Iyy
                tl, tu = tl + g_lo[:, 2], tu + g_hi[:, 2]
                x = _scale(g_lo[:, 3], g_hi[:, 3], ko)
                tl, tu = tl + x[0], tu + x[1]
            spread = spread + np.maximum(np.abs(tl), np.abs(tu)) * rad[:, ax]
        centred = cc - spread
        centred = centred - 1e-9 * (1.0 + sum(np.abs(v) for v in cc_terms) + spread)
        val = np.maximum(direct, centred)
        better = val > best
        best = np.where(better, val, best)
        best_u[better] = u
    return best, best_u


# ---- the band oracle -------------------------------------------------------
def _cell_boxes(grid: Grid, cells: np.ndarray, splits: int):
    idx = grid.unravel(cells)
    x = np.stack(grid.coordinates(cells, idx), axis=1)
    h = grid.spacing
    if splits == 1:
        return x - 0.5 * h, x + 0.5 * h
    return _split_boxes(x - 0.5 * h, x + 0.5 * h, splits)


def _split_boxes(lo, hi, splits: int = 2):
    """Each box (N, d) cut into ``splits**d`` equal sub-boxes: (N * splits**d, d), box-major."""
    d = lo.shape[1]
    k = np.arange(splits)
    offs = np.stack(np.meshgrid(*[k] * d, indexing="ij"), axis=-1).reshape(-1, d)
    sub = (hi - lo) / splits
    slo = lo[:, None, :] + offs[None, :, :] * sub[:, None, :]
    shi = np.where(offs[None, :, :] == splits - 1, hi[:, None, :], slo + sub[:, None, :])
    return slo.reshape(-1, d), shi.reshape(-1, d)


class _BoxChecker:
    """Branch and bound over boxes: bound, refute at the centre, bisect, recurse."""

    def __init__(self, mlp, dynamics, gamma, batch, backend):
        from .leakiness import barrier_condition
        self.mlp, self.dynamics, self.gamma, self.batch = mlp, dynamics, gamma, batch
        self.backend = _resolve_backend(backend)
        self.packed = None
        if self.backend == "numba":
            from . import _oracle_kernel
            self.packed = _oracle_kernel.pack(mlp)
        self.condition = barrier_condition
        self.boxes = 0
        self.refuted_roots = 0

    def bound(self, lo, hi):
        out = np.empty(lo.shape[0])
        for s in range(0, lo.shape[0], self.batch):
            out[s:s + self.batch] = cell_condition_lower_bound(
                self.mlp, self.dynamics, lo[s:s + self.batch], hi[s:s + self.batch], self.gamma,
                backend=self.backend, _packed=self.packed)[0]
        self.boxes += lo.shape[0]
        return out

    def check(self, lo, hi, depth: int, group: int = 1, root: bool = False):
        """Per box: certified? Boxes come in sibling groups of ``group``; a group with a
        refuted member (violating centre) is dead, and none of its boxes is refined."""
        ok = self.bound(lo, hi) >= 0.0
        if depth <= 0:
            return ok
        idx = np.flatnonzero(~ok)
        if idx.size == 0:
            return ok
        centre = self.condition(self.mlp, self.dynamics, 0.5 * (lo[idx] + hi[idx]), self.gamma)
        refuted = np.zeros(ok.size, dtype=bool)
        refuted[idx[centre < 0]] = True       # a violating centre: the box can never be certified
        if root:
            self.refuted_roots += int(refuted.sum())
        dead = np.repeat(refuted.reshape(-1, group).any(axis=1), group) if group > 1 else refuted
        idx = np.flatnonzero(~ok & ~dead)
        if idx.size:
            clo, chi = _split_boxes(lo[idx], hi[idx], 2)
            sub = self.check(clo, chi, depth - 1, group=2 ** STATE_DIM)
            ok[idx] = sub.reshape(idx.size, -1).all(axis=1)
        return ok


def certify_band(mlp: MLP, dynamics, grid: Grid, values: np.ndarray, eps: float,
                 gamma: float | None = None, band: np.ndarray | None = None,
                 batch: int = 4000, splits: int = 1, depth: int = 1, backend: str = "auto"):
    """Algorithm 1 step 2: the oracle-certified mask C over the band ``|V_0| < eps``.

    Args:
        mlp: the barrier network ``h``.
        dynamics: the quadcopter (``march_ros.systems.quadcopter.Quadcopter``).
        grid: the 4-D grid ``values`` lives on.
        values: ``V_0`` on the grid (e.g. :func:`march_ros.neural.source.mlp_initial_values`).
        eps: band half-width; cells with ``|V_0| < eps`` are checked.
        gamma: the CBF rate; default the network's training gamma (metadata).
        band: optional boolean mask of the cells to check instead of ``|V_0| < eps``.
        batch: boxes per vectorised batch (memory ~ 0.1 MB per box for a 2 x 32 net).
        splits: cut every cell into ``splits**4`` sub-boxes before bounding (>= 1).
        depth: adaptive refinement: a box whose bound is negative but whose centre
            satisfies the condition is bisected on every axis (16 children), up to
            ``depth`` times; it is certified when all its children are. A box with a
            violating child centre is given up at once.
        backend: ``auto`` (numba when installed), ``numba`` or ``numpy`` (see
            :func:`cell_condition_lower_bound`); both compute the same bounds.

    Returns ``(certified, stats)``: a boolean mask of ``grid.shape`` (True only on
    checked cells whose every (sub-)box bound is >= 0) and a dict with
    ``cells_checked``, ``certified``, ``fraction``, ``refuted`` (cells whose
    centre violates the condition: certainly not certifiable), ``boxes_bounded``,
    ``seconds``, ``gamma``, ``eps``, ``splits``, ``depth``.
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
    gamma = float(gamma)
    if not np.isfinite(gamma) or gamma < 0:
        raise ValueError(f"oracle: gamma must be a finite number >= 0, got {gamma}")
    if not (isinstance(splits, (int, np.integer)) and splits >= 1):
        raise ValueError(f"oracle: splits must be an integer >= 1, got {splits!r}")
    if not (isinstance(depth, (int, np.integer)) and depth >= 0):
        raise ValueError(f"oracle: depth must be an integer >= 0, got {depth!r}")
    if not (isinstance(batch, (int, np.integer)) and batch >= 1):
        raise ValueError(f"oracle: batch must be an integer >= 1, got {batch!r}")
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
    checker = _BoxChecker(mlp, dynamics, gamma, int(batch), backend)
    per = max(1, 50000 // (splits ** STATE_DIM))
    for s in range(0, cells.size, per):
        chunk = cells[s:s + per]
        lo, hi = _cell_boxes(grid, chunk, splits)
        sub = checker.check(lo, hi, int(depth), group=splits ** STATE_DIM, root=splits == 1)
        ok[s:s + per] = sub.reshape(chunk.size, -1).all(axis=1)
    certified = np.zeros(grid.size, dtype=bool)
    certified[cells[ok]] = True
    n = int(cells.size)
    stats = {"cells_checked": n, "certified": int(ok.sum()),
             "fraction": float(ok.sum() / n) if n else 0.0,
             "refuted": int(checker.refuted_roots) if splits == 1 else None,
             "boxes_bounded": int(checker.boxes),
             "seconds": time.perf_counter() - t0, "gamma": gamma,
             "eps": None if eps is None else float(eps), "splits": int(splits), "depth": int(depth),
             "backend": checker.backend}
    return certified.reshape(grid.shape), stats


def certify_for_problem(problem, mlp_path: str, values: np.ndarray | None = None, depth: int = 1,
                        backend: str = "auto", gamma: float | None = None):
    """Oracle mask C for a ``RefineProblem`` on exactly the march's Q_0 band.

    ``values`` default: :func:`march_ros.neural.source.mlp_initial_values` on the
    problem's grid. The band is ``problem.settings.in_band`` (``-band_below < V_0 <
    eps``), so ``problem.solve(certified=C)`` removes every certified cell from Q_0.
    Returns ``(C, stats)`` as :func:`certify_band`.
    """
    from .source import mlp_initial_values

    grid = problem.grid
    v0 = mlp_initial_values(grid, mlp_path) if values is None else np.asarray(values, dtype=np.float64)
    if v0.shape != grid.shape:
        raise ValueError(f"oracle: values shape {v0.shape} != grid shape {grid.shape}")
    band = problem.settings.in_band(v0.reshape(-1)).reshape(grid.shape)
    mlp = mlp_path if isinstance(mlp_path, MLP) else MLP.load(mlp_path)
    return certify_band(mlp, problem.dynamics, grid, v0, problem.settings.eps, gamma=gamma, band=band,
                        depth=depth, backend=backend)


def main(argv=None) -> int:
    """``python -m march_ros.neural.oracle``: certify the band of a config's grid, print JSON stats."""
    import argparse
    import json

    from ..problem import RefineProblem
    from .source import mlp_initial_values

    p = argparse.ArgumentParser(description="Oracle (Algorithm 1 step 2) for an MLP barrier on a config's grid")
    p.add_argument("--config", default="config/quadcopter.yaml")
    p.add_argument("--net", default="config/neural/quadcopter_ncbf.npz")
    p.add_argument("--eps", type=float, default=1.0, help="band |V_0| < eps")
    p.add_argument("--gamma", type=float, default=None, help="default: the network's training gamma")
    p.add_argument("--depth", type=int, default=1)
    p.add_argument("--splits", type=int, default=1)
    p.add_argument("--backend", default="auto")
    p.add_argument("--out", default=None, help="save the certified mask (.npy)")
    a = p.parse_args(argv)
    prob = RefineProblem.from_file(a.config)
    t0 = time.perf_counter()
    v0 = mlp_initial_values(prob.grid, a.net)
    t_init = time.perf_counter() - t0
    C, stats = certify_band(MLP.load(a.net), prob.dynamics, prob.grid, v0, a.eps, gamma=a.gamma,
                            depth=a.depth, splits=a.splits, backend=a.backend)
    stats.update({"grid_shape": list(prob.grid.shape), "initial_values_seconds": t_init,
                  "v0_nonneg_fraction": float(np.mean(v0 >= 0))})
    if a.out:
        np.save(a.out, C)
    print(json.dumps(stats, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
