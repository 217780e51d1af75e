"""Leakiness of a candidate barrier: where its zero level set violates the CBF condition.

A point ``x`` on (near) ``{h = 0}`` is *leaky* when

    max_u  grad h(x) . (f(x) + g(x) u)  <  -gamma h(x),

the max over the control box (control-affine, so it is bang-bang per control
component: ``ControlAffineDynamics.hamiltonian``). The report is the fraction
of sampled near-boundary points that are leaky.

Sampling (``method``):
  ``band``    -- uniform samples of the domain box, kept when ``|h| < delta``
                 (density on the level set ~ 1 / |grad h|);
  ``project`` -- uniform samples moved onto ``h = 0`` by Newton steps
                 ``x <- x - h grad h / |grad h|^2`` (phi wrapped), kept when they
                 converge to ``|h| < 1e-6`` inside the domain.
"""
from __future__ import annotations

import numpy as np

from .mlp import MLP

__all__ = ["QUADCOPTER_DOMAIN", "barrier_condition", "leakiness"]

#: (lo, hi) of the quadcopter state domain (z, v_z, phi, omega); phi periodic
QUADCOPTER_DOMAIN = (np.array([0.0, -8.0, -np.pi, -10.0]), np.array([10.0, 8.0, np.pi, 10.0]))


def barrier_condition(mlp: MLP, dynamics, X, gamma: float) -> np.ndarray:
    """``max_u grad h . (f + g u) + gamma h`` at states ``X`` (N, 4) -> (N,) (exact, pointwise)."""
    X = np.asarray(X, dtype=np.float64)
    h, g = mlp.value_and_gradient(X)
    xs = [X[:, i] for i in range(X.shape[1])]
    ps = [g[:, i] for i in range(X.shape[1])]
    return dynamics.hamiltonian(xs, ps) + float(gamma) * h


def _wrap_phi(X):
    X[:, 2] = -np.pi + np.mod(X[:, 2] + np.pi, 2 * np.pi)
    return X


def leakiness(mlp: MLP, dynamics, n_points: int = 20000, delta: float = 0.05,
              gamma: float | None = None, seed: int = 0, method: str = "band",
              domain=None, max_samples: int = 20_000_000, batch: int = 200_000) -> dict:
    """Sample near-zero-level-set points and report the leaky fraction.

    Returns a dict: ``points`` (kept), ``leaky`` (count), ``fraction``,
    ``samples_drawn``, ``method``, ``delta``, ``gamma``, ``seed``, and
    ``condition_quantiles`` (5/50/95 % of the condition value at the kept points).
    """
    if method not in ("band", "project"):
        raise ValueError(f"leakiness: method must be 'band' or 'project', got {method!r}")
    if gamma is None:
        gamma = mlp.gamma
        if gamma is None:
            raise ValueError("leakiness: gamma not given and the network's metadata has none; pass gamma=")
    if not delta > 0:
        raise ValueError(f"leakiness: delta must be > 0, got {delta}")
    lo, hi = QUADCOPTER_DOMAIN if domain is None else (np.asarray(domain[0], float), np.asarray(domain[1], float))
    rng = np.random.default_rng(seed)
    kept, drawn = [], 0
    count = 0
    while count < n_points and drawn < max_samples:
        X = lo + (hi - lo) * rng.random((batch, lo.size))
        drawn += batch
        if method == "band":
            X = X[np.abs(mlp.value(X)) < delta]
        else:
            for _ in range(20):
                h, g = mlp.value_and_gradient(X)
                X = _wrap_phi(X - (h / np.maximum(np.sum(g * g, axis=1), 1e-12))[:, None] * g)
            inside = np.all((X >= lo) & (X <= hi), axis=1)
            X = X[inside & (np.abs(mlp.value(X)) < 1e-6)]
        kept.append(X)
        count += X.shape[0]
    X = np.concatenate(kept)[:n_points] if kept else np.zeros((0, lo.size))
    c = barrier_condition(mlp, dynamics, X, gamma) if X.shape[0] else np.zeros(0)
    leaky = int(np.count_nonzero(c < 0))
    n = int(X.shape[0])
    return {"points": n, "leaky": leaky, "fraction": float(leaky / n) if n else float("nan"),
            "samples_drawn": int(drawn), "method": method, "delta": float(delta), "gamma": float(gamma),
            "seed": int(seed),
            "condition_quantiles": (np.quantile(c, [0.05, 0.5, 0.95]).tolist() if n else [])}
