"""A refinement problem from YAML/dict: system, grid, nominal CBF, solver settings.

This is the one place that turns configuration into solver inputs; the
``march`` command line and the refiner node both use it. Every error names the
field and the fix.
"""
from __future__ import annotations

import copy
import hashlib
import json
from dataclasses import fields

import numpy as np
import yaml

from .certificate import IncrementalCertifier, certify
from .dynamics import ControlAffineDynamics
from .dynamics_check import call_user, check_dynamics, first_bad_state, system_label
from .grid import Grid, signed_distance
from .neural.source import mlp_values_on_grid
from .obstacles import obstacle_margin, parse_obstacles
from .result import RefineResult
from .solvers import SOLVERS, SolverSettings, make_solver
from .solvers.base import precision_solver_error
from .systems import make_system, system_spec
from .value_grid import ValueGrid

__all__ = ["RefineProblem", "load_config", "NOMINAL_SOURCES", "NOMINAL_TYPES"]

_SETTING_NAMES = {f.name for f in fields(SolverSettings)}
#: the keys each section of a problem file accepts (anything else is refused, naming these)
SECTIONS = ("system", "grid", "nominal", "solver", "certificate", "description")
SYSTEM_KEYS = ("name", "params", "disturbance")
GRID_KEYS = ("lo", "hi", "shape")
NOMINAL_KEYS = {"failure_margin": ("type",), "boxes": ("type", "boxes"), "grid_file": ("type", "path"),
                "mlp": ("type", "path"), "obstacles": ("type", "obstacles", "axes"),
                "lifted": ("type", "path", "axes", "braking")}
BRAKING_KEYS = ("position", "velocity", "lo", "hi", "accel")
BOX_KEYS = ("lo", "hi")
CERTIFICATE_KEYS = ("eps", "below", "tol")


def load_config(path: str) -> dict:
    """Read a YAML problem file; ValueError when it is not a mapping."""
    with open(path) as fh:
        try:
            data = yaml.safe_load(fh)
        except yaml.YAMLError as exc:
            raise ValueError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a YAML mapping with keys system, grid, nominal, solver")
    return data


def _known_keys(section: str, value: dict, known) -> None:
    """ValueError naming the unknown keys of ``section`` and the known ones."""
    unknown = sorted(str(k) for k in set(value) - set(known))
    if unknown:
        raise ValueError(f"{section}: unknown key(s) {unknown}; known: {list(known)}")


def _optional_number(section: dict, key: str, name: str, positive: bool):
    """``section[key]`` as a float (None when absent or null); > 0 or >= 0 else ValueError naming it."""
    value = section.get(key)
    if value is None:
        return None
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = float("nan")
    if isinstance(value, bool) or not np.isfinite(number) or number < 0 or (positive and number == 0):
        raise ValueError(f"{name}: must be a number {'> 0' if positive else '>= 0'}, got {value!r}")
    return number


def _number_list(value, name: str, n: int | None = None, integer: bool = False) -> list:
    try:
        arr = np.atleast_1d(np.asarray(value, dtype=float))
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a list of numbers, got {value!r}") from None
    if arr.ndim != 1 or (n is not None and arr.size != n):
        raise ValueError(f"{name}: must have {n} entries (one per state axis), got {value!r}")
    if integer:
        if np.any(arr != np.round(arr)):
            raise ValueError(f"{name}: must be whole numbers, got {value!r}")
        return [int(a) for a in arr]
    return [float(a) for a in arr]


def _failure_margin_values(problem: "RefineProblem") -> np.ndarray:
    """``nominal.type: failure_margin``: the system's own ``failure_margin``."""
    return problem._failure_margin(problem.grid.mesh(), "nominal.type failure_margin")


