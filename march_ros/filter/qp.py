"""The CBF-QP of one state and its two OSQP paths (no ROS).

The QP (one state, control dimension m)::

    min_u  (u - u_nom)^T R (u - u_nom)
    s.t.   gradV(x) . (f(x) + g(x) u) >= -gamma * (V(x) - margin)
           u_lo <= u <= u_hi

is written as ``a . u + b >= 0`` with ``a = g^T gradV`` and
``b = gradV . f + gamma (V - margin)``; ``a . u + b`` at the returned control is
the *constraint slack*. Before solving, the control is rescaled to
``w = (u - c) / s`` (``c`` the box centre, ``s`` the half-width) and the
constraint row normalised, so the solver sees O(1) numbers whatever the units
(cruise forces are ~5e3 N). Feasibility is decided exactly beforehand: the
largest slack over the box is ``a . c + sum |a_j s_j| + b``; if that is below
``-tol`` the QP is infeasible and the maximiser (bang-bang) is returned.

If ``u_nom`` is inside the box and already satisfies the constraint it *is*
the QP optimum and is returned unchanged (``status="inactive"``, no solver
call). Every solver answer is verified: inside the bounds (after clipping
round-off of at most 1e-9 of the half-width) and slack >= -1e-6. An answer that
fails (OSQP at its iteration limit, an inaccurate or out-of-bounds answer) is
replaced, for a diagonal R, by the exact minimiser of :func:`exact_diagonal_qp`
(``solver_status`` ``"exact (OSQP: ...)"``); only otherwise is the solution
reported as failed.

Two solver paths, same maths: :func:`cbf_qp_filter` calls
``qpsolvers.solve_problem(..., solver="osqp")`` (a fresh OSQP setup per call,
warm-started through ``initvals``); :class:`CachedOsqpQp` keeps one
``osqp.OSQP`` object per grid and only updates ``q``, ``A``'s data and the
bounds each call (warm-started with the previous solution). bench/filter_compute.py
measures both; :class:`~march_ros.filter.safety_filter.SafetyFilter` uses the cached one by
default.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

__all__ = ["FilterSolution", "cbf_qp_filter", "CachedOsqpQp", "exact_diagonal_qp", "SLACK_TOL"]

#: A solution must satisfy the CBF constraint with slack >= -SLACK_TOL.
SLACK_TOL = 1e-6
_OSQP_SETTINGS = dict(eps_abs=1e-9, eps_rel=1e-9, polishing=True, max_iter=4000, verbose=False)


@dataclass
class FilterSolution:
    """Result of one CBF-QP.

    Attributes:
        u: the control (the QP solution; for ``infeasible`` the box maximiser of
            the constraint, the best one can do; for ``failed`` the raw solver
            output or None).
        status: ``"inactive"`` (u_nom was feasible), ``"solved"``, ``"infeasible"``, ``"failed"``.
        success: True for inactive / solved (u satisfies bounds and constraint).
        slack: ``a . u + b`` at ``u`` (``nan`` if no u).
        solver_status: the solver's own status text ("" when no solver ran).
        detail: why it failed ("" on success).
    """

    u: np.ndarray | None
    status: str
    success: bool
    slack: float
    solver_status: str = ""
    detail: str = ""


def _as_vec(value, name: str, m: int | None = None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a list of numbers, got {value!r}") from None
    if m is not None and arr.size != m:
        raise ValueError(f"{name}: expected {m} entries, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN/Inf")
    return arr


class _Box:
    """Control box with its centre ``c``, half-width ``s`` and normalised bounds (fixed per grid)."""

    __slots__ = ("lo", "hi", "c", "s", "wlo", "whi")

    def __init__(self, lo, hi):
        self.lo, self.hi = lo, hi
        self.c = 0.5 * (lo + hi)
        half = 0.5 * (hi - lo)
        self.s = np.where(half > 0, half, 1.0)
        self.wlo = (lo - self.c) / self.s
        self.whi = (hi - self.c) / self.s


class _Prepared:
    """The constraint ``a.u + b >= 0`` and the box, with the normalisation of the QP."""

    __slots__ = ("a", "b", "lo", "hi", "c", "s", "wlo", "whi", "row", "rhs", "degenerate")

    def __init__(self, a, b, box: _Box):
        self.a, self.b = a, b
        self.lo, self.hi, self.c, self.s, self.wlo, self.whi = box.lo, box.hi, box.c, box.s, box.wlo, box.whi
        row = a * self.s
        nrm = math.sqrt(float(row @ row))
        self.degenerate = not nrm > 1e-14 * max(1.0, abs(b))
        if self.degenerate:
            self.row = np.zeros_like(row)
            self.rhs = -np.inf
        else:
            self.row = row / nrm
            self.rhs = (-b - float(a @ self.c)) / nrm

    def best(self, tie: np.ndarray | None = None) -> np.ndarray:
        """argmax over the box of ``a . u`` (bang-bang); zero coefficients take ``tie`` (default centre)."""
        u = np.where(self.a > 0, self.hi, self.lo)
        zero = np.abs(self.a * self.s) <= 1e-12
        if zero.any():
            u = np.where(zero, self.c if tie is None else tie, u)
        return u

    def slack(self, u) -> float:
        return float(self.a @ u + self.b)

    def finish(self, w, solver_status: str) -> FilterSolution:
        """Map a normalised solver answer back and verify it."""
        if w is None or not np.isfinite(w).all():
            return FilterSolution(None, "failed", False, math.nan, solver_status,
                                  f"solver returned no solution ({solver_status})")
        u = self.c + self.s * np.asarray(w, dtype=np.float64).reshape(-1)
        tol = 1e-9 * self.s
        if (u < self.lo - tol).any() or (u > self.hi + tol).any():
            return FilterSolution(u, "failed", False, self.slack(u), solver_status,
                                  f"solution {u.tolist()} violates the control bounds")
        u = np.clip(u, self.lo, self.hi)
        sl = self.slack(u)
        if not sl >= -SLACK_TOL:
            return FilterSolution(u, "failed", False, sl, solver_status,
                                  f"solution violates the CBF constraint (slack {sl:.3g} < -{SLACK_TOL:g})")
        return FilterSolution(u, "solved", True, sl, solver_status)


def _prepare(u_nom, V, gradV, f, g, u_lo, u_hi, gamma, R):
    gradV = _as_vec(gradV, "gradV")
    n = gradV.size
    f = _as_vec(f, "f", n)
    try:
        g = np.asarray(g, dtype=np.float64).reshape(n, -1)
    except (TypeError, ValueError):
        raise ValueError(f"g: must be an array of shape ({n}, m)") from None
    if not np.all(np.isfinite(g)):
        raise ValueError("g: contains NaN/Inf")
    m = g.shape[1]
    u_nom = _as_vec(u_nom, "u_nom", m)
    lo = _as_vec(u_lo, "u_lo", m)
    hi = _as_vec(u_hi, "u_hi", m)
    if np.any(lo > hi):
        raise ValueError(f"u_lo/u_hi: need u_lo <= u_hi, got {lo.tolist()} / {hi.tolist()}")
    V = float(V)
    gamma = float(gamma)
    if not (math.isfinite(V) and math.isfinite(gamma)):
        raise ValueError("V/gamma: must be finite numbers")
    if gamma < 0:
        raise ValueError(f"gamma: must be >= 0, got {gamma}")
    if R is None:
        R = np.eye(m)
    else:
        R = np.asarray(R, dtype=np.float64)
        if R.ndim == 1:
            R = np.diag(R)
        if R.shape != (m, m) or not np.all(np.isfinite(R)):
            raise ValueError(f"R: must be a finite ({m}, {m}) matrix or {m} diagonal entries")
        R = 0.5 * (R + R.T)
        if np.linalg.eigvalsh(R).min() <= 0:
            raise ValueError("R: must be positive definite (all diagonal entries > 0)")
    a = g.T @ gradV
    b = float(gradV @ f) + gamma * V
    return u_nom, _Prepared(a, b, _Box(lo, hi)), R


def exact_diagonal_qp(u_nom: np.ndarray, prep: _Prepared, r: np.ndarray) -> np.ndarray | None:
    """The CBF-QP's exact minimiser for a diagonal weight ``r`` (m,), or None if no control in the box
    reaches slack >= -SLACK_TOL.

    KKT: ``u(lam) = clip(u_nom + lam a / (2 r), lo, hi)`` with ``lam >= 0``; the slack
    ``phi(lam) = a . u(lam) + b`` is continuous, piecewise linear and nondecreasing, with at most two
    breakpoints per control. The smallest ``lam`` with ``phi(lam) >= 0`` is found on the sorted
    breakpoints and interpolated on its linear piece; if rounding leaves the interpolated point a hair
    short of ``phi >= 0``, it steps toward the feasible end of that piece. Past the last breakpoint every
    control with ``a_j != 0`` sits on the bound that maximises the slack.
    """
    d = prep.a / (2.0 * r)
    moving = d != 0.0
    lam = [0.0]
    with np.errstate(divide="ignore", invalid="ignore"):
        for bound in (prep.lo, prep.hi):
            t = (bound - u_nom) / d
            lam.extend(float(v) for v in t[moving & (t > 0.0) & np.isfinite(t)])
    lam = np.unique(lam)

    def phi(x: float) -> float:
        return prep.slack(np.clip(u_nom + x * d, prep.lo, prep.hi))

    values = [phi(x) for x in lam]
    if values[0] >= 0.0:
        return np.clip(u_nom, prep.lo, prep.hi)
    k = next((i for i, v in enumerate(values) if v >= 0.0), None)
    if k is None:  # past the last breakpoint: the box maximiser (zero coefficients keep clip(u_nom))
        u = np.where(d > 0, prep.hi, np.where(d < 0, prep.lo, np.clip(u_nom, prep.lo, prep.hi)))
        return u if prep.slack(u) >= -SLACK_TOL else None
    x = lam[k - 1] + (lam[k] - lam[k - 1]) * (-values[k - 1]) / (values[k] - values[k - 1])
    right = lam[k]
    step = max(float(np.spacing(x)), 1e-15 * (right - lam[k - 1]))
    while phi(x) < 0.0 and x < right:  # rounding left the root a hair short: step toward the feasible end
        x = min(x + step, right)
        step *= 2.0
    return np.clip(u_nom + x * d, prep.lo, prep.hi)


def _not_solved(status: str) -> FilterSolution:
    """OSQP gave no solution (``status`` says why)."""
    kind = "infeasible" if "infeasible" in status else "failed"
    return FilterSolution(None, kind, False, math.nan, status, f"OSQP: {status}")


def _verified_or_exact(out: FilterSolution, u_nom, prep: _Prepared, R: np.ndarray) -> FilterSolution:
    """A solver path's answer ``out`` if it verified, else the exact minimiser (diagonal R), else ``out``: the
    one place both QP paths hand a failed OSQP answer to :func:`exact_diagonal_qp`."""
    return out if out.success else _exact_fallback(u_nom, prep, R, out)


def _exact_fallback(u_nom, prep: _Prepared, R: np.ndarray, failed: FilterSolution) -> FilterSolution:
    """``failed`` (an OSQP answer that did not verify) replaced by the exact minimiser when R is diagonal."""
    if np.count_nonzero(R - np.diag(np.diag(R))) or prep.degenerate:
        return failed
    u = exact_diagonal_qp(u_nom, prep, np.diag(R).astype(np.float64))
    if u is None:
        return failed
    sl = prep.slack(u)
    if not sl >= -SLACK_TOL:
        return failed
    return FilterSolution(u, "solved", True, sl, f"exact (OSQP: {failed.solver_status or failed.detail})")


def _precheck(u_nom, prep: _Prepared) -> FilterSolution | None:
    """Exact shortcut answers: nominal feasible, or QP infeasible. None = solve."""
    if (u_nom >= prep.lo).all() and (u_nom <= prep.hi).all():
        sl = prep.slack(u_nom)
        if sl >= 0.0:
            return FilterSolution(u_nom.copy(), "inactive", True, sl)
    best = prep.best()
    sl_best = prep.slack(best)
    if sl_best < -SLACK_TOL:
        return FilterSolution(best, "infeasible", False, sl_best, "",
                              f"no control in the bounds satisfies the CBF constraint "
                              f"(best slack {sl_best:.3g})")
    return None


def _qp_matrices(R, prep: _Prepared):
    """Normalised cost P (dense), scale; q is built per call by ``_q``."""
    SRS = prep.s[:, None] * R * prep.s[None, :]
    scale = float(np.max(np.abs(np.diag(SRS))))
    return 2.0 * SRS / scale, scale


def cbf_qp_filter(u_nom, V, gradV, f, g, u_lo, u_hi, gamma, R=None, warm_start=None,
                  margin: float = 0.0) -> FilterSolution:
    """Solve the CBF-QP of the module docstring with ``qpsolvers`` (solver="osqp").

    Args:
        u_nom: nominal control (m,).
        V: value (CBF) at the state; gradV: its gradient (n,).
        f, g: drift (n,) and input matrix (n, m) at the state.
        u_lo, u_hi: control box (m,).
        gamma: linear class-K gain (>= 0) of ``-gamma (V - margin)``.
        R: cost weight, (m, m) positive definite or (m,) diagonal; default identity.
        warm_start: previous solution (m,) passed to OSQP as initial values.
        margin: CBF offset, the constraint keeps ``V - margin`` nonnegative.

    Returns:
        FilterSolution (see there); never raises for numerical trouble.

    Raises:
        ValueError: for malformed inputs (names the argument).
    """
    import qpsolvers

    u_nom, prep, R = _prepare(u_nom, float(V) - float(margin), gradV, f, g, u_lo, u_hi, gamma, R)
    early = _precheck(u_nom, prep)
    if early is not None:
        return early
    P, scale = _qp_matrices(R, prep)
    q = 2.0 * prep.s * (R @ (prep.c - u_nom)) / scale
    G = -prep.row[None, :] if not prep.degenerate else None
    h = np.array([-prep.rhs]) if not prep.degenerate else None
    init = None
    if warm_start is not None:
        try:
            ws = np.asarray(warm_start, dtype=np.float64).reshape(-1)
            if ws.size == u_nom.size and np.all(np.isfinite(ws)):
                init = np.clip((ws - prep.c) / prep.s, prep.wlo, prep.whi)
        except (TypeError, ValueError):
            init = None
    problem = qpsolvers.Problem(sp.csc_matrix(P), q, sp.csc_matrix(G) if G is not None else None, h,
                                lb=prep.wlo, ub=prep.whi)
    try:
        sol = qpsolvers.solve_problem(problem, solver="osqp", initvals=init, **_OSQP_SETTINGS)
    except Exception as exc:  # solver crash -> the exact path, else failed; never propagate
        out = FilterSolution(None, "failed", False, math.nan, "exception", f"qpsolvers: {exc}")
    else:
        info = sol.extras.get("info") if isinstance(sol.extras, dict) else None
        status = str(getattr(info, "status", "found" if sol.found else "not found"))
        out = prep.finish(sol.x, status) if sol.found else _not_solved(status)
    return _verified_or_exact(out, u_nom, prep, R)


class CachedOsqpQp:
    """One ``osqp.OSQP`` problem reused for every state of a grid (same m, R, bounds).

    Variables are the normalised controls ``w`` (see module docstring);
    constraints ``A = [row; I]`` with a fixed sparsity pattern, so each call is
    ``update(q, l, u, Ax)`` + ``warm_start`` + ``solve``.
    """

    def __init__(self, u_lo, u_hi, R=None):
        import osqp

        lo = _as_vec(u_lo, "u_lo")
        hi = _as_vec(u_hi, "u_hi", lo.size)
        m = lo.size
        self.m = m
        self.R = np.eye(m) if R is None else (np.diag(R) if np.ndim(R) == 1 else np.asarray(R, float))
        dummy = _Prepared(np.ones(m), 0.0, _Box(lo, hi))
        self.lo, self.hi = lo, hi
        P, self.scale = _qp_matrices(self.R, dummy)
        self._P = sp.triu(sp.csc_matrix(P), format="csc")
        # A: column j holds row 0 (CBF row) and row j+1 (identity), explicit entries kept
        indptr = np.arange(0, 2 * m + 1, 2)
        indices = np.ravel(np.column_stack([np.zeros(m, dtype=np.int64), np.arange(1, m + 1)]))
        data = np.ravel(np.column_stack([np.ones(m), np.ones(m)]))
        self._A = sp.csc_matrix((data, indices, indptr), shape=(m + 1, m))
        self._Ax = data.copy()
        self._l = np.concatenate([[-np.inf], dummy.wlo])
        self._u = np.concatenate([[np.inf], dummy.whi])
        self._prob = osqp.OSQP()
        self._prob.setup(self._P, np.zeros(m), self._A, self._l, self._u, **_OSQP_SETTINGS)
        self._last_w = None

    def filter(self, u_nom, V, gradV, f, g, gamma, margin: float = 0.0, warm_start=None) -> FilterSolution:
        """Same contract as :func:`cbf_qp_filter` (bounds and R fixed at construction)."""
        u_nom, prep, _ = _prepare(u_nom, float(V) - float(margin), gradV, f, g, self.lo, self.hi, gamma, None)
        early = _precheck(u_nom, prep)
        if early is not None:
            return early
        return self.solve(u_nom, prep, warm_start)

    def solve(self, u_nom: np.ndarray, prep: _Prepared, warm_start=None) -> FilterSolution:
        q = 2.0 * prep.s * (self.R @ (prep.c - u_nom)) / self.scale
        self._Ax[0::2] = prep.row
        self._l[0] = prep.rhs
        try:
            self._prob.update(q=q, l=self._l, Ax=self._Ax)  # u (upper bounds) never changes
            w0 = None
            if warm_start is not None:
                w0 = np.clip((np.asarray(warm_start, float) - prep.c) / prep.s, prep.wlo, prep.whi)
            elif self._last_w is not None:
                w0 = self._last_w
            if w0 is not None:
                self._prob.warm_start(x=w0)
            res = self._prob.solve(raise_error=False)
        except Exception as exc:
            out = FilterSolution(None, "failed", False, math.nan, "exception", f"osqp: {exc}")
        else:
            status = str(res.info.status)
            if status in ("solved", "solved inaccurate"):
                self._last_w = np.array(res.x, dtype=np.float64)
                out = prep.finish(res.x, status)
            else:
                out = _not_solved(status)
        return _verified_or_exact(out, u_nom, prep, self.R)
