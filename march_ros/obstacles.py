"""Obstacles in the plane of two position axes: circles and boxes, and their signed distance.

An obstacle is ``{name: str, circle: {center: [x, y], radius: r}}`` or
``{name: str, box: {lo: [x, y], hi: [x, y]}}`` (``name`` optional; it is how
an obstacle is removed or replaced at run time). :func:`obstacle_margin` is the
signed distance to the union of the obstacles in the plane (positive outside), so
``min(l_walls, obstacle_margin)`` is the failure margin of a ground robot, extruded
along the other axes (heading). Adding an obstacle only lowers the margin; the
refiner warm-starts from ``min(V_current, l_new)``, see
:meth:`march_ros.problem.RefineProblem.with_obstacles`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Obstacle", "parse_obstacles", "obstacle_margin", "OBSTACLE_KEYS"]

OBSTACLE_KEYS = ("name", "circle", "box")


@dataclass(frozen=True)
class Obstacle:
    """A circle (``center``, ``radius``) or an axis-aligned box (``lo``, ``hi``) in the plane."""

    name: str
    kind: str  # "circle" | "box"
    center: tuple = ()
    radius: float = 0.0
    lo: tuple = ()
    hi: tuple = ()

    def margin(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Signed distance to the obstacle (positive outside, negative inside)."""
        if self.kind == "circle":
            return np.hypot(px - self.center[0], py - self.center[1]) - self.radius
        cx, cy = 0.5 * (self.lo[0] + self.hi[0]), 0.5 * (self.lo[1] + self.hi[1])
        hx, hy = 0.5 * (self.hi[0] - self.lo[0]), 0.5 * (self.hi[1] - self.lo[1])
        qx, qy = np.abs(px - cx) - hx, np.abs(py - cy) - hy
        outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
        return outside + np.minimum(np.maximum(qx, qy), 0.0)

    def to_dict(self) -> dict:
        if self.kind == "circle":
            return {"name": self.name, "circle": {"center": list(self.center), "radius": self.radius}}
        return {"name": self.name, "box": {"lo": list(self.lo), "hi": list(self.hi)}}


def _pair(value, field: str) -> tuple:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{field}: must be two numbers [x, y], got {value!r}") from None
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{field}: must be two finite numbers [x, y], got {value!r}")
    return (float(arr[0]), float(arr[1]))


def parse_obstacles(items, field: str = "nominal.obstacles") -> list[Obstacle]:
    """Obstacles from a YAML/JSON list; ValueError names the entry and the key."""
    if items is None:
        return []
    if not isinstance(items, list):
        raise ValueError(f"{field}: give a list of obstacles ({{circle: {{center, radius}}}} or "
                         f"{{box: {{lo, hi}}}}), got {items!r}")
    out: list[Obstacle] = []
    for i, item in enumerate(items):
        where = f"{field}[{i}]"
        if not isinstance(item, dict):
            raise ValueError(f"{where}: give {{circle: {{center: [x, y], radius: r}}}} or {{box: {{lo, hi}}}}")
        unknown = sorted(set(item) - set(OBSTACLE_KEYS))
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {unknown}; known: {list(OBSTACLE_KEYS)}")
        kinds = [k for k in ("circle", "box") if k in item]
        if len(kinds) != 1:
            raise ValueError(f"{where}: give exactly one of circle or box")
        name = str(item.get("name") or f"obstacle_{i}")
        spec = item[kinds[0]]
        if not isinstance(spec, dict):
            raise ValueError(f"{where}.{kinds[0]}: must be a mapping, got {spec!r}")
        if kinds[0] == "circle":
            unknown = sorted(set(spec) - {"center", "radius"})
            if unknown:
                raise ValueError(f"{where}.circle: unknown key(s) {unknown}; known: ['center', 'radius']")
            r = spec.get("radius")
            if not isinstance(r, (int, float)) or isinstance(r, bool) or not np.isfinite(r) or r <= 0:
                raise ValueError(f"{where}.circle.radius: must be a number > 0, got {r!r}")
            out.append(Obstacle(name, "circle", center=_pair(spec.get("center"), f"{where}.circle.center"),
                                radius=float(r)))
        else:
            unknown = sorted(set(spec) - {"lo", "hi"})
            if unknown:
                raise ValueError(f"{where}.box: unknown key(s) {unknown}; known: ['lo', 'hi']")
            lo, hi = _pair(spec.get("lo"), f"{where}.box.lo"), _pair(spec.get("hi"), f"{where}.box.hi")
            if not (lo[0] < hi[0] and lo[1] < hi[1]):
                raise ValueError(f"{where}.box: need lo < hi on both axes, got lo={list(lo)} hi={list(hi)}")
            out.append(Obstacle(name, "box", lo=lo, hi=hi))
    names = [o.name for o in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"{field}: obstacle names must be unique, repeated: {dup}")
    return out


def obstacle_margin(obstacles: list[Obstacle], px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Signed distance to the union of ``obstacles`` (``+inf`` where there are none)."""
    out = np.full(np.broadcast(px, py).shape, np.inf)
    for ob in obstacles:
        out = np.minimum(out, ob.margin(px, py))
    return out
