"""Checks of a system's dynamics on a grid before any solver runs.

:func:`check_dynamics` evaluates ``f``, ``g``, ``k`` and the control and
disturbance bounds of a :class:`~march_ros.dynamics.ControlAffineDynamics` on
every cell of a grid (in chunks) and raises ValueError naming the system, the
function, the shape found against the one expected, or the first cell whose
entry is NaN/Inf, so a user system that is wrong fails with a message instead
of NaN Hamiltonians or a traceback from the solver. :func:`call_user` turns an
exception raised in user code into such a ValueError.
"""
from __future__ import annotations

import numpy as np

from .dynamics import ControlAffineDynamics
from .grid import Grid

__all__ = ["check_dynamics", "check_bounds", "call_user", "system_label", "first_bad_state",
           "DEFAULT_CHUNK"]

#: cells evaluated per call of f/g/k (bounds the check's memory)
DEFAULT_CHUNK = 1 << 18


def system_label(dynamics: ControlAffineDynamics) -> str:
    """How messages name a system: its built-in name or ``'module:Class'``."""
    from .systems import system_spec

    return system_spec(dynamics)


def call_user(label: str, what: str, fn, *args):
    """``fn(*args)``; an exception becomes ``ValueError("system 'label': what raised Type: msg")``."""
    try:
        return fn(*args)
    except Exception as exc:
        raise ValueError(f"system '{label}': {what} raised {type(exc).__name__}: {exc}") from None


def _state_text(dynamics: ControlAffineDynamics, x) -> str:
    names = list(dynamics.axis_names) if len(dynamics.axis_names) == len(x) else [f"x{i}" for i in range(len(x))]
    return "(" + ", ".join(f"{n}={float(v):.6g}" for n, v in zip(names, x)) + ")"


def first_bad_state(dynamics: ControlAffineDynamics, grid: Grid, bad: np.ndarray) -> str:
    """``'N cells, first at state (v=..., r=...)'`` for a boolean mask of grid shape (or flat)."""
    flat = np.flatnonzero(np.asarray(bad).reshape(-1))
    x = [c[0] for c in grid.coordinates(flat[:1])]
    return f"{flat.size} cell(s), first at state {_state_text(dynamics, x)}"


def check_bounds(dynamics: ControlAffineDynamics, label: str | None = None) -> None:
    """Control bounds: 1-D, same length >= 1, finite, lo <= hi; disturbance bounds likewise (may be empty)."""
    label = label or system_label(dynamics)
    for kind, allow_empty in (("control", False), ("disturbance", True)):
        arrays = []
        for side in ("lo", "hi"):
            attr = f"{kind}_{side}"
            value = call_user(label, attr, getattr, dynamics, attr)
            try:
                arr = np.atleast_1d(np.asarray(value, dtype=float))
            except (TypeError, ValueError):
                raise ValueError(f"system '{label}': {attr} must be a list of numbers, got {value!r}") from None
            if arr.ndim != 1:
                raise ValueError(f"system '{label}': {attr} must be 1-D (one entry per {kind} input), "
                                 f"got shape {arr.shape}")
            arrays.append(arr)
        lo, hi = arrays
        if lo.size != hi.size:
            raise ValueError(f"system '{label}': {kind}_lo has {lo.size} entries, {kind}_hi {hi.size}; "
                             "give one per input in both")
        if lo.size == 0 and not allow_empty:
            raise ValueError(f"system '{label}': control_lo/control_hi are empty; give at least one control input")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError(f"system '{label}': {kind} bounds must be finite, got lo={lo.tolist()} hi={hi.tolist()}")
        bad = np.flatnonzero(lo > hi)
        if bad.size:
            j = int(bad[0])
            raise ValueError(f"system '{label}': {kind} bounds need lo <= hi, got {kind}_lo[{j}]={lo[j]} > "
                             f"{kind}_hi[{j}]={hi[j]}")


