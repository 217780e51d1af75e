"""Interval arithmetic on numpy arrays: products, scaling, sin/cos and the tanh derivatives.

An interval is a pair ``(lo, hi)`` of arrays of one shape; every function works
elementwise and returns such a pair (float64). The enclosures are tight: each
bound is attained somewhere in the input interval (up to float rounding).
"""
from __future__ import annotations

import numpy as np

__all__ = ["interval_mul", "interval_mul_nonneg", "interval_scale", "interval_sin", "interval_cos",
           "sinusoid_interval", "tanh_derivative_interval", "tanh_second_derivative_interval"]

TWO_PI = 2.0 * np.pi
#: tanh'' has its extremes at z = -+ this
TANH_SECOND_ARGMAX = float(np.arctanh(1.0 / np.sqrt(3.0)))
#: |tanh''| <= this
TANH_SECOND_MAX = 4.0 / (3.0 * np.sqrt(3.0))


def interval_mul(al, au, bl, bu):
    """Interval product ``[al, au] * [bl, bu]``."""
    p1, p2, p3, p4 = al * bl, al * bu, au * bl, au * bu
    return (np.minimum(np.minimum(p1, p2), np.minimum(p3, p4)),
            np.maximum(np.maximum(p1, p2), np.maximum(p3, p4)))


def interval_mul_nonneg(al, au, tl, tu):
    """Interval product ``[al, au] * [tl, tu]`` when ``0 <= tl <= tu`` (fewer operations)."""
    return np.minimum(al * tl, al * tu), np.maximum(au * tl, au * tu)


def interval_scale(al, au, c):
    """Interval ``[al, au]`` times a scalar or array ``c``."""
    a, b = al * c, au * c
    return np.minimum(a, b), np.maximum(a, b)


def _contains_angle(lo, hi, c):
    """Whether some ``c + 2 pi k`` lies in ``[lo, hi]``."""
    k = np.ceil((lo - c) / TWO_PI)
    return c + TWO_PI * k <= hi


def _wave_interval(wave, lo, hi, crest, trough):
    """Interval of ``wave`` (sin or cos) over ``[lo, hi]``: its end values, widened to 1 where a crest
    ``crest + 2 pi k`` lies inside and to -1 where a trough does."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    a, b = wave(lo), wave(hi)
    out_lo, out_hi = np.minimum(a, b), np.maximum(a, b)
    full = (hi - lo) >= TWO_PI
    out_hi = np.where(full | _contains_angle(lo, hi, crest), 1.0, out_hi)
    out_lo = np.where(full | _contains_angle(lo, hi, trough), -1.0, out_lo)
    return out_lo, out_hi


def interval_sin(lo, hi):
    """Tight interval of ``sin`` over ``[lo, hi]``."""
    return _wave_interval(np.sin, lo, hi, 0.5 * np.pi, -0.5 * np.pi)


def interval_cos(lo, hi):
    """Tight interval of ``cos`` over ``[lo, hi]``."""
    return _wave_interval(np.cos, lo, hi, 0.0, np.pi)


def sinusoid_interval(amp, shift, lo, hi):
    """Exact interval of ``amp * sin(phi + shift)`` for phi in ``[lo, hi]``; ``amp >= 0``.

    ``amp`` and ``shift`` have shape (H,), ``lo``/``hi`` (N,); the result (N, H).
    """
    sl, sh = interval_sin(lo[:, None] + shift[None, :], hi[:, None] + shift[None, :])
    return amp * sl, amp * sh


def tanh_derivative_interval(zl, zu):
    """Interval of ``tanh'(z) = 1 - tanh(z)^2`` over ``[zl, zu]``: peak 1 at 0, decreasing in |z|."""
    dl, du = 1.0 - np.tanh(zl) ** 2, 1.0 - np.tanh(zu) ** 2
    straddle = (zl <= 0.0) & (zu >= 0.0)
    hi = np.where(straddle, 1.0, np.maximum(dl, du))
    lo = np.minimum(dl, du)
    return np.maximum(lo, 0.0), hi


def _tanh_second(z):
    t = np.tanh(z)
    return -2.0 * t * (1.0 - t * t)


def tanh_second_derivative_interval(zl, zu):
    """Interval of ``tanh''(z) = -2 tanh (1 - tanh^2)`` over ``[zl, zu]``."""
    a, b = _tanh_second(zl), _tanh_second(zu)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    hi = np.where((zl <= -TANH_SECOND_ARGMAX) & (zu >= -TANH_SECOND_ARGMAX), TANH_SECOND_MAX, hi)
    lo = np.where((zl <= TANH_SECOND_ARGMAX) & (zu >= TANH_SECOND_ARGMAX), -TANH_SECOND_MAX, lo)
    return lo, hi