def _boxes_values(problem: "RefineProblem") -> np.ndarray:
    """``nominal.type: boxes``: signed distance to the union of the failure boxes."""
    boxes = problem.nominal.get("boxes")
    if not isinstance(boxes, list) or not boxes:
        raise ValueError("nominal.boxes: give a list of failure boxes {lo: [...], hi: [...]}")
    x = problem.grid.mesh()
    failure = np.zeros(problem.grid.shape, dtype=bool)
    n = problem.grid.ndim
    for i, b in enumerate(boxes):
        if not isinstance(b, dict):
            raise ValueError(f"nominal.boxes[{i}]: give {{lo: [...], hi: [...]}}, got {b!r}")
        _known_keys(f"nominal.boxes[{i}]", b, BOX_KEYS)
        lo = _number_list(b.get("lo"), f"nominal.boxes[{i}].lo", n)
        hi = _number_list(b.get("hi"), f"nominal.boxes[{i}].hi", n)
        inside = np.ones(problem.grid.shape, dtype=bool)
        for d in range(n):
            inside &= (x[d] >= lo[d]) & (x[d] <= hi[d])
        failure |= inside
    return signed_distance(problem.grid, ~failure)


def _grid_file_values(problem: "RefineProblem") -> np.ndarray:
    """``nominal.type: grid_file``: the values of a saved value grid of the same shape."""
    path = problem.nominal.get("path")
    if not path:
        raise ValueError("nominal.path: give the .npz value-grid file for nominal.type grid_file")
    vg = ValueGrid.load(path)
    if vg.grid.shape != problem.grid.shape:
        raise ValueError(f"nominal.path: {path} has shape {vg.grid.shape}, grid.shape is "
                         f"{problem.grid.shape}; make them match")
    problem._check_finite(vg.values, f"nominal.path ({path}, nominal.type grid_file)")
    return vg.values.copy()


def _mlp_values(problem: "RefineProblem") -> np.ndarray:
    """``nominal.type: mlp`` (thesis 5.2.1): L = {h < 0} (joined with the system's own failure set, so a
    network that is positive somewhere in the failure set cannot put those cells in the kernel), values
    re-initialised to the signed distance to L."""
    path = problem.nominal.get("path")
    if not path:
        raise ValueError("nominal.path: give the MLP .npz for nominal.type mlp")
    h = mlp_values_on_grid(problem.grid, problem.resolve_path(path))
    problem._check_finite(h, f"nominal.path ({path}, nominal.type mlp): the network output")
    inside = h >= 0
    if getattr(problem.dynamics, "failure_margin", None) is not None:
        inside &= problem._failure_margin(problem.grid.mesh(), "nominal.type mlp") >= 0
    if inside.all() or not inside.any():
        raise ValueError(f"nominal.path: {path}: h >= 0 on {'every' if inside.all() else 'no'} safe grid cell, "
                         "so there is no boundary; check the network and grid.lo/hi")
    return signed_distance(problem.grid, inside)


def _lifted_axes(problem: "RefineProblem", vg: ValueGrid) -> list:
    """The problem's axis indices that the lifted grid's axes are (``nominal.axes``, default the file's
    own axis names), checked against the problem's grid axis by axis."""
    names = list(problem.dynamics.axis_names)
    path = problem.nominal.get("path")
    axes = problem.nominal.get("axes")
    if axes is None:
        axes = list(vg.axis_names)
    if not (isinstance(axes, list) and len(axes) == vg.grid.ndim and all(isinstance(a, str) for a in axes)):
        raise ValueError(f"nominal.axes: give {vg.grid.ndim} axis names of {names} (one per axis of {path}), "
                         f"got {axes!r}")
    unknown = [a for a in axes if a not in names]
    if unknown or len(set(axes)) != len(axes):
        raise ValueError(f"nominal.axes: {axes!r} must be distinct axis names of system "
                         f"'{system_label(problem.dynamics)}' {names}")
    index = [names.index(a) for a in axes]
    g, sub = problem.grid, vg.grid
    for k, d in enumerate(index):
        mine = (g.lo[d], g.hi[d], g.shape[d], g.periodic[d])
        theirs = (sub.lo[k], sub.hi[k], sub.shape[k], sub.periodic[k])
        if mine[2:] != theirs[2:] or not np.allclose(mine[:2], theirs[:2], rtol=0.0, atol=1e-9):
            raise ValueError(f"nominal.path: axis {k} of {path} (lo, hi, shape, periodic) = {theirs} differs "
                             f"from the grid's axis '{names[d]}' {mine}; refine the file on the same axis")
    return index


