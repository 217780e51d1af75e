"""Fused stencil gather + upwind derivatives, compiled with numba.

The same arithmetic as :mod:`march_ros.finite_differences` plus the gathers
of :class:`march_ros.hamiltonian.HamiltonianEvaluator`, done per cell in one
compiled loop (no ``(2r+1, M)`` temporaries, one pass over memory), and the
numerical Hamiltonian (upwind: ``_upwind_hamiltonian``, specialised for one or
two controls without disturbance in ``_upwind_hamiltonian2``; or local LF). The
numpy path stays as the reference; tests check the two agree to rounding.

WENO5 and the first-order scheme with local LF (WENO5 + LF is the setting of the quadcopter configs)
have a kernel of their own (``_llf_blocks_py``): blocks of 256 cells, the multi-index stepped from
cell to cell, the stencils of one axis gathered into a block buffer, and both one-sided derivatives
(:func:`_weno5_pair`, :func:`_first_pair`) in one loop the compiler vectorises. Both its builds give
the same bits, and those of the generic kernel's serial build (test/engine/test_llf_block_kernel.py),
except where the Hamiltonians run across cells (:func:`_llf_block_across`: the table's LF rates, at
most ``LLF_ACROSS_MAX_DIM`` axes): there the sums are added in axis order, which gives the generic
bits on the shipped systems and equals them to rounding on dense 4-D dynamics.

A cell's ``f``, ``g``, ``k`` come from a grid-wide table or from per-cell arrays (``dyn_index``); the
per-cell arrays of a system with a compiled cell function are computed from the cells' coordinates by
:func:`march_ros.cell_dynamics.cell_arrays` (no arrays of the grid's size).
"""
from __future__ import annotations

import numpy as np

from .cell_index import next_index as _next_index
from .cell_index import named_copy as _named_copy
from .cell_index import unravel as _unravel

try:  # numba is a dependency, but the core still works without it
    import numba as nb
    from numba.extending import intrinsic
except ImportError:  # pragma: no cover
    nb = None

__all__ = ["AVAILABLE", "fused_derivatives", "SCHEME_IDS"]

AVAILABLE = nb is not None
SCHEME_IDS = {"first": 0, "eno2": 1, "weno3": 2, "weno5": 3}
BOUNDARY_IDS = {"linear": 0, "away_from_zero": 1}
DISSIPATION_IDS = {"upwind": 0, "llf": 1}
_PIVOT_TOL = 1e-12  # = hamiltonian.PIVOT_TOL
_BOX_TOL = 1e-9  # = hamiltonian.BOX_TOL

_BLOCK = 2048

