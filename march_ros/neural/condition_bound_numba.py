"""The numba version of ``condition_bound.cell_condition_lower_bound``: the same bound, box by box.

The same enclosures as the numpy reference (``bound_propagation``,
``quadcopter_intervals``, ``condition_bound``), box by box in scalar code (no
large temporaries): exact first layer, forward-mode intervals of the
activations, their state Jacobians and Hessians (10 distinct entries),
backward interval gradient, mean-value / second-order forms, the quadcopter's
interval dynamics and the 9 fixed-control candidates. ``test_neural_oracle``
checks it against the numpy reference and by sampling.
"""
from __future__ import annotations

import math

import numpy as np

from .intervals import TANH_SECOND_ARGMAX, TANH_SECOND_MAX

try:
    import numba as nb
except ImportError:  # pragma: no cover - numba is a dependency
    nb = None

__all__ = ["available", "pack", "bounds"]

TWO_PI = 2.0 * math.pi
_PA, _PB = np.triu_indices(4)
_NP = 10


def available() -> bool:
    """Whether numba is installed (else only the numpy reference runs)."""
    return nb is not None


def pack(mlp):
    """Padded float64 arrays of an MLP for the kernel."""
    w0, b0 = mlp.weights[0], mlp.biases[0]
    off, sc = mlp.x_offset, mlp.x_scale
    A = np.stack([w0[:, 0] / sc[0], w0[:, 1] / sc[1], w0[:, 4] / sc[3]], axis=1)
    const = b0 - A @ np.array([off[0], off[1], off[3]])
    amp = np.hypot(w0[:, 2], w0[:, 3])
    theta = np.arctan2(w0[:, 3], w0[:, 2])
    rest = mlp.weights[1:]
    hmax = max([w0.shape[0]] + [w.shape[0] for w in rest] + [w.shape[1] for w in rest])
    L = len(rest)
    W = np.zeros((L, hmax, hmax))
    B = np.zeros((L, hmax))
    sizes = np.zeros(L + 1, dtype=np.int64)
    sizes[0] = w0.shape[0]
    for k, (w, b) in enumerate(zip(rest, mlp.biases[1:])):
        W[k, :w.shape[0], :w.shape[1]] = w
        B[k, :w.shape[0]] = b
        sizes[k + 1] = w.shape[0]
    return (np.ascontiguousarray(A), const.copy(), amp, theta, W, B, sizes,
            np.ascontiguousarray(w0), b0.copy(), off.copy(), sc.copy())


