"""Refinement problems from a refiner's settings and requests, checked field by field (no ROS).

The ``refiner`` node (march_ros/nodes/refiner_node.py) builds its base problem with
:func:`problem_from_settings` from its (already type-checked) parameter values, applies a service or
action request's overrides with :func:`problem_for_request`, and changes its run-time obstacles with
:func:`parse_obstacle_change` and :func:`changed_obstacles`. Every refusal is a :class:`RequestError`
whose message names the parameter or request field and the fix.
"""
from __future__ import annotations

import copy
import json
import math

from .finite_differences import SCHEMES
from .obstacles import Obstacle, parse_obstacles
from .problem import RefineProblem, load_config
from .solvers import SOLVERS

__all__ = ["RequestError", "MAX_GRID_CELLS", "problem_from_settings", "problem_for_request",
           "parse_obstacle_change", "changed_obstacles", "OBSTACLE_CHANGES"]

#: Largest grid (number of nodes) a request or parameter may ask for.
MAX_GRID_CELLS = 20_000_000

#: the kinds of run-time obstacle change
OBSTACLE_CHANGES = ("add", "remove", "replace")

_CHANGE_FORMS = '{"add": [...]}, {"remove": [names]} or {"replace": [...]}'


class RequestError(ValueError):
    """A request (or parameter) that cannot be served; the message names the field."""


def problem_from_settings(settings: dict, obstacles: list[Obstacle] | None = None) -> RefineProblem:
    """The problem a refiner's settings describe.

    Args:
        settings: ``config_file`` (path of a problem YAML) and the overrides ``system``, ``nominal_type``,
            ``solver``, ``scheme`` (empty = the file's), ``grid_shape`` (empty = the file's), ``eps`` (0 = the
            file's) and ``tol`` (negative = the file's), each already of its parameter's type.
        obstacles: run-time obstacles that replace the file's (only for ``nominal.type: obstacles``).

    Raises:
        RequestError: naming the parameter and the fix.
    """
    path = settings["config_file"]
    try:
        cfg = load_config(path)
    except Exception as exc:
        raise RequestError(f"parameter config_file: cannot read {path!r} ({exc}); fix the YAML") from None
    cfg = copy.deepcopy(cfg)
    if settings["system"]:
        sys_cfg = cfg.get("system")
        name = sys_cfg if isinstance(sys_cfg, str) else (sys_cfg or {}).get("name")
        if name != settings["system"]:
            cfg["system"] = {"name": settings["system"]}
    if settings["nominal_type"]:
        cfg["nominal"] = dict(cfg.get("nominal") or {}, type=settings["nominal_type"])
    try:
        base = RefineProblem.from_dict(cfg)
    except Exception as exc:
        which = "config_file" + ("/system" if settings["system"] else "") + \
            ("/nominal_type" if settings["nominal_type"] else "")
        raise RequestError(f"parameter {which} ({path}): {exc}") from None
    n = base.dynamics.state_dim
    shape = settings["grid_shape"] or None
    if shape is not None and len(shape) != n:
        raise RequestError(
            f"parameter grid_shape: must have {n} entries (one per state axis "
            f"{list(base.dynamics.axis_names)}), got {shape}; fix it or set [] for the config file's grid")
    try:
        problem = base.with_overrides(solver=settings["solver"] or None, scheme=settings["scheme"] or None,
                                      grid_shape=shape, eps=settings["eps"] or None,
                                      tol=float(settings["tol"]) if settings["tol"] >= 0 else None)
    except Exception as exc:
        raise RequestError(f"parameters solver/scheme/eps/tol/grid_shape: {exc}") from None
    if obstacles is not None and problem.nominal["type"] == "obstacles":
        problem = problem.with_obstacles(obstacles)
    return problem


def problem_for_request(base: RefineProblem, solver: str = "", scheme: str = "", eps: float = 0.0,
                        grid_shape=()) -> RefineProblem:
    """``base`` with a Refine request's overrides (empty / 0 fields keep ``base``'s value).

    Raises:
        RequestError: naming the request field (``request.solver``, ...) and the fix.
    """
    if solver and solver not in SOLVERS:
        raise RequestError(f"request.solver: unknown solver {solver!r}; choose one of "
                           f"{sorted(SOLVERS)} or '' for the node's value")
    if scheme and scheme not in SCHEMES:
        raise RequestError(f"request.scheme: unknown scheme {scheme!r}; choose one of "
                           f"{sorted(SCHEMES)} or '' for the node's value")
    eps = float(eps)
    if not math.isfinite(eps) or eps < 0:
        raise RequestError(f"request.eps: the band half-width must be > 0 (or 0 for the node's "
                           f"value), got {eps}")
    shape = [int(v) for v in grid_shape]
    n = base.dynamics.state_dim
    if shape:
        if len(shape) != n:
            raise RequestError(
                f"request.grid_shape: must have {n} entries (one per state axis "
                f"{list(base.dynamics.axis_names)}) or be empty for the node's grid, got {shape}")
        bad = [i for i, v in enumerate(shape) if v < 2]
        if bad:
            raise RequestError(f"request.grid_shape[{bad[0]}]: must be >= 2 nodes, got {shape}")
        if math.prod(shape) > MAX_GRID_CELLS:
            raise RequestError(f"request.grid_shape: {shape} has {math.prod(shape)} nodes, more than "
                               f"{MAX_GRID_CELLS}; use a coarser grid")
    try:
        return base.with_overrides(solver=solver or None, scheme=scheme or None,
                                   grid_shape=shape or None, eps=eps or None)
    except Exception as exc:
        raise RequestError(f"request: {exc}") from None


def parse_obstacle_change(text: str) -> dict:
    """The JSON obstacle change ``text`` (one of ``add``, ``remove``, ``replace``) checked for its form.

    Raises:
        RequestError: saying what is wrong and the forms accepted.
    """
    try:
        change = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RequestError(f"not JSON ({exc}); give {_CHANGE_FORMS}") from None
    if not isinstance(change, dict) or len(change) != 1 or next(iter(change)) not in OBSTACLE_CHANGES:
        raise RequestError(f"{text[:200]!r}: give exactly one of {_CHANGE_FORMS}")
    return change


def changed_obstacles(current: list[Obstacle], change: dict) -> list[Obstacle]:
    """The obstacle list after ``change`` (from :func:`parse_obstacle_change`) is applied to ``current``.

    Raises:
        RequestError: a malformed obstacle, or a removal of a name that is not present.
    """
    kind, items = next(iter(change.items()))
    try:
        if kind == "remove":
            if not isinstance(items, list) or not all(isinstance(n, str) for n in items):
                raise ValueError('"remove": give a list of obstacle names')
            missing = sorted(set(items) - {o.name for o in current})
            if missing:
                raise ValueError(f"no obstacle named {missing}; present: {[o.name for o in current]}")
            return [o for o in current if o.name not in set(items)]
        if kind == "add":
            if not isinstance(items, list):
                raise ValueError('"add": give a list of obstacles')
            return parse_obstacles([o.to_dict() for o in current] + items, field="obstacles")
        return parse_obstacles(items, field="obstacles")
    except ValueError as exc:
        raise RequestError(str(exc)) from None
