"""Upwind derivative schemes on gathered 1-D stencils.

Each scheme takes ``stencil`` of shape ``(2 r + 1, M)`` -- the values at
offsets ``-r .. r`` along one axis around ``M`` cells -- and the spacing
``h``, and returns the left- and right-biased derivatives ``(p_minus,
p_plus)``. Orders: ``first`` 1, ``eno2`` 2, ``weno3`` 3, ``weno5`` 5 (design
orders in smooth regions, Osher & Fedkiw, *Level Set Methods*, ch. 3).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["Scheme", "SCHEMES", "get_scheme"]

Array = np.ndarray


def _first(s: Array, h: float) -> tuple[Array, Array]:
    c = s.shape[0] // 2
    return (s[c] - s[c - 1]) / h, (s[c + 1] - s[c]) / h


def _eno2(s: Array, h: float) -> tuple[Array, Array]:
    c = s.shape[0] // 2
    d2 = [(s[c + k + 1] - 2 * s[c + k] + s[c + k - 1]) / (h * h) for k in (-1, 0, 1)]
    left = np.where(np.abs(d2[0]) <= np.abs(d2[1]), d2[0], d2[1])
    right = np.where(np.abs(d2[1]) <= np.abs(d2[2]), d2[1], d2[2])
    pm = (s[c] - s[c - 1]) / h + 0.5 * h * left
    pp = (s[c + 1] - s[c]) / h - 0.5 * h * right
    return pm, pp


def _weno3_side(d_a: Array, d_b: Array, d_c: Array) -> Array:
    """WENO3 from one-sided differences ordered away-far, near, across."""
    phi0 = 0.5 * (3.0 * d_b - d_a)
    phi1 = 0.5 * (d_b + d_c)
    beta0 = (d_b - d_a) ** 2
    beta1 = (d_c - d_b) ** 2
    eps = 1e-6 * np.maximum(np.maximum(d_a * d_a, d_b * d_b), d_c * d_c) + 1e-99
    a0 = (1.0 / 3.0) / (eps + beta0) ** 2
    a1 = (2.0 / 3.0) / (eps + beta1) ** 2
    return (a0 * phi0 + a1 * phi1) / (a0 + a1)


def _weno3(s: Array, h: float) -> tuple[Array, Array]:
    c = s.shape[0] // 2
    dm = [(s[c + k] - s[c + k - 1]) / h for k in (-1, 0, 1)]      # D- at i-1, i, i+1
    dp = [(s[c + k + 1] - s[c + k]) / h for k in (1, 0, -1)]      # D+ at i+1, i, i-1
    return _weno3_side(*dm), _weno3_side(*dp)


def _weno5_side(v1: Array, v2: Array, v3: Array, v4: Array, v5: Array) -> Array:
    phi1 = v1 / 3.0 - 7.0 * v2 / 6.0 + 11.0 * v3 / 6.0
    phi2 = -v2 / 6.0 + 5.0 * v3 / 6.0 + v4 / 3.0
    phi3 = v3 / 3.0 + 5.0 * v4 / 6.0 - v5 / 6.0
    s1 = 13.0 / 12.0 * (v1 - 2 * v2 + v3) ** 2 + 0.25 * (v1 - 4 * v2 + 3 * v3) ** 2
    s2 = 13.0 / 12.0 * (v2 - 2 * v3 + v4) ** 2 + 0.25 * (v2 - v4) ** 2
    s3 = 13.0 / 12.0 * (v3 - 2 * v4 + v5) ** 2 + 0.25 * (3 * v3 - 4 * v4 + v5) ** 2
    vmax = np.maximum(np.maximum(np.maximum(v1 * v1, v2 * v2), np.maximum(v3 * v3, v4 * v4)), v5 * v5)
    eps = 1e-6 * vmax + 1e-99
    a1 = 0.1 / (s1 + eps) ** 2
    a2 = 0.6 / (s2 + eps) ** 2
    a3 = 0.3 / (s3 + eps) ** 2
    return (a1 * phi1 + a2 * phi2 + a3 * phi3) / (a1 + a2 + a3)


def _weno5(s: Array, h: float) -> tuple[Array, Array]:
    c = s.shape[0] // 2
    dm = [(s[c + k] - s[c + k - 1]) / h for k in (-2, -1, 0, 1, 2)]
    dp = [(s[c + k + 1] - s[c + k]) / h for k in (2, 1, 0, -1, -2)]
    return _weno5_side(*dm), _weno5_side(*dp)


@dataclass(frozen=True)
class Scheme:
    """A derivative scheme: its name, stencil radius, design order and kernel."""

    name: str
    radius: int
    order: int
    derivatives: Callable[[Array, float], tuple[Array, Array]]


SCHEMES = {
    "first": Scheme("first", 1, 1, _first),
    "eno2": Scheme("eno2", 2, 2, _eno2),
    "weno3": Scheme("weno3", 2, 3, _weno3),
    "weno5": Scheme("weno5", 3, 5, _weno5),
}


def get_scheme(name: str) -> Scheme:
    """Look a scheme up by name; ValueError names the choices."""
    try:
        return SCHEMES[name]
    except (KeyError, TypeError):
        raise ValueError(f"scheme: unknown scheme {name!r}; choose one of {sorted(SCHEMES)}") from None