if AVAILABLE:
    @nb.njit(cache=True, inline="always", fastmath=True, error_model="numpy")
    def _weno3_side(a, b, c):
        phi0 = 0.5 * (3.0 * b - a)
        phi1 = 0.5 * (b + c)
        beta0 = (b - a) ** 2
        beta1 = (c - b) ** 2
        eps = 1e-6 * max(a * a, b * b, c * c) + 1e-99
        a0 = (1.0 / 3.0) / (eps + beta0) ** 2
        a1 = (2.0 / 3.0) / (eps + beta1) ** 2
        return (a0 * phi0 + a1 * phi1) / (a0 + a1)

    @nb.njit(cache=True, inline="always", fastmath=True, error_model="numpy")
    def _weno5_side(v1, v2, v3, v4, v5):
        phi1 = v1 / 3.0 - 7.0 * v2 / 6.0 + 11.0 * v3 / 6.0
        phi2 = -v2 / 6.0 + 5.0 * v3 / 6.0 + v4 / 3.0
        phi3 = v3 / 3.0 + 5.0 * v4 / 6.0 - v5 / 6.0
        s1 = 13.0 / 12.0 * (v1 - 2 * v2 + v3) ** 2 + 0.25 * (v1 - 4 * v2 + 3 * v3) ** 2
        s2 = 13.0 / 12.0 * (v2 - 2 * v3 + v4) ** 2 + 0.25 * (v2 - v4) ** 2
        s3 = 13.0 / 12.0 * (v3 - 2 * v4 + v5) ** 2 + 0.25 * (3 * v3 - 4 * v4 + v5) ** 2
        eps = 1e-6 * max(v1 * v1, v2 * v2, v3 * v3, v4 * v4, v5 * v5) + 1e-99
        a1 = 0.1 / (s1 + eps) ** 2
        a2 = 0.6 / (s2 + eps) ** 2
        a3 = 0.3 / (s3 + eps) ** 2
        return (a1 * phi1 + a2 * phi2 + a3 * phi3) / (a1 + a2 + a3)

    @nb.njit(cache=True, inline="always", fastmath=True, error_model="numpy")
    def _gather_axis(values, c, i, n, st, periodic, radius, boundary, s):
        """Values at offsets -radius..radius along one axis around flat cell c into s.

        ``i`` is the cell's index along the axis, ``n`` the axis length and
        ``st`` its stride. Interior cells (the common case) take a branch-free
        path; near an edge the axis wraps (periodic) or is extrapolated.
        """
        if i >= radius and i < n - radius:
            for o in range(-radius, radius + 1):
                s[o + radius] = values[c + o * st]
            return
        for o in range(-radius, radius + 1):
            j = i + o
            if periodic:
                if j < 0:
                    j += n
                elif j >= n:
                    j -= n
                s[o + radius] = values[c + (j - i) * st]
            elif j < 0 or j >= n:
                if j < 0:
                    e = 0
                    inner = 1
                    k = -j
                else:
                    e = n - 1
                    inner = n - 2
                    k = j - (n - 1)
                ve = values[c + (e - i) * st]
                vi = values[c + (inner - i) * st]
                if boundary == 0:
                    s[o + radius] = ve + k * (ve - vi)
                else:
                    sg = 1.0 if ve > 0 else (-1.0 if ve < 0 else 0.0)
                    s[o + radius] = ve + k * sg * abs(ve - vi)
            else:
                s[o + radius] = values[c + o * st]

    @nb.njit(cache=True, inline="always", fastmath=True, error_model="numpy")
    def _stencil_derivatives(s, hd, scheme, r):
        """Left/right derivative from the gathered stencil ``s`` (centre at index r)."""
        if scheme == 0:
            return (s[r] - s[r - 1]) / hd, (s[r + 1] - s[r]) / hd
        elif scheme == 1:
            d2m = (s[r] - 2 * s[r - 1] + s[r - 2]) / (hd * hd)
            d20 = (s[r + 1] - 2 * s[r] + s[r - 1]) / (hd * hd)
            d2p = (s[r + 2] - 2 * s[r + 1] + s[r]) / (hd * hd)
            left = d2m if abs(d2m) <= abs(d20) else d20
            right = d20 if abs(d20) <= abs(d2p) else d2p
            return ((s[r] - s[r - 1]) / hd + 0.5 * hd * left,
                    (s[r + 1] - s[r]) / hd - 0.5 * hd * right)
        elif scheme == 2:
            dm0 = (s[r - 1] - s[r - 2]) / hd
            dm1 = (s[r] - s[r - 1]) / hd
            dm2 = (s[r + 1] - s[r]) / hd
            dp2 = (s[r + 2] - s[r + 1]) / hd
            return _weno3_side(dm0, dm1, dm2), _weno3_side(dp2, dm2, dm1)
        else:
            q0 = (s[1] - s[0]) / hd
            q1 = (s[2] - s[1]) / hd
            q2 = (s[3] - s[2]) / hd
            q3 = (s[4] - s[3]) / hd
            q4 = (s[5] - s[4]) / hd
            q5 = (s[6] - s[5]) / hd
            return _weno5_side(q0, q1, q2, q3, q4), _weno5_side(q5, q4, q3, q2, q1)

    def _kernel_py(values, cells, shape, strides, periodic, h, scheme, radius, boundary, pm, pp):
        ndim = shape.size
        m = cells.size
        for blk in nb.prange((m + _BLOCK - 1) // _BLOCK):
            s = np.empty(7)  # scratch per block, not per cell
            idx = np.empty(ndim, dtype=np.int64)
            for t in range(blk * _BLOCK, min(m, (blk + 1) * _BLOCK)):
                c = cells[t]
                _unravel(c, shape, idx)
                for d in range(ndim):
                    _gather_axis(values, c, idx[d], shape[d], strides[d], periodic[d], radius, boundary, s)
                    a, b = _stencil_derivatives(s, h[d], scheme, radius)
                    pm[d, t] = a
                    pp[d, t] = b

    @nb.njit(cache=True, error_model="numpy")
    def _upwind_value(t, f, g, k, u, dlo, dhi, pbar, jump, ctrl, nc, rest):
        """min over disturbance vertices of sum_i v_i pbar_i + |v_i| jump_i, v = f + g u + k d.
        Without a disturbance only the controlled axes ctrl[:nc] are summed (rest: the others)."""
        nd = dlo.size
        nu = u.size
        if nd == 0:
            tot = rest
            for c in range(nc):
                i = ctrl[c]
                v = f[i, t]
                for j in range(nu):
                    v += g[i, j, t] * u[j]
                tot += v * pbar[i] + abs(v) * jump[i]
            return tot
        worst = np.inf
        for dv in range(1 << nd):
            tot = 0.0
            for i in range(pbar.size):
                v = f[i, t]
                for j in range(nu):
                    v += g[i, j, t] * u[j]
                for j in range(nd):
                    v += k[i, j, t] * (dhi[j] if (dv >> j) & 1 else dlo[j])
                tot += v * pbar[i] + abs(v) * jump[i]
            worst = min(worst, tot)
        return worst

    @nb.njit(cache=True, error_model="numpy")
    def _solve_small(a, b, q, x):
        """Solve the leading q x q system a x = b (q = 1, 2 closed form, else partial pivoting, in
        place); False when singular. Same arithmetic as hamiltonian._solve."""
        if q == 1:
            if a[0, 0] == 0.0:
                return False
            x[0] = b[0] / a[0, 0]
            return True
        scale = 0.0
        for r in range(q):
            for c in range(q):
                scale = max(scale, abs(a[r, c]))
        if not scale > 0:
            return False
        if q == 2:
            det = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
            if not abs(det) > _PIVOT_TOL * scale * scale:
                return False
            x[0] = (b[0] * a[1, 1] - a[0, 1] * b[1]) / det
            x[1] = (a[0, 0] * b[1] - a[1, 0] * b[0]) / det
            return True
        for c in range(q):
            piv = c
            for r in range(c + 1, q):
                if abs(a[r, c]) > abs(a[piv, c]):
                    piv = r
            if not abs(a[piv, c]) > _PIVOT_TOL * scale:
                return False
            if piv != c:
                for cc in range(q):
                    tmp = a[piv, cc]
                    a[piv, cc] = a[c, cc]
                    a[c, cc] = tmp
                tmp = b[piv]
                b[piv] = b[c]
                b[c] = tmp
            for r in range(c + 1, q):
                fac = a[r, c] / a[c, c]
                for cc in range(c, q):
                    a[r, cc] -= fac * a[c, cc]
                b[r] -= fac * b[c]
        for c in range(q - 1, -1, -1):
            acc = b[c]
            for r in range(c + 1, q):
                acc -= a[c, r] * x[r]
            x[c] = acc / a[c, c]
        return True

    @nb.njit(cache=True, error_model="numpy")
    def _upwind_hamiltonian(t, f, g, k, ulo, uhi, dlo, dhi, pbar, jump, w, u, a, b, x, ctrl, cave, free, comb):
        """max_u min_d sum_i v_i pbar_i + |v_i| jump_i over the candidate controls: the points of the
        control box where nu independent constraints u_j = lo_j / hi_j / v_i(u) = 0 hold (see
        hamiltonian.upwind_hamiltonian, the numpy reference)."""
        ndim = pbar.size
        nu = ulo.size
        nd = dlo.size
        nc = 0  # axes the control enters (the others' v_i does not depend on u)
        nk = 0  # of those, the ones whose v_i = 0 is tried: without a disturbance only the concave
        #          ones (p+_i < p-_i) can hold the maximum (see _upwind_hamiltonian2), with one all
        rest = 0.0
        for i in range(ndim):
            hit = False
            for j in range(nu):
                if g[i, j, t] != 0.0:
                    hit = True
            if hit:
                ctrl[nc] = i
                nc += 1
                if jump[i] < 0.0 or nd > 0:
                    cave[nk] = i
                    nk += 1
            elif nd == 0:
                rest += f[i, t] * pbar[i] + abs(f[i, t]) * jump[i]
        best = -np.inf
        for dv in range(1 << nd):
            for i in range(ndim):
                wi = f[i, t]
                for j in range(nd):
                    wi += k[i, j, t] * (dhi[j] if (dv >> j) & 1 else dlo[j])
                w[i] = wi
            for fm in range(1 << nu):  # bit j set: control j is solved for, else at a bound
                q = 0
                for j in range(nu):
                    if (fm >> j) & 1:
                        free[q] = j
                        q += 1
                if q > nk:
                    continue
                for bits in range(1 << (nu - q)):  # bound of each fixed control
                    c = 0
                    for j in range(nu):
                        if not (fm >> j) & 1:
                            u[j] = uhi[j] if (bits >> c) & 1 else ulo[j]
                            c += 1
                    if q == 0:
                        best = max(best, _upwind_value(t, f, g, k, u, dlo, dhi, pbar, jump, ctrl, nc, rest))
                        continue
                    for r in range(q):
                        comb[r] = r
                    while True:  # every q-subset of the concave controlled axes: v_i(u) = 0 there
                        for r in range(q):
                            i = cave[comb[r]]
                            rhs = -w[i]
                            for j in range(nu):
                                if not (fm >> j) & 1:
                                    rhs -= g[i, j, t] * u[j]
                            for cc in range(q):
                                a[r, cc] = g[i, free[cc], t]
                            b[r] = rhs
                        if _solve_small(a, b, q, x):
                            inside = True
                            for cc in range(q):
                                j = free[cc]
                                slack = _BOX_TOL * (uhi[j] - ulo[j])
                                if x[cc] < ulo[j] - slack or x[cc] > uhi[j] + slack:
                                    inside = False
                                u[j] = min(max(x[cc], ulo[j]), uhi[j])
                            if inside:
                                best = max(best, _upwind_value(t, f, g, k, u, dlo, dhi, pbar, jump, ctrl, nc,
                                                               rest))
                        r = q - 1
                        while r >= 0 and comb[r] == nk - q + r:
                            r -= 1
                        if r < 0:
                            break
                        comb[r] += 1
                        for rr in range(r + 1, q):
                            comb[rr] = comb[rr - 1] + 1
        return best

    @nb.njit(cache=True, inline="always", error_model="numpy")
    def _upwind_value2(cs, nc, rest, u0, u1):
        """sum over the controlled axes (rows of cs: f, g_0, g_1, p_bar, jump) of v p_bar + |v| jump."""
        tot = rest
        for c in range(nc):
            v = cs[0, c] + cs[1, c] * u0 + cs[2, c] * u1
            tot += v * cs[3, c] + abs(v) * cs[4, c]
        return tot

    @nb.njit(cache=True, inline="always", error_model="numpy")
    def _upwind_hamiltonian2(t, f, g, ulo, uhi, pbar, jump, cs):
        """_upwind_hamiltonian for one or two controls and no disturbance (the common case), the
        same maximum. Only the hyperplanes v_i = 0 of axes with p+_i < p-_i (where
        v_i p_bar_i + |v_i| jump_i is concave in v_i) can hold the maximum off the box's vertices
        (on the other axes that term is a max of two linear functions, so the maximum of the sum
        is at a vertex of the box cut by the concave axes' hyperplanes alone); only those are
        tried. One control is handled as two with the second fixed at 0. cs: (5, ndim) scratch."""
        ndim = pbar.size
        two = ulo.size == 2
        lo0 = ulo[0]
        hi0 = uhi[0]
        lo1 = ulo[1] if two else 0.0
        hi1 = uhi[1] if two else 0.0
        nc = 0
        rest = 0.0
        for i in range(ndim):
            a0 = g[i, 0, t]
            a1 = g[i, 1, t] if two else 0.0
            if a0 != 0.0 or a1 != 0.0:
                cs[0, nc] = f[i, t]
                cs[1, nc] = a0
                cs[2, nc] = a1
                cs[3, nc] = pbar[i]
                cs[4, nc] = jump[i]
                nc += 1
            else:
                rest += f[i, t] * pbar[i] + abs(f[i, t]) * jump[i]
        best = -np.inf
        nb1 = 2 if two else 1  # bounds of control 1 (one control: only the 0 it is fixed at)
        for b in range(2 * nb1):  # the box's vertices
            val = _upwind_value2(cs, nc, rest, lo0 if b & 1 == 0 else hi0, lo1 if b & 2 == 0 else hi1)
            if val > best:
                best = val
        s0 = _BOX_TOL * (hi0 - lo0)
        s1 = _BOX_TOL * (hi1 - lo1)
        for c in range(nc):
            if not cs[4, c] < 0.0:
                continue
            fc = cs[0, c]
            a0 = cs[1, c]
            a1 = cs[2, c]
            for b in range(nb1):  # v_c = 0 on an edge: control 0 solved for, control 1 at a bound
                if a0 == 0.0:
                    break
                u1 = lo1 if b == 0 else hi1
                x = (-fc - a1 * u1) / a0
                if x >= lo0 - s0 and x <= hi0 + s0:
                    val = _upwind_value2(cs, nc, rest, min(max(x, lo0), hi0), u1)
                    if val > best:
                        best = val
            for b in range(2):  # control 1 solved for, control 0 at a bound
                if a1 == 0.0:
                    break
                u0 = lo0 if b == 0 else hi0
                x = (-fc - a0 * u0) / a1
                if x >= lo1 - s1 and x <= hi1 + s1:
                    val = _upwind_value2(cs, nc, rest, u0, min(max(x, lo1), hi1))
                    if val > best:
                        best = val
            for c1 in range(c + 1, nc):  # two velocities zero: both controls solved for
                if not cs[4, c1] < 0.0:
                    continue
                b0 = cs[1, c1]
                b1 = cs[2, c1]
                scale = max(max(abs(a0), abs(a1)), max(abs(b0), abs(b1)))
                det = a0 * b1 - a1 * b0
                if not abs(det) > _PIVOT_TOL * scale * scale:
                    continue
                r0 = -fc
                r1 = -cs[0, c1]
                x0 = (r0 * b1 - a1 * r1) / det
                x1 = (a0 * r1 - b0 * r0) / det
                if x0 >= lo0 - s0 and x0 <= hi0 + s0 and x1 >= lo1 - s1 and x1 <= hi1 + s1:
                    val = _upwind_value2(cs, nc, rest, min(max(x0, lo0), hi0), min(max(x1, lo1), hi1))
                    if val > best:
                        best = val
        return best

    def _hamiltonian_py(values, cells, shape, strides, periodic, h, scheme, radius, boundary,
                        f, g, ulo, uhi, k, dlo, dhi, ham, rate, dissipation, dyn_index):
        """Fused: derivatives, numerical Hamiltonian (upwind, or H(x, p_bar) + local LF), CFL rate.
        The dynamics of ``cells[t]`` are column ``dyn_index[t]`` of f, g, k (per-cell arrays: t;
        a grid-wide table: the cell itself)."""
        ndim = shape.size
        nu = ulo.size
        nd = dlo.size
        m = cells.size
        for blk in nb.prange((m + _BLOCK - 1) // _BLOCK):
            s = np.empty(7)  # scratch per block, not per cell
            idx = np.empty(ndim, dtype=np.int64)
            pbar = np.empty(ndim)
            jump = np.empty(ndim)
            uw = np.empty(ndim)  # upwind scratch
            uu = np.empty(nu)
            ua = np.empty((nu, nu))
            ub = np.empty(nu)
            ux = np.empty(nu)
            uctrl = np.empty(ndim, dtype=np.int64)
            ucave = np.empty(ndim, dtype=np.int64)
            ucs = np.empty((5, ndim))
            ufree = np.empty(nu, dtype=np.int64)
            ucomb = np.empty(nu, dtype=np.int64)
            for t in range(blk * _BLOCK, min(m, (blk + 1) * _BLOCK)):
                c = cells[t]
                ti = dyn_index[t]
                _unravel(c, shape, idx)
                for d in range(ndim):
                    _gather_axis(values, c, idx[d], shape[d], strides[d], periodic[d], radius, boundary, s)
                    a, b = _stencil_derivatives(s, h[d], scheme, radius)
                    pbar[d] = 0.5 * (a + b)
                    jump[d] = 0.5 * (b - a)
                hv = 0.0
                rt = 0.0
                if dissipation == 0 and nd == 0 and (nu == 1 or nu == 2):
                    hv = _upwind_hamiltonian2(ti, f, g, ulo, uhi, pbar, jump, ucs)
                elif dissipation == 0:
                    hv = _upwind_hamiltonian(ti, f, g, k, ulo, uhi, dlo, dhi, pbar, jump, uw, uu, ua, ub, ux,
                                             uctrl, ucave, ufree, ucomb)
                else:
                    for d in range(ndim):
                        hv += pbar[d] * f[d, ti]
                    for j in range(nu):
                        bj = 0.0
                        for d in range(ndim):
                            bj += pbar[d] * g[d, j, ti]
                        hv += max(bj * ulo[j], bj * uhi[j])
                    for j in range(nd):
                        cj = 0.0
                        for d in range(ndim):
                            cj += pbar[d] * k[d, j, ti]
                        hv += min(cj * dlo[j], cj * dhi[j])
                for d in range(ndim):
                    centre = f[d, ti]
                    radius_ = 0.0
                    for j in range(nu):
                        centre += g[d, j, ti] * 0.5 * (ulo[j] + uhi[j])
                        radius_ += abs(g[d, j, ti]) * 0.5 * (uhi[j] - ulo[j])
                    for j in range(nd):
                        centre += k[d, j, ti] * 0.5 * (dlo[j] + dhi[j])
                        radius_ += abs(k[d, j, ti]) * 0.5 * (dhi[j] - dlo[j])
                    alpha = abs(centre) + radius_
                    if dissipation != 0:
                        hv += alpha * jump[d]
                    rt += alpha / h[d]
                ham[t] = hv
                rate[t] = rt

    @intrinsic
    def _fma(typingctx, a, b, c):
        """a * b + c rounded once (llvm.fma), whatever the fastmath flags of the caller, in float64 or (all
        three float32) in float32."""
        t = nb.types.float32 if a == b == c == nb.types.float32 else nb.types.float64
        sig = t(t, t, t)

        def codegen(context, builder, signature, args):
            return builder.fma(*args)
        return sig, codegen

    @nb.njit(cache=True, inline="always", error_model="numpy")
    def _larger(a, b):
        """a if a > b else b: one step of the regularisation's max, in the order the generic kernel takes."""
        return a if a > b else b

    def _weno5_pair_of(T, tiny: float, name: str):
        """:func:`_weno5_pair` in the float type ``T`` (numpy scalar type): every constant of type ``T``, the
        regularisation floor ``tiny`` (``1e-99`` in float64; in float32 ``1e-18``, whose square is still a
        normal number, so that flat data gives weights, not ``0 / 0``)."""
        c_e6, c_tiny, c_13_12 = T(1e-06), T(tiny), T(1.0833333333333333)
        c_m2, c_m4, c_3, c_q = T(-2.0), T(-4.0), T(3.0), T(0.25)
        c_11_6, c_m7_6, c_1_3 = T(1.8333333333333333), T(-1.1666666666666665), T(0.3333333333333333)
        c_5_6, c_m1_6 = T(0.8333333333333333), T(-0.16666666666666666)
        c_w1, c_w2, c_w3, c_one = T(0.1), T(0.6), T(0.3), T(1.0)

        def pair(v0, v1, v2, v3, v4, v5, v6, hd):
            """Left and right WENO5 derivatives from the 7-point stencil v0..v6, in a fixed order of operations.

            The formulas are :func:`_weno5_side` on the first differences ``q_i = (v_{i+1} - v_i) / hd``:
            the left side on ``q0..q4``, the right side on ``q5..q1``. The order and rounding of every
            operation are those that ``_stencil_derivatives`` (scheme 3) compiles to under ``fastmath``
            with this numba: ``x * (1 / hd)``, the terms the two sides share computed once, and fused
            multiply-adds (:func:`_fma`) where that build fuses. Compiled without ``fastmath``, the
            order stays as written, so the function vectorises across cells with the same bits in the
            serial and the threaded build; test/engine/test_llf_block_kernel.py checks the float64 one
            against the generic kernel bit for bit (the float32 one, ``_weno5_pair32``, has no generic
            twin; test/engine/test_float32_precision.py checks it to float32 rounding). Each side's candidates are named by the differences they use
            (``phi_012`` from ``q0, q1, q2``), with their smoothness ``s`` plus the regularisation ``eps``
            (``e_012``) and weight ``w``."""
            ih = c_one / hd
            q0 = (v1 - v0) * ih
            q1 = (v2 - v1) * ih
            q2 = (v3 - v2) * ih
            q3 = (v4 - v3) * ih
            q4 = (v5 - v4) * ih
            q5 = (v6 - v5) * ih
            sq0 = q0 * q0
            sq1 = q1 * q1
            sq2 = q2 * q2
            sq3 = q3 * q3
            sq4 = q4 * q4
            sq5 = q5 * q5
            # eps = 1e-6 max(q^2) + tiny over each side's five differences
            eps_l = _fma(c_e6, _larger(sq4, _larger(sq3, _larger(sq2, _larger(sq1, sq0)))), c_tiny)
            eps_r = _fma(c_e6, _larger(sq1, _larger(sq2, _larger(sq3, _larger(sq4, sq5)))), c_tiny)
            # 13/12 (second difference)^2 of the two candidates both sides use
            d_123 = q3 + _fma(q2, c_m2, q1)
            c_123 = (d_123 * d_123) * c_13_12
            d_234 = _fma(q3, c_m2, q2) + q4
            c_234 = (d_234 * d_234) * c_13_12
            # candidates (the one on q1, q2, q3 and the one on q2, q3, q4 serve both sides)
            phi_012 = _fma(q2, c_11_6, _fma(q1, c_m7_6, c_1_3 * q0))
            phi_123 = _fma(q3, c_1_3, _fma(q2, c_5_6, c_m1_6 * q1))
            phi_234 = _fma(q4, c_m1_6, _fma(q3, c_5_6, c_1_3 * q2))
            phi_543 = _fma(c_1_3, q5, _fma(q4, c_m7_6, c_11_6 * q3))
            # left side: smoothness + eps of the candidates on q0..q2, q1..q3, q2..q4, then the weights
            b_012 = _fma(q1, c_m4, q0) + c_3 * q2
            d_012 = (q0 - (q1 + q1)) + q2
            e_012 = _fma(c_q, b_012 * b_012, _fma(c_13_12, d_012 * d_012, eps_l))
            b_13 = q1 - q3
            e_123 = _fma(c_q, b_13 * b_13, eps_l + c_123)
            b_234 = _fma(q3, c_m4, c_3 * q2) + q4
            e_234 = _fma(c_q, b_234 * b_234, c_234 + eps_l)
            w_012 = c_w1 / (e_012 * e_012)
            w_123 = c_w2 / (e_123 * e_123)
            w_234 = c_w3 / (e_234 * e_234)
            left = _fma(w_234, phi_234, _fma(w_123, phi_123, w_012 * phi_012)) / ((w_123 + w_012) + w_234)
            # right side: the candidates on q5..q3, q4..q2, q3..q1
            b_543 = _fma(q4, c_m4, c_3 * q3) + q5
            d_543 = q5 + (q3 - (q4 + q4))
            e_543 = _fma(c_q, b_543 * b_543, _fma(c_13_12, d_543 * d_543, eps_r))
            b_42 = q4 - q2
            e_432 = _fma(c_q, b_42 * b_42, c_234 + eps_r)
            b_321 = c_3 * q3 + _fma(q2, c_m4, q1)
            e_321 = _fma(c_q, b_321 * b_321, eps_r + c_123)
            w_543 = c_w1 / (e_543 * e_543)
            w_432 = c_w2 / (e_432 * e_432)
            w_321 = c_w3 / (e_321 * e_321)
            right = _fma(w_321, phi_123, _fma(w_432, phi_234, phi_543 * w_543)) / ((w_432 + w_543) + w_321)
            return left, right

        return nb.njit(cache=True, inline="always", error_model="numpy")(_named_copy(pair, name))

    _weno5_pair = _weno5_pair_of(np.float64, 1e-99, "_weno5_pair")
    #: the same reconstruction in float32 (``solver.precision: float32``; 8 cells per AVX2 instruction)
    _weno5_pair32 = _weno5_pair_of(np.float32, 1e-18, "_weno5_pair32")

    _WB = 256  # cells per block of the LF block kernel
    #: the LF block kernel with the table's coefficients runs its Hamiltonian across the cells of a block
    #: (:func:`_llf_block_across`) on grids of at most this many axes, cell by cell (:func:`_llf_block`) on more
    LLF_ACROSS_MAX_DIM = 4

    def _gather_block_of(r: int, relative: bool = False):
        """The ``2 r + 1``-point stencils along axis d of cells[t0:t0 + nc] into rows ``0 .. 2 r`` of buf
        (an interior cell's values read directly, an edge cell's through :func:`_gather_axis`), built
        once per radius so that the loops' length is a compile-time constant (a run-time radius cost the
        block kernel its speed). ``relative``: each value minus the cell's own, computed in float64 and
        then stored in buf's type (the float32 kernel: its rounding error is then that of the
        differences, not of the values)."""
        w = 2 * r + 1

        def gather(values, cells, t0, nc, idx, d, n, st, periodic, boundary, buf, s):
            for j in range(nc):
                c = cells[t0 + j]
                i = idx[d, j]
                base = values[c] if relative else 0.0
                if i >= r and i < n - r:
                    for o in range(w):
                        buf[o, j] = values[c + (o - r) * st] - base
                else:
                    _gather_axis(values, c, i, n, st, periodic, r, boundary, s)
                    for o in range(w):
                        buf[o, j] = s[o] - base

        name = f"_gather_block_{w}" + ("_relative" if relative else "")
        return nb.njit(cache=True, fastmath=True, error_model="numpy")(_named_copy(gather, name))

    _gather_block = _gather_block_of(3)
    _gather_block3 = _gather_block_of(1)
    _gather_block_relative = _gather_block_of(3, True)
    _gather_block3_relative = _gather_block_of(1, True)

    def _first_pair_of(T, name: str):
        """:func:`_first_pair` in the float type ``T``."""
        c_one = T(1.0)

        def pair(v0, v1, v2, hd):
            """Left and right first-order derivatives from the 3-point stencil v0..v2: what
            ``_stencil_derivatives`` (scheme 0) compiles to under ``fastmath`` with this numba (the
            reciprocal of ``hd`` times the difference), written out so that it vectorises across cells
            with the same bits (test/engine/test_llf_block_kernel.py)."""
            ih = c_one / hd
            return (v1 - v0) * ih, (v2 - v1) * ih

        return nb.njit(cache=True, inline="always", error_model="numpy")(_named_copy(pair, name))

    _first_pair = _first_pair_of(np.float64, "_first_pair")
    _first_pair32 = _first_pair_of(np.float32, "_first_pair32")
    _HALF32 = np.float32(0.5)

    @nb.njit(cache=True, fastmath=True, error_model="numpy")
    def _llf_block(t0, nc, dyn_index, pbar, jump, f, g, ulo, uhi, k, dlo, dhi, h, ham, rate, alpha_t, rate_t,
                   stored):
        """H(x, p_bar) + local LF dissipation and the CFL rate of cells[t0:t0 + nc] from the columns
        of pbar, jump (ndim, _WB): the arithmetic of the ``dissipation != 0`` path of _hamiltonian_py.
        ``stored``: each cell's coefficients alpha and CFL rate are read from column ``dyn_index[t]`` of
        ``alpha_t (ndim, N)`` and ``rate_t (N)`` (:func:`_llf_rates`: the same arithmetic, the same bits)
        instead of computed from f, g, k."""
        ndim = h.size
        nu = ulo.size
        nd = dlo.size
        pb = np.empty(ndim)  # one cell's p_bar, contiguous like _hamiltonian_py's (same loop code, same rounding)
        for jc in range(nc):
            t = t0 + jc
            ti = dyn_index[t]
            for d in range(ndim):
                pb[d] = pbar[d, jc]
            hv = 0.0
            rt = 0.0
            for d in range(ndim):
                hv += pb[d] * f[d, ti]
            for j in range(nu):
                bj = 0.0
                for d in range(ndim):
                    bj += pb[d] * g[d, j, ti]
                hv += max(bj * ulo[j], bj * uhi[j])
            for j in range(nd):
                cj = 0.0
                for d in range(ndim):
                    cj += pb[d] * k[d, j, ti]
                hv += min(cj * dlo[j], cj * dhi[j])
            if stored:
                for d in range(ndim):
                    hv += alpha_t[d, ti] * jump[d, jc]
                rt = rate_t[ti]
            else:
                for d in range(ndim):
                    centre = f[d, ti]
                    radius_ = 0.0
                    for j in range(nu):
                        centre += g[d, j, ti] * 0.5 * (ulo[j] + uhi[j])
                        radius_ += abs(g[d, j, ti]) * 0.5 * (uhi[j] - ulo[j])
                    for j in range(nd):
                        centre += k[d, j, ti] * 0.5 * (dlo[j] + dhi[j])
                        radius_ += abs(k[d, j, ti]) * 0.5 * (dhi[j] - dlo[j])
                    alpha = abs(centre) + radius_
                    hv += alpha * jump[d, jc]
                    rt += alpha / h[d]
            ham[t] = hv
            rate[t] = rt

    @nb.njit(cache=True, inline="always", error_model="numpy")
    def _column_dots(t0, nc, dyn_index, pbar, a, j, out):
        """``out[jc] = p_bar . a[:, j]`` for the cells of the block, the fused multiply-adds in axis order
        (:func:`_llf_block_across`'s control and disturbance sums)."""
        ndim = pbar.shape[0]
        for jc in range(nc):
            ti = dyn_index[t0 + jc]
            x = pbar[0, jc] * a[0, j, ti]
            for d in range(1, ndim):
                x = _fma(pbar[d, jc], a[d, j, ti], x)
            out[jc] = x

    @nb.njit(cache=True, error_model="numpy")
    def _llf_block_across(t0, nc, dyn_index, pbar, jump, f, g, ulo, uhi, k, dlo, dhi, ham, rate, alpha_t, rate_t,
                          acc):
        """:func:`_llf_block` with the table's coefficients and rates (``stored``) for grids of at most
        ``LLF_ACROSS_MAX_DIM`` axes, each loop running across the cells of the block (so that it
        vectorises): every sum (``p_bar . f``, each ``p_bar . g_j`` and ``p_bar . k_j``, then the
        dissipation ``alpha_i jump_i`` added to the Hamiltonian) is a chain of fused multiply-adds in
        axis order, the control term ``max(b u_lo, b u_hi)`` and the disturbance term
        ``min(c d_lo, c d_hi)`` added in between, the order of :func:`_llf_block`. Compiled without
        ``fastmath``, so that order is the one computed, in either build. ``acc (2, _WB)``: scratch."""
        ndim = pbar.shape[0]
        nu = ulo.size
        nd = dlo.size
        hv = acc[0]
        bj = acc[1]
        for jc in range(nc):
            ti = dyn_index[t0 + jc]
            x = pbar[0, jc] * f[0, ti]
            for d in range(1, ndim):
                x = _fma(pbar[d, jc], f[d, ti], x)
            hv[jc] = x
        for j in range(nu):
            _column_dots(t0, nc, dyn_index, pbar, g, j, bj)
            lo_j = ulo[j]
            hi_j = uhi[j]
            for jc in range(nc):
                b = bj[jc]
                hv[jc] += max(b * lo_j, b * hi_j)
        for j in range(nd):
            _column_dots(t0, nc, dyn_index, pbar, k, j, bj)
            lo_j = dlo[j]
            hi_j = dhi[j]
            for jc in range(nc):
                c = bj[jc]
                hv[jc] += min(c * lo_j, c * hi_j)
        for jc in range(nc):
            ti = dyn_index[t0 + jc]
            x = hv[jc]
            for d in range(ndim):
                x = _fma(alpha_t[d, ti], jump[d, jc], x)
            ham[t0 + jc] = x
            rate[t0 + jc] = rate_t[ti]

    @nb.njit(cache=True, fastmath=True, error_model="numpy")
    def _llf_rates(cells, f, g, ulo, uhi, k, dlo, dhi, h, alpha_t, rate_t):
        """The local LF coefficients ``alpha_t[:, c]`` and CFL rates ``rate_t[c]`` of the table columns
        ``c`` in ``cells``: the arithmetic of :func:`_llf_block` in the same order (its ``stored``
        branch reads these, bit for bit what it would compute)."""
        ndim = h.size
        nu = ulo.size
        nd = dlo.size
        for t in range(cells.size):
            ti = cells[t]
            rt = 0.0
            for d in range(ndim):
                centre = f[d, ti]
                radius_ = 0.0
                for j in range(nu):
                    centre += g[d, j, ti] * 0.5 * (ulo[j] + uhi[j])
                    radius_ += abs(g[d, j, ti]) * 0.5 * (uhi[j] - ulo[j])
                for j in range(nd):
                    centre += k[d, j, ti] * 0.5 * (dlo[j] + dhi[j])
                    radius_ += abs(k[d, j, ti]) * 0.5 * (dhi[j] - dlo[j])
                alpha = abs(centre) + radius_
                alpha_t[d, ti] = alpha
                rt += alpha / h[d]
            rate_t[ti] = rt

    def _llf_blocks_py(values, cells, shape, strides, periodic, h, boundary, radius,
                       f, g, ulo, uhi, k, dlo, dhi, ham, rate, dyn_index, alpha_t, rate_t, stored, single):
        """:func:`_hamiltonian_py` for WENO5 (``radius`` 3) or the first-order scheme (``radius`` 1)
        with local LF (the same values bit for bit, but for :func:`_llf_block_across`, module
        docstring), by blocks of _WB cells: the multi-indices
        (:func:`_next_index`), then per axis the stencils (:func:`_gather_block`) and both one-sided
        derivatives in one loop over the block (:func:`_weno5_pair` or :func:`_first_pair`,
        vectorised), then the Hamiltonian (:func:`_llf_block`; ``stored``: with the table's
        coefficients and rates ``alpha_t``, ``rate_t``, and across the cells,
        :func:`_llf_block_across`, on at most ``LLF_ACROSS_MAX_DIM`` axes). ``single``: the stencils and
        both derivatives in float32 (:func:`_weno5_pair32`, :func:`_first_pair32`; ``p_bar`` and the jump
        computed in float32). The Hamiltonian runs in the float type of ``f`` (the other tables and the
        bounds of the same type; ``rate_t`` float64): float64, or float32 for ``single`` with the table's
        float32 copy (:meth:`~march_ros.dynamics_table.DynamicsTable.float32_arrays`); ``ham`` and ``rate``
        are float64."""
        ndim = shape.size
        m = cells.size
        for blk in nb.prange((m + _WB - 1) // _WB):
            s = np.empty(7)
            buf = np.empty((7, _WB))
            buf32 = np.empty((7, _WB if single else 0), dtype=np.float32)
            pj32 = np.empty((2, _WB if single else 0), dtype=np.float32)  # float32 p_bar, jump: 8 cells wide
            pbar = np.empty((ndim, _WB), dtype=f.dtype)  # the Hamiltonian's float type is the table's
            jump = np.empty((ndim, _WB), dtype=f.dtype)
            idx = np.empty((ndim, _WB), dtype=np.int64)
            cur = np.empty(ndim, dtype=np.int64)
            acc = np.empty((2, _WB), dtype=f.dtype)
            t0 = blk * _WB
            nc = min(m, t0 + _WB) - t0
            prev = -2
            for j in range(nc):
                c = cells[t0 + j]
                _next_index(c, prev, shape, cur)
                prev = c
                for d in range(ndim):
                    idx[d, j] = cur[d]
            for d in range(ndim):
                hd = h[d]
                if single:  # the stencil relative to the cell's value, in float64, then rounded to float32
                    hd32 = np.float32(hd)
                    if radius == 3:
                        _gather_block_relative(values, cells, t0, nc, idx, d, shape[d], strides[d], periodic[d],
                                               boundary, buf32, s)
                        for j in range(nc):
                            a, b = _weno5_pair32(buf32[0, j], buf32[1, j], buf32[2, j], buf32[3, j], buf32[4, j],
                                                 buf32[5, j], buf32[6, j], hd32)
                            pj32[0, j] = _HALF32 * (a + b)
                            pj32[1, j] = _HALF32 * (b - a)
                    else:
                        _gather_block3_relative(values, cells, t0, nc, idx, d, shape[d], strides[d], periodic[d],
                                                boundary, buf32, s)
                        for j in range(nc):
                            a, b = _first_pair32(buf32[0, j], buf32[1, j], buf32[2, j], hd32)
                            pj32[0, j] = _HALF32 * (a + b)
                            pj32[1, j] = _HALF32 * (b - a)
                    for j in range(nc):
                        pbar[d, j] = pj32[0, j]
                        jump[d, j] = pj32[1, j]
                elif radius == 3:
                    _gather_block(values, cells, t0, nc, idx, d, shape[d], strides[d], periodic[d], boundary, buf, s)
                    for j in range(nc):
                        a, b = _weno5_pair(buf[0, j], buf[1, j], buf[2, j], buf[3, j], buf[4, j], buf[5, j],
                                           buf[6, j], hd)
                        pbar[d, j] = 0.5 * (a + b)
                        jump[d, j] = 0.5 * (b - a)
                else:
                    _gather_block3(values, cells, t0, nc, idx, d, shape[d], strides[d], periodic[d], boundary, buf, s)
                    for j in range(nc):
                        a, b = _first_pair(buf[0, j], buf[1, j], buf[2, j], hd)
                        pbar[d, j] = 0.5 * (a + b)
                        jump[d, j] = 0.5 * (b - a)
            if stored and ndim <= LLF_ACROSS_MAX_DIM:
                _llf_block_across(t0, nc, dyn_index, pbar, jump, f, g, ulo, uhi, k, dlo, dhi, ham, rate, alpha_t,
                                  rate_t, acc)
            else:
                _llf_block(t0, nc, dyn_index, pbar, jump, f, g, ulo, uhi, k, dlo, dhi, h, ham, rate, alpha_t, rate_t,
                           stored)

    def _coordinates_py(cells, shape, strides, lo, h, x):
        """State coordinates of flat cells into x (ndim, M); serial only (cheaper than starting threads)."""
        idx = np.empty(shape.size, dtype=np.int64)
        for t in range(cells.size):
            _unravel(cells[t], shape, idx)
            for d in range(shape.size):
                x[d, t] = lo[d] + h[d] * idx[d]


if AVAILABLE:
    # one serial and one threaded build of the same loop: thread start-up costs
    # milliseconds per call, which small active sets cannot amortise
    _kernel_serial = nb.njit(cache=True, fastmath=True, error_model="numpy")(_kernel_py)
    _kernel_parallel = nb.njit(cache=True, parallel=True, fastmath=True, error_model="numpy")(_named_copy(_kernel_py, "_kernel_py_threaded"))
    _hamiltonian_serial = nb.njit(cache=True, fastmath=True, error_model="numpy")(_hamiltonian_py)
    _hamiltonian_parallel = nb.njit(cache=True, parallel=True, fastmath=True, error_model="numpy")(
        _named_copy(_hamiltonian_py, "_hamiltonian_py_threaded"))
    # without fastmath: the arithmetic of _weno5_pair and _first_pair is already the one to keep
    _llf_blocks_serial = nb.njit(cache=True, error_model="numpy")(_llf_blocks_py)
    _llf_blocks_parallel = nb.njit(cache=True, parallel=True, error_model="numpy")(
        _named_copy(_llf_blocks_py, "_llf_blocks_py_threaded"))
    _coordinates_serial = nb.njit(cache=True)(_coordinates_py)

#: below this many cells the serial build is used
PARALLEL_MIN_CELLS = 50_000
#: the same for the LF block kernel (WENO5 or first order, ``llf``) reading the table or per-call arrays: its two builds give the same bits, and
#: the threaded one was already 1.2x faster on 5,000 cells and 1.9x on 50,000 (neural quadcopter band)
LLF_BLOCKS_PARALLEL_MIN_CELLS = 4_096

#: the schemes the LF block kernel (``_llf_blocks_py``) runs with ``llf``, and their stencil radius
LLF_BLOCK_SCHEMES = {"weno5": 3, "first": 1}


def llf_block_kernel(scheme_name: str, dissipation: str) -> bool:
    """Whether the LF block kernel (the one with float32 builds and the table's LF rates) runs this scheme
    with this numerical Hamiltonian (``dissipation`` resolved: ``llf`` or ``upwind``, not ``auto``)."""
    return scheme_name in LLF_BLOCK_SCHEMES and dissipation == "llf"


def fused_derivatives(values, cells, grid, scheme_name: str, radius: int, boundary: str):
    """``(p_minus, p_plus)`` as ``(ndim, M)`` arrays, computed by the compiled kernel."""
    m = cells.size
    pm = np.empty((grid.ndim, m))
    pp = np.empty((grid.ndim, m))
    kernel = _kernel_parallel if m >= PARALLEL_MIN_CELLS else _kernel_serial
    kernel(values, cells, np.asarray(grid.shape, dtype=np.int64), grid.strides,
            np.asarray(grid.periodic, dtype=np.bool_), grid.spacing, SCHEME_IDS[scheme_name], radius,
            BOUNDARY_IDS[boundary], pm, pp)
    return pm, pp


def _grid_args(grid):
    return (np.asarray(grid.shape, dtype=np.int64), grid.strides, np.asarray(grid.periodic, dtype=np.bool_),
            grid.spacing)


def grid_arrays(grid) -> tuple:
    """``(shape, strides, periodic, spacing, lo)`` of ``grid`` as the kernels take them (a caller that
    evaluates many times on one grid keeps them: :class:`~march_ros.grid.Grid` recomputes its
    ``spacing`` and ``strides`` at every access)."""
    return _grid_args(grid) + (np.asarray(grid.lo, dtype=np.float64),)


def fused_coordinates(cells, grid) -> np.ndarray:
    """State coordinates ``(ndim, M)`` of flat cells."""
    x = np.empty((grid.ndim, cells.size))
    _coordinates_serial(cells, np.asarray(grid.shape, dtype=np.int64), grid.strides, np.asarray(grid.lo), grid.spacing, x)
    return x


def threaded_build(m: int, llf_blocks_arrays: bool = False) -> bool:
    """Whether a call on ``m`` cells runs the threaded build (else the serial one): from
    ``PARALLEL_MIN_CELLS``, or from ``LLF_BLOCKS_PARALLEL_MIN_CELLS`` for the LF block kernel reading
    the table or per-call arrays (``llf_blocks_arrays``; with the compiled cell function,
    :meth:`~march_ros.hamiltonian.HamiltonianEvaluator.evaluate` picks the build, and its chunk size, by
    ``PARALLEL_MIN_CELLS``). The generic kernel's two builds agree to a few ulps, not bitwise
    (``fastmath``); the LF block kernel's agree bitwise. Each computes a cell's values from its
    stencil and dynamics alone, whatever the other cells of the call
    (``test/engine/test_incremental_certificate.py``)."""
    return m >= (LLF_BLOCKS_PARALLEL_MIN_CELLS if llf_blocks_arrays else PARALLEL_MIN_CELLS)


def fill_llf_rates(cells, f, g, k, ulo, uhi, dlo, dhi, h, alpha_t, rate_t) -> None:
    """Write the local LF coefficients ``alpha_t[:, c]`` (``(n, N)``) and CFL rates ``rate_t[c]`` of
    the dynamics table columns ``c`` in ``cells`` (table ``f``, ``g``, ``k``; control and disturbance
    bounds; grid spacing ``h``): what the LF block kernel would compute at those cells, to the bit."""
    _llf_rates(np.ascontiguousarray(cells, dtype=np.int64), f, g, ulo, uhi, k, dlo, dhi, h, alpha_t, rate_t)


def fused_hamiltonian(values, cells, grid, scheme_name, radius, boundary, f, g, ulo, uhi, k, dlo, dhi,
                      dissipation="upwind", table: bool = False, threaded: bool | None = None, cell=None,
                      arrays: tuple | None = None, llf_rates: tuple | None = None, single: bool = False,
                      float32_table: tuple | None = None):
    """Numerical Hamiltonian and CFL rate at cells, from per-cell ``f (n,M)``, ``g (n,m,M)``, ``k (n,d,M)``
    or, with ``table``, from grid-wide ``f (n,N)``, ``g (n,m,N)``, ``k (n,d,N)`` read at the cells, or,
    with ``cell = (number, parameters)`` (:func:`march_ros.cell_dynamics.compiled_dynamics`), from the
    system's compiled cell function at the cells (per-cell arrays made here; ``f``, ``g``, ``k`` are not
    read, None is fine). ``threaded``: which build runs (None: :func:`threaded_build` of the number of cells).
    ``arrays``: :func:`grid_arrays` of ``grid`` (None: made here). ``llf_rates``: with ``table``, the
    table's local LF coefficients ``(n, N)`` and CFL rates ``(N,)`` for these bounds
    (:meth:`~march_ros.dynamics_table.DynamicsTable.llf_rates`), read by the LF block kernel
    instead of computed (the same bits). ``single``: the derivatives in float32 (the LF block kernel only,
    :data:`LLF_BLOCK_SCHEMES` with ``llf``; ValueError otherwise), and with ``table`` and ``llf_rates``
    the Hamiltonian too when ``float32_table`` is given: ``(f, g, k, alpha, ulo, uhi, dlo, dhi)`` in float32
    (:meth:`~march_ros.dynamics_table.DynamicsTable.float32_arrays`), on at most ``LLF_ACROSS_MAX_DIM`` axes
    (the CFL rates are the table's float64 ones)."""
    m = cells.size
    if threaded is None:
        use_threads = threaded_build(m, llf_block_kernel(scheme_name, dissipation) and cell is None)
    else:
        use_threads = bool(threaded)
    shape, strides, periodic, h, lo = grid_arrays(grid) if arrays is None else arrays
    if cell is not None:
        from .cell_dynamics import cell_arrays

        f, g, k = cell_arrays(cell[0], cell[1], cells, grid, ulo.size, dlo.size, threaded=use_threads,
                              arrays=(shape, lo, h))
        table = False
    dyn_index = cells if table else np.arange(m, dtype=np.int64)
    ham = np.empty(m)
    rate = np.empty(m)
    if llf_block_kernel(scheme_name, dissipation):
        kernel = _llf_blocks_parallel if use_threads else _llf_blocks_serial
        stored = table and llf_rates is not None
        alpha_t, rate_t = llf_rates if stored else (np.empty((h.size, 0)), np.empty(0))
        if f.dtype != np.float64:  # the kernel's Hamiltonian takes the float type of f: float32 only as below
            raise TypeError(f"fused_hamiltonian: f, g, k must be float64 (got {f.dtype}); the float32 Hamiltonian "
                            "reads float32_table")
        if single and stored and float32_table is not None and h.size <= LLF_ACROSS_MAX_DIM:
            f, g, k, alpha_t, ulo, uhi, dlo, dhi = float32_table
        kernel(values, cells, shape, strides, periodic, h, BOUNDARY_IDS[boundary], LLF_BLOCK_SCHEMES[scheme_name],
               f, g, ulo, uhi, k, dlo, dhi, ham, rate, dyn_index, alpha_t, rate_t, stored, bool(single))
        return ham, rate
    if single:
        raise ValueError(f"precision: float32 derivatives need the scheme weno5 or first with dissipation llf, "
                         f"not {scheme_name} with {dissipation}")
    kernel = _hamiltonian_parallel if use_threads else _hamiltonian_serial
    kernel(values, cells, shape, strides, periodic, h, SCHEME_IDS[scheme_name], radius, BOUNDARY_IDS[boundary],
           f, g, ulo, uhi, k, dlo, dhi, ham, rate, DISSIPATION_IDS[dissipation], dyn_index)
    return ham, rate
