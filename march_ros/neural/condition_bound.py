"""A sound lower bound, over a whole box of states, of the CBF condition of an MLP ``h``.

    c(x) = max_u  grad h(x) . (f(x) + g(x) u) + gamma h(x)

for the quadcopter (all vectorised over a batch of boxes):

1. intervals of ``h``, ``grad h`` and ``Hess h`` over the box
   (``bound_propagation.ibp_value_gradient``);
2. the quadcopter's ``f`` and ``g`` over the box (``quadcopter_intervals``);
3. ``max_u`` is bounded below by fixing ``u``: for each of the 9 controls with
   every component in {lo, mid, hi} a lower bound of ``c(x, u)`` over the box is
   computed, and the largest is kept (any fixed ``u`` bounds the max from below,
   so the max over candidates does too). For each ``u`` the bound is the better
   of (a) direct interval evaluation of ``grad h . (f + g u) + gamma h`` and
   (b) the centred form ``c(x_c, u) - sum_a max|[d c / d x_a]| r_a`` with
   ``d c / d x = Hess h (f + g u) + (d (f + g u) / d x)^T grad h + gamma grad h``
   in interval arithmetic.

Everything is float64; each bound is lowered by a rounding margin of
``1e-9 (1 + sum of |terms|)`` so that float rounding cannot turn a tiny
negative into a certificate. ``backend="numba"`` runs the same enclosures box by
box in ``condition_bound_numba`` (about 8x faster than this numpy reference).
"""
from __future__ import annotations

import numpy as np

from . import condition_bound_numba
from .bound_propagation import check_boxes, ibp_value_gradient
from .intervals import interval_mul, interval_scale, interval_sin
from .mlp import MLP, STATE_DIM
from .quadcopter_intervals import quadcopter_interval_terms

__all__ = ["cell_condition_lower_bound", "resolve_backend"]


def _control_candidates(ulo: np.ndarray, uhi: np.ndarray) -> np.ndarray:
    """The controls with every component at its lower end, midpoint or upper end: (3**m, m)."""
    levels = [np.array([ulo[j], 0.5 * (ulo[j] + uhi[j]), uhi[j]]) for j in range(len(ulo))]
    grid = np.meshgrid(*levels, indexing="ij")
    return np.stack([g.reshape(-1) for g in grid], axis=1)  # (9, 2)


def resolve_backend(backend: str) -> str:
    """``auto`` -> ``numba`` when installed, else ``numpy``; ValueError for an unknown or missing backend."""
    if backend not in ("auto", "numba", "numpy"):
        raise ValueError(f"oracle: backend must be 'auto', 'numba' or 'numpy', got {backend!r}")
    if backend == "auto":
        return "numba" if condition_bound_numba.available() else "numpy"
    if backend == "numba" and not condition_bound_numba.available():
        raise ValueError("oracle: backend 'numba' needs numba (pip install -r requirements.txt); "
                         "or use backend='numpy'")
    return backend


def cell_condition_lower_bound(mlp: MLP, dynamics, lo: np.ndarray, hi: np.ndarray, gamma: float,
                               backend: str = "numpy", _packed=None):
    """Sound lower bound over each box of ``max_u grad h . (f + g u) + gamma h``.

    ``lo``, ``hi``: (N, 4) box corners. Returns ``(bound (N,), best_u (N, 2))``
    where ``best_u`` is the fixed control that achieved the bound. ``backend``:
    ``numpy`` (the vectorised reference, default), ``numba`` (the compiled
    per-box kernel in ``condition_bound_numba``, same enclosures, ~8x faster) or ``auto``.
    """
    if getattr(dynamics, "name", None) != "quadcopter":
        raise ValueError(f"oracle: interval dynamics exist for 'quadcopter' only, got "
                         f"{getattr(dynamics, 'name', dynamics)!r}")
    gamma = float(gamma)
    if not np.isfinite(gamma) or gamma < 0:
        raise ValueError(f"oracle: gamma must be a finite number >= 0, got {gamma}")
    if resolve_backend(backend) == "numba":
        lo, hi = check_boxes(lo, hi)
        packed = _packed if _packed is not None else condition_bound_numba.pack(mlp)
        return condition_bound_numba.bounds(mlp, packed, dynamics.params, np.atleast_1d(dynamics.control_lo),
                                            np.atleast_1d(dynamics.control_hi), lo, hi, gamma)
    h_lo, h_hi, g_lo, g_hi, H_lo, H_hi = ibp_value_gradient(mlp, lo, hi, return_hessian=True)
    P = dynamics.params
    t = quadcopter_interval_terms(P, lo, hi)
    # u-independent part: p_z v_z + p_v vdrift + p_phi omega + p_om odrift + gamma h
    terms = [interval_mul(g_lo[:, 0], g_hi[:, 0], *t["vz"]),
             interval_mul(g_lo[:, 1], g_hi[:, 1], *t["vdrift"]),
             interval_mul(g_lo[:, 2], g_hi[:, 2], *t["om"]),
             interval_mul(g_lo[:, 3], g_hi[:, 3], *t["odrift"]),
             (gamma * h_lo, gamma * h_hi)]
    base = sum(tl for tl, _ in terms)
    mag = sum(np.maximum(np.abs(tl), np.abs(th)) for tl, th in terms)
    # p_v cos(phi)/m (T1 + T2) and p_om (l/Iyy) (T2 - T1)
    pc = interval_mul(g_lo[:, 1], g_hi[:, 1], *t["cos_m"])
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
        a = interval_scale(*pc, s)
        b = interval_scale(*po, d)
        direct = base + a[0] + b[0]
        m_direct = mag + np.maximum(np.abs(a[0]), np.abs(a[1])) + np.maximum(np.abs(b[0]), np.abs(b[1]))
        direct = direct - 1e-9 * (1.0 + m_direct)
        # f + g u over the box (intervals) and at the centre
        cs = interval_scale(t["cos_m"][0], t["cos_m"][1], s)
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
                x = interval_mul(H_lo[:, ax, i], H_hi[:, ax, i], *F[i])
                tl, tu = tl + x[0], tu + x[1]
            if ax == 1:        # d z'/d v_z = 1, d v_z'/d v_z = -Cd_v/m
                tl, tu = tl + g_lo[:, 0], tu + g_hi[:, 0]
                x = interval_scale(g_lo[:, 1], g_hi[:, 1], kv)
                tl, tu = tl + x[0], tu + x[1]
            elif ax == 2:      # d v_z'/d phi = -sin(phi) (T1 + T2) / m
                x = interval_mul(g_lo[:, 1], g_hi[:, 1], *interval_scale(sin_l, sin_h, -s / m))
                tl, tu = tl + x[0], tu + x[1]
            elif ax == 3:      # d phi'/d omega = 1, d omega'/d omega = -Cd_phi/Iyy
                tl, tu = tl + g_lo[:, 2], tu + g_hi[:, 2]
                x = interval_scale(g_lo[:, 3], g_hi[:, 3], ko)
                tl, tu = tl + x[0], tu + x[1]
            spread = spread + np.maximum(np.abs(tl), np.abs(tu)) * rad[:, ax]
        centred = cc - spread
        centred = centred - 1e-9 * (1.0 + sum(np.abs(v) for v in cc_terms) + spread)
        val = np.maximum(direct, centred)
        better = val > best
        best = np.where(better, val, best)
        best_u[better] = u
    return best, best_u