if nb is not None:
    _jit = nb.njit(cache=True, fastmath=False, nogil=True)

    @_jit
    def _contains(lo, hi, c):
        k = math.ceil((lo - c) / TWO_PI)
        return c + TWO_PI * k <= hi

    @_jit
    def _isin(lo, hi):
        a, b = math.sin(lo), math.sin(hi)
        l, u = min(a, b), max(a, b)
        full = (hi - lo) >= TWO_PI
        if full or _contains(lo, hi, 0.5 * math.pi):
            u = 1.0
        if full or _contains(lo, hi, -0.5 * math.pi):
            l = -1.0
        return l, u

    @_jit
    def _icos(lo, hi):
        a, b = math.cos(lo), math.cos(hi)
        l, u = min(a, b), max(a, b)
        full = (hi - lo) >= TWO_PI
        if full or _contains(lo, hi, 0.0):
            u = 1.0
        if full or _contains(lo, hi, math.pi):
            l = -1.0
        return l, u

    @_jit
    def _mul(al, au, bl, bu):
        p1, p2, p3, p4 = al * bl, al * bu, au * bl, au * bu
        return min(min(p1, p2), min(p3, p4)), max(max(p1, p2), max(p3, p4))

    @_jit
    def _mulpos(al, au, tl, tu):
        return min(al * tl, al * tu), max(au * tl, au * tu)

    @_jit
    def _tp(zl, zu):
        dl = 1.0 - math.tanh(zl) ** 2
        du = 1.0 - math.tanh(zu) ** 2
        hi = 1.0 if (zl <= 0.0 and zu >= 0.0) else max(dl, du)
        return max(min(dl, du), 0.0), hi

    @_jit
    def _tpp1(z):
        t = math.tanh(z)
        return -2.0 * t * (1.0 - t * t)

    @_jit
    def _tpp(zl, zu):
        a, b = _tpp1(zl), _tpp1(zu)
        lo, hi = min(a, b), max(a, b)
        if zl <= -TANH_SECOND_ARGMAX and zu >= -TANH_SECOND_ARGMAX:
            hi = TANH_SECOND_MAX
        if zl <= TANH_SECOND_ARGMAX and zu >= TANH_SECOND_ARGMAX:
            lo = -TANH_SECOND_MAX
        return lo, hi

    @_jit
    def _row_interval(W, l, k, nin, xl, xu, c):
        """Interval of ``sum_j W[l, k, j] x[j, c]`` for ``x`` in ``[xl, xu]`` (centre and radius)."""
        cc = 0.0
        rr = 0.0
        for j in range(nin):
            w = W[l, k, j]
            cc += w * 0.5 * (xl[j, c] + xu[j, c])
            rr += abs(w) * 0.5 * (xu[j, c] - xl[j, c])
        return cc - rr, cc + rr

    @_jit
    def _add_velocity_terms(tl, tu, g_lo, g_hi, pos, vel, k):
        """``[tl, tu] + [grad h]_pos + k [grad h]_vel``: the terms of d c / d vel from ``pos' = vel`` and the
        linear drag ``vel' = k vel + ...``."""
        tl += g_lo[pos]
        tu += g_hi[pos]
        tl += min(g_lo[vel] * k, g_hi[vel] * k)
        tu += max(g_lo[vel] * k, g_hi[vel] * k)
        return tl, tu

    @_jit
    def _forward(xc, A, const, amp, theta, w0, b0, off, sc, W, B, sizes):
        """h and grad h at one point (the MLP in state coordinates)."""
        L = W.shape[0]
        hmax = W.shape[1]
        a = np.zeros(hmax)
        d = np.zeros((hmax, 4))
        s = (xc[0] - off[0]) / sc[0], (xc[1] - off[1]) / sc[1], math.sin(xc[2]), math.cos(xc[2]), \
            (xc[3] - off[3]) / sc[3]
        ds2 = math.cos(xc[2])
        ds3 = -math.sin(xc[2])
        n0 = sizes[0]
        for k in range(n0):
            z = b0[k]
            for i in range(5):
                z += w0[k, i] * s[i]
            t = math.tanh(z)
            tp = 1.0 - t * t
            a[k] = t
            d[k, 0] = tp * w0[k, 0] / sc[0]
            d[k, 1] = tp * w0[k, 1] / sc[1]
            d[k, 2] = tp * (w0[k, 2] * ds2 + w0[k, 3] * ds3)
            d[k, 3] = tp * w0[k, 4] / sc[3]
        nin = n0
        for l in range(L):
            nout = sizes[l + 1]
            a2 = np.zeros(hmax)
            d2 = np.zeros((hmax, 4))
            for k in range(nout):
                z = B[l, k]
                for j in range(nin):
                    z += W[l, k, j] * a[j]
                for c in range(4):
                    acc = 0.0
                    for j in range(nin):
                        acc += W[l, k, j] * d[j, c]
                    d2[k, c] = acc
                if l < L - 1:
                    t = math.tanh(z)
                    tp = 1.0 - t * t
                    a2[k] = t
                    for c in range(4):
                        d2[k, c] *= tp
                else:
                    a2[k] = z
            a, d, nin = a2, d2, nout
        return a[0], d[0, :]

    @nb.njit(cache=True, parallel=True, nogil=True)
    def _bounds(lo, hi, A, const, amp, theta, w0, b0, off, sc, W, B, sizes, pa, pb,
                params, ulo, uhi, gamma, out, out_u):
        n = lo.shape[0]
        L = W.shape[0]
        hmax = W.shape[1]
        nh = L  # hidden layers = 1 (first) + L - 1; L >= 1 maps to the output at l = L - 1
        m, cdv, grav, iyy, cdp, arm = params[0], params[1], params[2], params[3], params[4], params[5]
        for i in nb.prange(n):
            # --- layer 0 (exact per neuron)
            cz, rz = 0.5 * (lo[i, 0] + hi[i, 0]), 0.5 * (hi[i, 0] - lo[i, 0])
            cv, rv = 0.5 * (lo[i, 1] + hi[i, 1]), 0.5 * (hi[i, 1] - lo[i, 1])
            co, ro = 0.5 * (lo[i, 3] + hi[i, 3]), 0.5 * (hi[i, 3] - lo[i, 3])
            plo, phi_ = lo[i, 2], hi[i, 2]
            n0 = sizes[0]
            # intervals as (lower, upper) arrays: pre-activations z, their Jacobians j and Hessian pairs h
            zl, zu = np.empty(hmax), np.empty(hmax)
            jl, ju = np.zeros((hmax, 4)), np.zeros((hmax, 4))
            hl, hu = np.zeros((hmax, _NP)), np.zeros((hmax, _NP))
            pre_l, pre_u = np.zeros((nh, hmax)), np.zeros((nh, hmax))
            j0l, j0u = np.zeros((hmax, 4)), np.zeros((hmax, 4))
            for k in range(n0):
                zc = A[k, 0] * cz + A[k, 1] * cv + A[k, 2] * co + const[k]
                zr = abs(A[k, 0]) * rz + abs(A[k, 1]) * rv + abs(A[k, 2]) * ro
                sl, sh = _isin(plo + theta[k], phi_ + theta[k])
                zl[k] = zc - zr + amp[k] * sl
                zu[k] = zc + zr + amp[k] * sh
                jl[k, 0] = A[k, 0]
                ju[k, 0] = A[k, 0]
                jl[k, 1] = A[k, 1]
                ju[k, 1] = A[k, 1]
                jl[k, 3] = A[k, 2]
                ju[k, 3] = A[k, 2]
                ql, qh = _isin(plo + theta[k] + 0.5 * math.pi, phi_ + theta[k] + 0.5 * math.pi)
                jl[k, 2] = amp[k] * ql
                ju[k, 2] = amp[k] * qh
                hl[k, 7] = -amp[k] * sh      # pair (2, 2) is index 7 of triu_indices(4)
                hu[k, 7] = -amp[k] * sl
                pre_l[0, k] = zl[k]
                pre_u[0, k] = zu[k]
                for c in range(4):
                    j0l[k, c] = jl[k, c]
                    j0u[k, c] = ju[k, c]
            nin = n0
            # --- hidden layers and the output, forward mode
            for l in range(L):
                # the activations' intervals, with their Jacobians and Hessian pairs
                al, au = np.empty(nin), np.empty(nin)
                jal, jau = np.empty((nin, 4)), np.empty((nin, 4))
                hal, hau = np.empty((nin, _NP)), np.empty((nin, _NP))
                for k in range(nin):
                    tl, tu = _tp(zl[k], zu[k])
                    ql, qu = _tpp(zl[k], zu[k])
                    al[k] = math.tanh(zl[k])
                    au[k] = math.tanh(zu[k])
                    for c in range(4):
                        jal[k, c], jau[k, c] = _mulpos(jl[k, c], ju[k, c], tl, tu)
                    for p in range(_NP):
                        a_, b_ = pa[p], pb[p]
                        if a_ == b_:
                            x, y = jl[k, a_], ju[k, a_]
                            sq_hi = max(x * x, y * y)
                            sq_lo = 0.0 if (x <= 0.0 and y >= 0.0) else min(x * x, y * y)
                            ol, ou = sq_lo, sq_hi
                        else:
                            ol, ou = _mul(jl[k, a_], ju[k, a_], jl[k, b_], ju[k, b_])
                        x1l, x1u = _mul(ql, qu, ol, ou)
                        x2l, x2u = _mulpos(hl[k, p], hu[k, p], tl, tu)
                        hal[k, p] = x1l + x2l
                        hau[k, p] = x1u + x2u
                nout = sizes[l + 1]
                for k in range(nout):
                    zc = B[l, k]
                    zr = 0.0
                    for j in range(nin):
                        w = W[l, k, j]
                        aw = abs(w)
                        zc += w * 0.5 * (al[j] + au[j])
                        zr += aw * 0.5 * (au[j] - al[j])
                    zl[k] = zc - zr
                    zu[k] = zc + zr
                    for c in range(4):
                        jl[k, c], ju[k, c] = _row_interval(W, l, k, nin, jal, jau, c)
                    for p in range(_NP):
                        hl[k, p], hu[k, p] = _row_interval(W, l, k, nin, hal, hau, p)
                    if l + 1 < nh:
                        pre_l[l + 1, k] = zl[k]
                        pre_u[l + 1, k] = zu[k]
                nin = nout
            h_lo, h_hi = zl[0], zu[0]
            g_lo = np.empty(4)
            g_hi = np.empty(4)
            for c in range(4):
                g_lo[c] = jl[0, c]
                g_hi[c] = ju[0, c]
            # --- backward interval gradient
            dl = np.empty(hmax)
            du = np.empty(hmax)
            nl_ = sizes[nh - 1]
            for j in range(nl_):
                dl[j] = W[L - 1, 0, j]
                du[j] = W[L - 1, 0, j]
            ml = np.empty(hmax)
            mu = np.empty(hmax)
            for kk in range(nh - 1, -1, -1):
                nk = sizes[kk]
                for j in range(nk):
                    tl, tu = _tp(pre_l[kk, j], pre_u[kk, j])
                    ml[j], mu[j] = _mulpos(dl[j], du[j], tl, tu)
                if kk == 0:
                    break
                nprev = sizes[kk - 1]
                for j in range(nprev):
                    cc = 0.0
                    rr = 0.0
                    for q in range(nk):
                        w = W[kk - 1, q, j]
                        cc += 0.5 * (ml[q] + mu[q]) * w
                        rr += 0.5 * (mu[q] - ml[q]) * abs(w)
                    dl[j] = cc - rr
                    du[j] = cc + rr
            for c in range(4):
                sl_ = 0.0
                su_ = 0.0
                for j in range(n0):
                    a_, b_ = _mul(ml[j], mu[j], j0l[j, c], j0u[j, c])
                    sl_ += a_
                    su_ += b_
                g_lo[c] = max(g_lo[c], sl_)
                g_hi[c] = min(g_hi[c], su_)
            # --- mean-value and second-order forms around the centre
            xc = np.empty(4)
            rad = np.empty(4)
            for c in range(4):
                xc[c] = 0.5 * (lo[i, c] + hi[i, c])
                rad[c] = 0.5 * (hi[i, c] - lo[i, c])
            hc, gc = _forward(xc, A, const, amp, theta, w0, b0, off, sc, W, B, sizes)
            habs = np.empty((4, 4))
            for p in range(_NP):
                v = max(abs(hl[0, p]), abs(hu[0, p]))
                habs[pa[p], pb[p]] = v
                habs[pb[p], pa[p]] = v
            h2 = 0.0
            for a_ in range(4):
                gs = 0.0
                for b_ in range(4):
                    gs += habs[a_, b_] * rad[b_]
                    h2 += 0.5 * rad[a_] * habs[a_, b_] * rad[b_]
                g_lo[a_] = max(g_lo[a_], gc[a_] - gs)
                g_hi[a_] = min(g_hi[a_], gc[a_] + gs)
                h2 += abs(gc[a_]) * rad[a_]
            h_lo = max(h_lo, hc - h2)
            h_hi = min(h_hi, hc + h2)
            spread = 0.0
            for c in range(4):
                spread += max(abs(g_lo[c]), abs(g_hi[c])) * rad[c]
            h_lo = max(h_lo, hc - spread)
            h_hi = min(h_hi, hc + spread)
            # --- the condition with the quadcopter's interval dynamics
            vzl, vzu = lo[i, 1], hi[i, 1]
            k1 = -cdv / m
            vdl, vdu = min(vzl * k1, vzu * k1) - grav, max(vzl * k1, vzu * k1) - grav
            cl_, ch_ = _icos(lo[i, 2], hi[i, 2])
            oml, omu = lo[i, 3], hi[i, 3]
            k2 = -cdp / iyy
            odl, odu = min(oml * k2, omu * k2), max(oml * k2, omu * k2)
            t1 = _mul(g_lo[0], g_hi[0], vzl, vzu)
            t2 = _mul(g_lo[1], g_hi[1], vdl, vdu)
            t3 = _mul(g_lo[2], g_hi[2], oml, omu)
            t4 = _mul(g_lo[3], g_hi[3], odl, odu)
            base = t1[0] + t2[0] + t3[0] + t4[0] + gamma * h_lo
            mag = (max(abs(t1[0]), abs(t1[1])) + max(abs(t2[0]), abs(t2[1])) + max(abs(t3[0]), abs(t3[1]))
                   + max(abs(t4[0]), abs(t4[1])) + max(abs(gamma * h_lo), abs(gamma * h_hi)))
            pcl, pcu = _mul(g_lo[1], g_hi[1], cl_ / m, ch_ / m)
            pol, pou = g_lo[3] * (arm / iyy), g_hi[3] * (arm / iyy)
            best = -np.inf
            bu0 = 0.0
            bu1 = 0.0
            # centred form pieces
            Hl = np.empty((4, 4))
            Hu = np.empty((4, 4))
            for p in range(_NP):
                Hl[pa[p], pb[p]] = hl[0, p]
                Hl[pb[p], pa[p]] = hl[0, p]
                Hu[pa[p], pb[p]] = hu[0, p]
                Hu[pb[p], pa[p]] = hu[0, p]
            snl, snh = _isin(lo[i, 2], hi[i, 2])
            cosc = math.cos(xc[2])
            Fl = np.empty(4)
            Fu = np.empty(4)
            for i0 in range(3):
                u0 = ulo[0] if i0 == 0 else (0.5 * (ulo[0] + uhi[0]) if i0 == 1 else uhi[0])
                for i1 in range(3):
                    u1 = ulo[1] if i1 == 0 else (0.5 * (ulo[1] + uhi[1]) if i1 == 1 else uhi[1])
                    s_, d_ = u0 + u1, u1 - u0
                    al_, au_ = min(pcl * s_, pcu * s_), max(pcl * s_, pcu * s_)
                    bl_, bu_ = min(pol * d_, pou * d_), max(pol * d_, pou * d_)
                    direct = base + al_ + bl_
                    direct -= 1e-9 * (1.0 + mag + max(abs(al_), abs(au_)) + max(abs(bl_), abs(bu_)))
                    # centred form
                    csl = min(cl_ / m * s_, ch_ / m * s_)
                    csu = max(cl_ / m * s_, ch_ / m * s_)
                    Fl[0], Fu[0] = vzl, vzu
                    Fl[1], Fu[1] = vdl + csl, vdu + csu
                    Fl[2], Fu[2] = oml, omu
                    Fl[3], Fu[3] = odl + (arm / iyy) * d_, odu + (arm / iyy) * d_
                    f0 = xc[1]
                    f1 = k1 * xc[1] - grav + cosc * s_ / m
                    f2 = xc[3]
                    f3 = k2 * xc[3] + (arm / iyy) * d_
                    c0, c1, c2, c3, c4 = gc[0] * f0, gc[1] * f1, gc[2] * f2, gc[3] * f3, gamma * hc
                    cc = c0 + c1 + c2 + c3 + c4
                    cmag = abs(c0) + abs(c1) + abs(c2) + abs(c3) + abs(c4)
                    spread = 0.0
                    for ax in range(4):
                        tl = gamma * g_lo[ax]
                        tu = gamma * g_hi[ax]
                        for q in range(4):
                            xl, xu = _mul(Hl[ax, q], Hu[ax, q], Fl[q], Fu[q])
                            tl += xl
                            tu += xu
                        if ax == 1:
                            tl, tu = _add_velocity_terms(tl, tu, g_lo, g_hi, 0, 1, k1)
                        elif ax == 2:
                            e = -s_ / m
                            sl2, su2 = min(snl * e, snh * e), max(snl * e, snh * e)
                            xl, xu = _mul(g_lo[1], g_hi[1], sl2, su2)
                            tl += xl
                            tu += xu
                        elif ax == 3:
                            tl, tu = _add_velocity_terms(tl, tu, g_lo, g_hi, 2, 3, k2)
                        spread += max(abs(tl), abs(tu)) * rad[ax]
                    centred = cc - spread - 1e-9 * (1.0 + cmag + spread)
                    val = max(direct, centred)
                    if val > best:
                        best = val
                        bu0 = u0
                        bu1 = u1
            out[i] = best
            out_u[i, 0] = bu0
            out_u[i, 1] = bu1


def bounds(mlp, packed, params: dict, ulo, uhi, lo, hi, gamma):
    """Kernel entry: (bound (N,), best_u (N, 2))."""
    A, const, amp, theta, W, B, sizes, w0, b0, off, sc = packed
    n = lo.shape[0]
    out = np.empty(n)
    out_u = np.empty((n, 2))
    prm = np.array([params["mass"], params["Cd_v"], params["gravity"], params["Iyy"], params["Cd_phi"],
                    params["arm"]])
    _bounds(np.ascontiguousarray(lo, dtype=np.float64), np.ascontiguousarray(hi, dtype=np.float64),
            A, const, amp, theta, w0, b0, off, sc, W, B, sizes, _PA.astype(np.int64), _PB.astype(np.int64),
            prm, np.asarray(ulo, dtype=np.float64), np.asarray(uhi, dtype=np.float64), float(gamma), out, out_u)
    return out, out_u