def _braking_values(problem: "RefineProblem", spec) -> np.ndarray:
    """``min(p - lo - max(0, -v)^2 / (2 a), hi - p - max(0, v)^2 / (2 a))`` on the grid (broadcast):
    the distance left to a wall after braking at deceleration ``accel``."""
    if not isinstance(spec, dict):
        raise ValueError(f"nominal.braking: give {{{', '.join(BRAKING_KEYS)}}}, got {spec!r}")
    _known_keys("nominal.braking", spec, BRAKING_KEYS)
    names = list(problem.dynamics.axis_names)
    index = {}
    for key in ("position", "velocity"):
        if spec.get(key) not in names:
            raise ValueError(f"nominal.braking.{key}: give an axis name of {names}, got {spec.get(key)!r}")
        index[key] = names.index(spec[key])
    if index["position"] == index["velocity"]:
        raise ValueError("nominal.braking: position and velocity must be different axes")
    numbers = {}
    for key in ("lo", "hi", "accel"):
        numbers[key] = _number_list(spec.get(key), f"nominal.braking.{key}", 1)[0]
        if not np.isfinite(numbers[key]):
            raise ValueError(f"nominal.braking.{key}: must be finite, got {spec.get(key)!r}")
    if not numbers["accel"] > 0:
        raise ValueError(f"nominal.braking.accel: must be > 0, got {spec.get('accel')!r}")
    if not numbers["lo"] < numbers["hi"]:
        raise ValueError(f"nominal.braking: need lo < hi, got lo={numbers['lo']}, hi={numbers['hi']}")
    axes = problem.grid.axes
    shape = [1] * problem.grid.ndim
    shape[index["position"]] = -1
    pos = axes[index["position"]].reshape(shape)
    shape = [1] * problem.grid.ndim
    shape[index["velocity"]] = -1
    vel = axes[index["velocity"]].reshape(shape)
    two_a = 2.0 * numbers["accel"]
    return np.minimum(pos - numbers["lo"] - np.maximum(0.0, -vel) ** 2 / two_a,
                      numbers["hi"] - pos - np.maximum(0.0, vel) ** 2 / two_a)


def _lifted_values(problem: "RefineProblem") -> np.ndarray:
    """``nominal.type: lifted``: a value grid on some of the axes (e.g. a refined 4-D quadcopter grid in
    the 6-D planar quadrotor), constant along the others, joined (``min``) with the optional braking
    margin and the system's failure margin."""
    path = problem.nominal.get("path")
    if not path:
        raise ValueError("nominal.path: give the .npz value-grid file for nominal.type lifted")
    vg = ValueGrid.load(problem.resolve_path(path))
    if vg.grid.ndim >= problem.grid.ndim:
        raise ValueError(f"nominal.path: {path} has {vg.grid.ndim} axes, the grid {problem.grid.ndim}; "
                         "nominal.type lifted takes a grid on fewer axes (use grid_file for the same axes)")
    problem._check_finite_file(vg.values, f"nominal.path ({path}, nominal.type lifted)")
    index = _lifted_axes(problem, vg)
    order = np.argsort(index)  # the file's axes in the problem's axis order
    values = np.transpose(vg.values, order)
    shape = [1] * problem.grid.ndim
    for d in sorted(index):
        shape[d] = problem.grid.shape[d]
    out = np.broadcast_to(values.reshape(shape), problem.grid.shape)
    braking = problem.nominal.get("braking")
    if braking is not None:
        out = np.minimum(out, _braking_values(problem, braking))
    if getattr(problem.dynamics, "failure_margin", None) is not None:
        out = np.minimum(out, problem._failure_margin(problem.grid.mesh(), "nominal.type lifted"))
    out = np.array(np.broadcast_to(out, problem.grid.shape), dtype=np.float64)
    problem._check_finite(out, f"nominal.path ({path}, nominal.type lifted)")
    return out


def _obstacles_values(problem: "RefineProblem") -> np.ndarray:
    """``nominal.type: obstacles``: the failure margin cut by the obstacles (:meth:`RefineProblem.obstacle_values`)."""
    return problem.obstacle_values(parse_obstacles(problem.nominal.get("obstacles")))


