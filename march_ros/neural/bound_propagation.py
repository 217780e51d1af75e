"""Interval bound propagation (IBP) through the MLP: intervals of ``h``, ``grad h``, ``Hess h`` over boxes.

A box is ``[lo, hi]`` in state coordinates ``(z, v_z, phi, omega)``; the
enclosures are vectorised over a batch of boxes (arrays of shape (N, 4)).

* The first layer is exact per neuron: its phi part
  ``W[:,2] sin phi + W[:,3] cos phi`` is one sinusoid.
* Forward mode: intervals of every pre-activation and of its first and second
  state derivatives (``tanh'`` and ``tanh''`` over each pre-activation interval),
  giving an interval gradient and an interval Hessian (10 distinct entries).
* Backward mode: interval propagation of ``dh/ds`` through ``tanh' = 1 - tanh^2``
  and the chain rule through the features give a second interval gradient.
* Mean-value and second-order forms around the box centre tighten both.
"""
from __future__ import annotations

import numpy as np

from .intervals import (interval_mul, interval_mul_nonneg, sinusoid_interval, tanh_derivative_interval,
                        tanh_second_derivative_interval)
from .mlp import MLP, STATE_DIM

__all__ = ["ibp_value_gradient", "check_boxes"]


def check_boxes(lo, hi):
    """``lo``, ``hi`` as float64 arrays of shape (N, 4); ValueError unless they are boxes (``lo <= hi``)."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    if lo.ndim != 2 or lo.shape[1] != STATE_DIM or lo.shape != hi.shape:
        raise ValueError(f"ibp: lo and hi must both have shape (N, {STATE_DIM}), got {lo.shape}, {hi.shape}")
    if np.any(lo > hi):
        raise ValueError("ibp: every box needs lo <= hi")
    return lo, hi


def _linear_interval(w, lo, hi):
    """Interval of ``w @ x`` over axis 1 of x: x interval (N, in, k) -> (N, out, k)."""
    c, r = 0.5 * (lo + hi), 0.5 * (hi - lo)
    cc = np.tensordot(c, w, axes=([1], [1])).transpose(0, 2, 1)
    rr = np.tensordot(r, np.abs(w), axes=([1], [1])).transpose(0, 2, 1)
    return cc - rr, cc + rr


# the 10 distinct entries (row <= col) of a symmetric 4 x 4 Hessian
_ROW, _COL = np.triu_indices(STATE_DIM)
_PHIPHI = int(np.flatnonzero((_ROW == 2) & (_COL == 2))[0])
_DIAG = np.flatnonzero(_ROW == _COL)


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
    sl, sh = sinusoid_interval(amp, theta, lo[:, 2], hi[:, 2])
    zl, zu = zc - zr + sl, zc + zr + sh
    n, hdim = lo.shape[0], w.shape[0]
    # d z / d x: columns (z, v_z, phi, omega); the phi column is amp cos(phi + theta)
    jl = np.zeros((n, hdim, STATE_DIM))
    ju = np.zeros((n, hdim, STATE_DIM))
    for col, a_col in ((0, 0), (1, 1), (3, 2)):
        jl[:, :, col] = A[:, a_col]
        ju[:, :, col] = A[:, a_col]
    pl, ph = sinusoid_interval(amp, theta + 0.5 * np.pi, lo[:, 2], hi[:, 2])
    jl[:, :, 2], ju[:, :, 2] = pl, ph
    # d2 z / dx2: only (phi, phi) = -amp sin(phi + theta)
    hl = np.zeros((n, hdim, _ROW.size))
    hu = np.zeros((n, hdim, _ROW.size))
    hl[:, :, _PHIPHI], hu[:, :, _PHIPHI] = -sh, -sl
    return (zl, zu), (jl, ju), (hl, hu)


def _outer_interval(jl, ju):
    """Interval of ``J[..., a] J[..., b]`` for the 10 pairs a <= b; squares kept non-negative."""
    ol, ou = interval_mul(jl[..., _ROW], ju[..., _ROW], jl[..., _COL], ju[..., _COL])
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
    The first layer is exact per neuron (its phi part is one sinusoid). With
    ``return_hessian`` the interval Hessian ``(H_lo, H_hi)``, shape (N, 4, 4) each, follows.
    """
    lo, hi = check_boxes(lo, hi)
    n = lo.shape[0]
    (zl, zu), (jl, ju), (hl, hu) = _first_layer(mlp, lo, hi)
    pre = [(zl, zu)]
    nh = len(mlp.weights) - 1
    for k in range(nh):
        # activation of layer k and its derivatives (forward mode)
        tl, tu = tanh_derivative_interval(zl, zu)
        al, ah = np.tanh(zl), np.tanh(zu)
        jal, jau = interval_mul_nonneg(jl, ju, tl[..., None], tu[..., None])
        if hessian:
            ql, qu = tanh_second_derivative_interval(zl, zu)
            ol, ou = _outer_interval(jl, ju)
            x1 = interval_mul(ql[..., None], qu[..., None], ol, ou)
            x2 = interval_mul_nonneg(hl, hu, tl[..., None], tu[..., None])
            hal, hau = x1[0] + x2[0], x1[1] + x2[1]
        w, b = mlp.weights[k + 1], mlp.biases[k + 1]
        c, r = 0.5 * (al + ah), 0.5 * (ah - al)
        zc, zr = c @ w.T + b, r @ np.abs(w).T
        zl, zu = zc - zr, zc + zr
        jl, ju = _linear_interval(w, jal, jau)
        if hessian:
            hl, hu = _linear_interval(w, hal, hau)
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
        tl, tu = tanh_derivative_interval(*pre[k])
        ml, mu = interval_mul_nonneg(dl, du, tl, tu)
        if k == 0:
            break
        mc, mr = 0.5 * (ml + mu), 0.5 * (mu - ml)
        wk = mlp.weights[k]
        dl, du = mc @ wk - mr @ np.abs(wk), mc @ wk + mr @ np.abs(wk)
    # ml/mu: dh/dz0 (N, H0); dz0/dx interval from the first layer
    _, (j0l, j0u), _ = _first_layer(mlp, lo, hi)
    prod = interval_mul(ml[..., None], mu[..., None], j0l, j0u)
    g_lo = np.maximum(g_lo, prod[0].sum(axis=1))
    g_hi = np.minimum(g_hi, prod[1].sum(axis=1))
    xc = 0.5 * (lo + hi)
    rad = 0.5 * (hi - lo)
    hc, gc = mlp.value_and_gradient(xc)
    if hessian:
        hpair = np.maximum(np.abs(hl[:, 0]), np.abs(hu[:, 0]))    # (N, 10)
        habs = np.empty((n, STATE_DIM, STATE_DIM))
        habs[:, _ROW, _COL] = hpair
        habs[:, _COL, _ROW] = hpair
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
        H_lo[:, _ROW, _COL] = hl[:, 0]
        H_lo[:, _COL, _ROW] = hl[:, 0]
        H_hi[:, _ROW, _COL] = hu[:, 0]
        H_hi[:, _COL, _ROW] = hu[:, 0]
        return h_lo, h_hi, g_lo, g_hi, H_lo, H_hi
    return h_lo, h_hi, g_lo, g_hi
