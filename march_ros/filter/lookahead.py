"""Finite-horizon fallback control from the value grid (no ROS).

When the one-step CBF-QP has no feasible control, the simplest fallback is the
one-step HJ optimal control ``argmax_u gradV(x) . g(x) u`` (bang-bang). That
control is only as good as the *gradient* of the grid at the current cell. On
a coarse grid it can be wrong where V is under-resolved (measured on the
quadcopter, docs/benchmarks.md "Quadcopter safety"): inverted at 4-7 m/s
climb, the gradient says "no thrust" (thrust points down) instead of "flip",
and a viable state is lost within ~0.3 s.

:class:`LookaheadPlanner` replaces the infinitesimal step by a finite one. The
viability value function satisfies the dynamic programming principle

    V(x) = max_{u(.)} min( min_{0<=s<=T} l(x(s)), V(x(T)) ),

(``l`` = the system's ``failure_margin``; the one-step bang-bang control is
its ``T -> 0`` limit). The planner evaluates the right-hand side over a small
finite set of control signals, bang-bang sequences: ``segments`` pieces of
``T / segments`` seconds, each piece one of the corners of the control box or
its centre (``(2^m + 1)^segments`` sequences; for the quadcopter 5^3 = 125),
plus the one-step control as an extra first piece. Each is predicted with the
grid's own model (explicit midpoint rule, step <= ``dt``), scored by
``min(min_s l(x(s)), V(x(T)))`` (``V`` at every step when the system has no
``failure_margin``), and the first piece of the best sequence is applied;
the next call plans again (receding horizon). Ties keep the one-step control.
The planner uses only values of V at predicted states (never its gradient),
so a gradient that is wrong at the one-cell scale does not decide the
fallback; it cannot choose a first control whose predicted score is worse
than the one-step control's best continuation in the set.

It is a fallback, not a proof: the prediction uses the model without
disturbance, and the finite set may miss the best maneuver.
"""
from __future__ import annotations

import itertools
import math

import numpy as np

__all__ = ["LookaheadPlanner"]


class LookaheadPlanner:
    """Best first control of a bang-bang sequence over ``horizon`` seconds (see module docstring).

    Args:
        dyn: the grid's :class:`~march_ros.dynamics.ControlAffineDynamics`.
        vf: the grid's :class:`~march_ros.filter.value_function.ValueFunction`.
        lo, hi: control box (m,).
        horizon: prediction horizon (s), > 0.
        segments: number of constant pieces (>= 1).
        dt: largest integration step of the prediction (s), > 0.
    """

    def __init__(self, dyn, vf, lo, hi, horizon: float, segments: int, dt: float):
        self.dyn, self.vf = dyn, vf
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        corners = np.array(list(itertools.product(*zip(lo, hi))), dtype=float).reshape(-1, lo.size)
        self.pieces = np.unique(np.vstack([corners, 0.5 * (lo + hi)]), axis=0)
        self.segments = int(segments)
        seg_t = float(horizon) / self.segments
        self.substeps = max(1, int(math.ceil(seg_t / float(dt) - 1e-9)))
        self.h = seg_t / self.substeps
        self.horizon = float(horizon)
        np_ = len(self.pieces)
        # sequences: first piece index 0..np_ (np_ = the caller's one-step control), rest 0..np_-1
        rest = np.array(list(itertools.product(range(np_), repeat=self.segments - 1)), dtype=np.int64)
        rest = rest.reshape(-1, self.segments - 1)
        first = np.repeat(np.r_[np_, np.arange(np_)], len(rest))
        self._first = first
        self._rest = np.tile(rest, (np_ + 1, 1))
        self.sequences = len(first)
        fm = getattr(dyn, "failure_margin", None)
        self._fm = fm if callable(fm) else None

    def plan(self, x: np.ndarray, u_first: np.ndarray) -> tuple[np.ndarray, float, float]:
        """``(u, best score, score of the best sequence starting with u_first)`` at state ``x``."""
        pieces = np.vstack([self.pieces, np.asarray(u_first, float).reshape(1, -1)])
        # piece index np_ (the last row) is u_first
        S = self.sequences
        X = np.repeat(np.asarray(x, float).reshape(1, -1), S, axis=0)
        score = np.full(S, np.inf)
        dyn, h = self.dyn, self.h
        for seg in range(self.segments):
            idx = self._first if seg == 0 else self._rest[:, seg - 1]
            u = pieces[idx]
            for _ in range(self.substeps):
                f, g = dyn.drift_and_input_batch(X)
                k1 = f + np.matmul(g, u[:, :, None])[:, :, 0]
                f, g = dyn.drift_and_input_batch(X + 0.5 * h * k1)
                X = X + h * (f + np.matmul(g, u[:, :, None])[:, :, 0])
                run = (np.asarray(self._fm([X[:, i] for i in range(X.shape[1])]), float)
                       if self._fm is not None else self.vf.value(X))
                np.minimum(score, run, out=score)
        np.minimum(score, self.vf.value(X), out=score)
        score = np.where(np.isfinite(score), score, -np.inf)
        best = int(np.argmax(score))  # the u_first sequences come first: ties keep u_first
        mine = self._first == len(self.pieces)
        return pieces[self._first[best]].copy(), float(score[best]), float(score[mine].max())