#: nominal.type -> the loader of V_0 = l(x) on the problem's grid (:meth:`RefineProblem.initial_values`)
NOMINAL_SOURCES = {"failure_margin": _failure_margin_values, "boxes": _boxes_values,
                   "grid_file": _grid_file_values, "mlp": _mlp_values, "obstacles": _obstacles_values,
                   "lifted": _lifted_values}
NOMINAL_TYPES = tuple(NOMINAL_SOURCES)


class RefineProblem:
    """System + grid + nominal CBF + solver settings, validated.

    Build with :meth:`from_dict` (the YAML layout of ``config/*.yaml``).
    """

    def __init__(self, config: dict):
        self.config = copy.deepcopy(config)
        cfg = self.config
        for key in cfg:
            if key not in SECTIONS:
                raise ValueError(f"config: unknown section '{key}'; "
                                 "use system, grid, nominal, solver, certificate")
        sys_cfg = cfg.get("system")
        if isinstance(sys_cfg, str):
            sys_cfg = {"name": sys_cfg}
        if not isinstance(sys_cfg, dict) or "name" not in sys_cfg:
            raise ValueError("system: give {name: cruise|quadcopter|module:Class, params: {...}}")
        _known_keys("system", sys_cfg, SYSTEM_KEYS)
        self.disturbance = sys_cfg.get("disturbance")
        self.dynamics: ControlAffineDynamics = make_system(sys_cfg["name"], sys_cfg.get("params") or {},
                                                           disturbance=self.disturbance)
        n = self.dynamics.state_dim
        g = cfg.get("grid")
        if isinstance(g, dict):
            _known_keys("grid", g, GRID_KEYS)
        if not isinstance(g, dict) or not all(k in g for k in ("lo", "hi", "shape")):
            raise ValueError("grid: give lo, hi and shape (one entry per state axis "
                             f"{list(self.dynamics.axis_names)})")
        periodic = [d in self.dynamics.periodic_axes for d in range(n)]
        self.grid = Grid(_number_list(g["lo"], "grid.lo", n), _number_list(g["hi"], "grid.hi", n),
                         _number_list(g["shape"], "grid.shape", n, integer=True), periodic)
        self.dynamics.check_grid(self.grid)
        s = dict(cfg.get("solver") or {})
        self.solver_name = s.pop("name", "march")
        if self.solver_name not in SOLVERS:
            raise ValueError(f"solver.name: unknown solver {self.solver_name!r}; choose one of {sorted(SOLVERS)}")
        unknown = sorted(set(s) - _SETTING_NAMES)
        if unknown:
            raise ValueError(f"solver: unknown setting(s) {unknown}; known: {sorted(_SETTING_NAMES)}")
        self.settings = SolverSettings(**s)
        self.settings.validate()
        if self.settings.precision != "float64" and self.solver_name != "march":
            raise ValueError(precision_solver_error(self.solver_name))
        raw_nominal = cfg.get("nominal") or {"type": "failure_margin"}
        if not isinstance(raw_nominal, dict):
            raise ValueError(f"nominal: give {{type: {'|'.join(NOMINAL_TYPES)}, ...}}, got {raw_nominal!r}")
        nom = dict(raw_nominal)
        if nom.get("type") not in NOMINAL_TYPES:
            raise ValueError(f"nominal.type: unknown {nom.get('type')!r}; choose one of {list(NOMINAL_TYPES)}")
        _known_keys(f"nominal (type {nom['type']})", nom, NOMINAL_KEYS[nom["type"]])
        if nom["type"] in ("grid_file", "mlp", "lifted") and not nom.get("path"):
            raise ValueError(f"nominal.path: give the {'MLP .npz' if nom['type'] == 'mlp' else '.npz value-grid'}"
                             f" file for nominal.type {nom['type']}")
        self.nominal = nom
        if nom["type"] == "obstacles":  # refused at load time, not at solve time
            parse_obstacles(nom.get("obstacles"))
            self.plane_axes()
        if nom["type"] == "lifted" and nom.get("braking") is not None:
            _braking_values(self, nom["braking"])
        cert = cfg.get("certificate") or {}
        if not isinstance(cert, dict):
            raise ValueError(f"certificate: give a mapping with keys {list(CERTIFICATE_KEYS)}, got {cert!r}")
        _known_keys("certificate", cert, CERTIFICATE_KEYS)
        eps = _optional_number(cert, "eps", "certificate.eps", positive=True)
        below = _optional_number(cert, "below", "certificate.below", positive=True)
        tol = _optional_number(cert, "tol", "certificate.tol", positive=False)
        self.certificate_eps = float(eps if eps is not None else self.settings.eps)
        self.certificate_below = float(below if below is not None else self.settings.below)
        self.certificate_tol = float(tol if tol is not None else self.settings.tol)

    @classmethod
    def from_dict(cls, config: dict) -> "RefineProblem":
        return cls(config)

    @classmethod
    def from_file(cls, path: str) -> "RefineProblem":
        return cls(load_config(path))

    def with_overrides(self, solver: str | None = None, scheme: str | None = None,
                       grid_shape=None, eps: float | None = None, **settings) -> "RefineProblem":
        """A copy with some fields replaced (None keeps the configured value; an empty solver,
        scheme or grid_shape too). The new values are validated like the file's (``eps`` 0 is an
        error, not "keep"). Another solver than the march drops the file's ``precision`` (a setting of
        the march; the others compute in float64) unless ``precision`` is given here too."""
        cfg = copy.deepcopy(self.config)
        cfg["solver"] = dict(cfg.get("solver") or {})
        if solver:
            cfg["solver"]["name"] = solver
            if solver != "march" and "precision" not in settings:  # a march-only setting of the file
                cfg["solver"].pop("precision", None)
        if scheme:
            cfg["solver"]["scheme"] = scheme
        if eps is not None:
            cfg["solver"]["eps"] = float(eps)
        for key, value in settings.items():
            if value is not None:
                cfg["solver"][key] = value
        if grid_shape is not None and len(grid_shape):
            cfg["grid"] = dict(cfg["grid"], shape=[int(v) for v in grid_shape])
        return RefineProblem(cfg)

    # ---- inputs ---------------------------------------------------------
    def initial_values(self) -> np.ndarray:
        """V_0 = l(x) from the nominal CBF source, on the grid (a new array each call; the margins of
        ``failure_margin``, ``boxes`` and ``obstacles`` are computed once per problem and copied).

        ValueError names the source when its values are not finite or have the wrong
        shape, and the system when its ``failure_margin`` raises."""
        kind = self.nominal["type"]
        if kind in ("failure_margin", "boxes", "obstacles"):
            cached = self.__dict__.get("_analytic_l")
            if cached is None:
                cached = NOMINAL_SOURCES[kind](self)
                cached.setflags(write=False)
                self._analytic_l = cached
            return cached.copy()
        return NOMINAL_SOURCES[kind](self)

    def plane_axes(self) -> tuple[int, int]:
        """The two position axes the obstacles live in (``nominal.axes``, default the first two)."""
        names = list(self.dynamics.axis_names)
        axes = self.nominal.get("axes") or names[:2]
        if not (isinstance(axes, list) and len(axes) == 2 and all(a in names for a in axes)):
            raise ValueError(f"nominal.axes: give two axis names of {names}, got {axes!r}")
        return names.index(axes[0]), names.index(axes[1])

    def obstacle_values(self, obstacles: list) -> np.ndarray:
        """``l(x) = min(failure_margin(x), signed distance to the obstacles)`` on the grid."""
        x = self.grid.mesh()
        i, j = self.plane_axes()
        walls = self._failure_margin(x, "nominal.type obstacles")
        return np.minimum(walls, obstacle_margin(obstacles, x[i], x[j]))

    def obstacles(self) -> list:
        """The obstacles of an ``obstacles`` nominal ([] for other types)."""
        return parse_obstacles(self.nominal.get("obstacles")) if self.nominal["type"] == "obstacles" else []

    def with_obstacles(self, obstacles: list) -> "RefineProblem":
        """A copy whose nominal is ``obstacles`` (a list of :class:`~march_ros.obstacles.Obstacle`)."""
        if self.nominal["type"] != "obstacles":
            raise ValueError("nominal.type: obstacles can only change for nominal.type obstacles")
        cfg = copy.deepcopy(self.config)
        cfg["nominal"] = dict(cfg["nominal"], obstacles=[o.to_dict() for o in obstacles])
        return RefineProblem(cfg)

    def _check_finite(self, values: np.ndarray, source: str) -> None:
        bad = ~np.isfinite(values)
        if bad.any():
            raise ValueError(f"{source}: the initial values are NaN/Inf at "
                             f"{first_bad_state(self.dynamics, self.grid, bad)}; they must be finite everywhere")

    def _check_finite_file(self, values: np.ndarray, source: str) -> None:
        """ValueError naming ``source`` when a file's values (on their own grid) are not all finite."""
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise ValueError(f"{source}: the file's values are NaN/Inf at index "
                             f"{np.unravel_index(bad[0], values.shape)}; they must be finite everywhere")

    def _failure_margin(self, x, source: str) -> np.ndarray:
        """The system's ``failure_margin`` on the mesh ``x``, checked (shape, finite)."""
        label = system_label(self.dynamics)
        fm = getattr(self.dynamics, "failure_margin", None)
        if fm is None:
            raise ValueError(f"nominal.type: system '{label}' has no failure_margin(); "
                             "use nominal.type: boxes or grid_file")
        out = call_user(label, "failure_margin", fm, x)
        try:
            values = np.broadcast_to(np.asarray(out, dtype=np.float64), self.grid.shape)
        except (TypeError, ValueError):
            shape = getattr(out, "shape", type(out).__name__)
            raise ValueError(f"{source}: system '{label}' failure_margin returned {shape}, expected an array "
                             f"of the grid's shape {self.grid.shape}") from None
        self._check_finite(values, f"{source} (system '{label}')")
        return np.array(values, dtype=np.float64)

    @staticmethod
    def resolve_path(path: str) -> str:
        """A relative nominal path is looked up as given, then among the shipped configs."""
        import os

        from .config_files import find_config

        if os.path.exists(path) or os.path.isabs(path):
            return path
        found = find_config(path)
        return str(found) if found is not None else path

    def problem_hash(self) -> str:
        """sha256 of everything that determines the result (file sources by checksum)."""
        nominal = dict(self.nominal)
        if nominal["type"] in ("grid_file", "mlp", "lifted") and nominal.get("path"):
            import hashlib as _h

            with open(self.resolve_path(nominal["path"]), "rb") as fh:
                nominal["file_sha256"] = _h.sha256(fh.read()).hexdigest()
            nominal.pop("path")
        settings = self.settings.to_dict()
        if settings.get("value_cap") is None:  # the hashes of problems without a cap stay as they were
            settings.pop("value_cap", None)
        if settings.get("precision") == "float64":  # nor do those of problems in float64 (the default)
            settings.pop("precision", None)
        if settings.get("grid_edges") == "stay_in":  # nor with the default edge rule
            settings.pop("grid_edges", None)
        desc = {"system": system_spec(self.dynamics), "params": self.dynamics.params, "grid": self.grid.to_dict(),
                "nominal": nominal, "solver": self.solver_name, "settings": settings,
                "certificate": [self.certificate_eps, self.certificate_below, self.certificate_tol]}
        if self.disturbance is not None:  # only then: the hashes of problems without one stay as they were
            desc["disturbance"] = {k: np.atleast_1d(np.asarray(getattr(self.dynamics, f"disturbance_{k}"),
                                                               dtype=float)).tolist() for k in ("lo", "hi")}
        return hashlib.sha256(json.dumps(desc, sort_keys=True, default=str).encode()).hexdigest()[:16]

    # ---- solving --------------------------------------------------------
    def solve(self, progress=None, show_progress: bool = False, certified=None, initial_values=None,
              warm_from=None, warm_floor: float | None = None,
              certifier: IncrementalCertifier | None = None) -> RefineResult:
        """Check the dynamics on the grid, run the configured solver from :meth:`initial_values`
        (or ``initial_values``) and attach the certificate. ``warm_from``/``warm_floor`` (march
        only): a certified grid the start differs from in a few cells, see
        :meth:`~march_ros.solvers.march.BoundaryMarch.run`. ``certifier``: see :meth:`certify`."""
        check_dynamics(self.dynamics, self.grid)
        solver = make_solver(self.solver_name, self.grid, self.dynamics, self.settings,
                             progress=progress, show_progress=show_progress)
        if self.certifier_matches(certifier) and certifier.incremental:  # same grid and system: its dynamics table
            solver.evaluator.adopt_table(certifier.evaluator)
        v0 = self.initial_values() if initial_values is None else initial_values
        if self.solver_name == "march":
            result = solver.run(v0, certified, warm_from=warm_from, warm_floor=warm_floor)
        else:
            result = solver.run(v0)
        result.certificate = self.certify(result.values, result.settings.get("band_floor", 0.0), certifier=certifier)
        return result

    def certifier(self) -> IncrementalCertifier:
        """An :class:`~march_ros.certificate.IncrementalCertifier` for this problem's grid, system,
        scheme, boundary and dissipation (pass it to :meth:`certify` / :meth:`solve` again and again)."""
        s = self.settings
        return IncrementalCertifier(self.grid, self.dynamics, s.scheme, s.boundary, s.dissipation)

    def certifier_matches(self, certifier) -> bool:
        """Whether ``certifier`` computes this problem's Hamiltonians (same grid, system, scheme, ...)."""
        s = self.settings
        return certifier is not None and certifier.matches(self.grid, self.dynamics, s.scheme, s.boundary,
                                                           s.dissipation)

    def certify(self, values, band_floor: float = 0.0, exclude=None, certifier: IncrementalCertifier | None = None):
        """The certificate of ``values`` with this problem's scheme, dissipation, tolerance and tube,
        over the whole superlevel set and the failure side down to ``max(certificate.below, band_floor)``,
        and with the kernel inside the constraint set (:meth:`constraint_margin`).

        ``certifier`` (from :meth:`certifier`, possibly of another problem on the same grid and system,
        e.g. before an obstacle appeared): the same certificate, field for field, re-evaluating only the
        cells whose stencil changed since the last grid it certified; ignored when it does not
        :meth:`match <certifier_matches>` this problem."""
        below = max(self.certificate_below, float(band_floor))
        if self.certifier_matches(certifier):
            return certifier.certify(values, self.certificate_eps, self.certificate_tol, exclude=exclude, below=below,
                                     outside_cells=self.settings.outside_cells, constraint=self.constraint_margin())
        return certify(self.grid, self.dynamics, values, self.settings.scheme, self.certificate_eps,
                       self.certificate_tol, self.settings.boundary, exclude=exclude, below=below,
                       dissipation=self.settings.dissipation, outside_cells=self.settings.outside_cells,
                       constraint=self.constraint_margin())

    def constraint_margin(self):
        """``l`` whose zero superlevel set the kernel must lie in: the nominal's own failure margin for
        ``failure_margin``, ``boxes`` and ``obstacles``, joined (min) with the system's when it has one
        (``march verify``, which knows the system and the recorded obstacles only, then agrees); else the
        system's (None if it has none)."""
        own = self.initial_values() if self.nominal["type"] in ("failure_margin", "boxes", "obstacles") else None
        if self.nominal["type"] == "failure_margin" or getattr(self.dynamics, "failure_margin", None) is None:
            return own  # the system's margin already (or none to join)
        system = self._failure_margin(self.grid.mesh(), "the constraint check")
        return system if own is None else np.minimum(own, system)

    def value_grid(self, result: RefineResult) -> ValueGrid:
        """Package a result with this problem's hash for saving / publishing (with the obstacles of an
        ``obstacles`` nominal, so a consumer's certificate checks the kernel against them too, and the
        run's settings with its band floor, which a warm start from this grid needs)."""
        extra = {"problem_hash": self.problem_hash(),
                 "certified": bool(result.certificate and result.certificate.passed),
                 "settings": dict(result.settings)}
        if self.nominal["type"] == "obstacles":
            i, j = self.plane_axes()
            extra["obstacles"] = [o.to_dict() for o in self.obstacles()]
            extra["obstacle_axes"] = [self.dynamics.axis_names[i], self.dynamics.axis_names[j]]
        return ValueGrid.from_result(result, self.dynamics, extra)