def _as_rows(label: str, what: str, value, rows: int, expected: str):
    """``value`` as a sequence of ``rows`` entries; ValueError naming the shape otherwise."""
    try:
        n = len(value)
    except TypeError:
        raise ValueError(f"system '{label}': {what} must return {expected}, got {type(value).__name__} "
                         f"{value!r:.80}") from None
    if n != rows:
        raise ValueError(f"system '{label}': {what} returned {n} row(s), expected {expected}")
    return value


def _entry(label: str, what: str, value, m: int) -> np.ndarray:
    """One entry of f/g/k broadcast to the ``m`` cells of the chunk."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"system '{label}': {what} must be a number or an array of one value per cell, "
                         f"got {type(value).__name__}") from None
    try:
        return np.broadcast_to(arr, (m,))
    except ValueError:
        raise ValueError(f"system '{label}': {what} has shape {arr.shape}, expected a scalar or ({m},) "
                         f"(one value per state passed)") from None


def _chunks(grid: Grid, chunk: int):
    """Coordinates (one flat array per axis) of consecutive slabs of whole rows of axis 0."""
    axes = grid.axes
    rest = int(np.prod(grid.shape[1:], dtype=np.int64))
    rows = max(1, int(chunk) // max(rest, 1))
    for i0 in range(0, grid.shape[0], rows):
        mesh = np.meshgrid(axes[0][i0:i0 + rows], *axes[1:], indexing="ij")
        yield [c.reshape(-1) for c in mesh]


def check_dynamics(dynamics: ControlAffineDynamics, grid: Grid, chunk: int = DEFAULT_CHUNK) -> None:
    """Evaluate ``f``, ``g``, ``k`` and the bounds of ``dynamics`` on every cell of ``grid``.

    ``f`` must return ``n`` entries, ``g`` ``n x m``, ``k`` ``n x d`` (``n`` state
    axes, ``m`` controls, ``d`` disturbances), each entry a scalar or one value per
    cell, all finite. ValueError names the system, the function and entry, the
    shape found against the one expected, or the number of non-finite cells and
    the first one's state; an exception in the user's code becomes a ValueError
    naming the system and the function.
    """
    label = system_label(dynamics)
    n = call_user(label, "state_dim", getattr, dynamics, "state_dim")
    if n != grid.ndim:
        raise ValueError(f"system '{label}': has {n} state axes (axis_names {list(dynamics.axis_names)}), "
                         f"the grid {grid.ndim}")
    check_bounds(dynamics, label)
    m = len(np.atleast_1d(dynamics.control_lo))
    d = len(np.atleast_1d(dynamics.disturbance_lo))
    shapes = {"f": (n, None), "g": (n, m), "k": (n, d)}
    expected = {"f": f"{n} entries (one per state axis)", "g": f"{n} x {m} (state axes x controls)",
                "k": f"{n} x {d} (state axes x disturbances)"}
    for x in _chunks(grid, chunk):
        size = x[0].size
        for fn in ("f", "g", "k"):
            rows, cols = shapes[fn]
            out = _as_rows(label, fn, call_user(label, fn, getattr(dynamics, fn), x), rows, expected[fn])
            for i in range(rows):
                if cols is None:
                    entries = [(f"{fn}[{i}]", out[i])]
                else:
                    row = out[i]
                    try:
                        width = len(row)
                    except TypeError:
                        raise ValueError(f"system '{label}': {fn}[{i}] must be a row of {cols} entries, expected "
                                         f"{expected[fn]}, got {type(row).__name__}") from None
                    if width != cols:
                        raise ValueError(f"system '{label}': {fn}[{i}] has {width} entries, expected "
                                         f"{expected[fn]}")
                    entries = [(f"{fn}[{i}][{j}]", row[j]) for j in range(cols)]
                for what, value in entries:
                    arr = _entry(label, what, value, size)
                    bad = ~np.isfinite(arr)
                    if bad.any():
                        first = int(np.flatnonzero(bad)[0])
                        state = _state_text(dynamics, [c[first] for c in x])
                        more = "" if size == grid.size else " of the chunk checked"
                        raise ValueError(f"system '{label}': {what} is NaN/Inf at {int(bad.sum())} cell(s){more}, "
                                         f"first at state {state}; the dynamics must be finite on the whole grid")
