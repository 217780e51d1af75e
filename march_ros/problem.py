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

from .certificate import certify
from .dynamics import ControlAffineDynamics
from .grid import Grid, signed_distance
from .result import RefineResult
from .solvers import SOLVERS, SolverSettings, make_solver
from .systems import make_system
from .value_grid import ValueGrid

__all__ = ["RefineProblem", "load_config", "NOMINAL_TYPES"]

NOMINAL_TYPES = ("failure_margin", "boxes", "grid_file", "mlp")
_SETTING_NAMES = {f.name for f in fields(SolverSettings)}


def load_config(path: str) -> dict:
    """Read a YAML problem file; ValueError when it is not a mapping."""
    with open(path) as fh:
        data = yaml.safe_load(fh)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a YAML mapping with keys system, grid, nominal, solver")
    return data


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


class RefineProblem:
    """System + grid + nominal CBF + solver settings, validated.

    Build with :meth:`from_dict` (the YAML layout of ``config/*.yaml``).
    """

    def __init__(self, config: dict):
        self.config = copy.deepcopy(config)
        cfg = self.config
        for key in cfg:
            if key not in ("system", "grid", "nominal", "solver", "certificate", "description"):
                raise ValueError(f"config: unknown section '{key}'; "
                                 "use system, grid, nominal, solver, certificate")
        sys_cfg = cfg.get("system")
        if isinstance(sys_cfg, str):
            sys_cfg = {"name": sys_cfg}
        if not isinstance(sys_cfg, dict) or "name" not in sys_cfg:
            raise ValueError("system: give {name: cruise|quadcopter|module:Class, params: {...}}")
        self.dynamics: ControlAffineDynamics = make_system(sys_cfg["name"], sys_cfg.get("params") or {})
        n = self.dynamics.state_dim
        g = cfg.get("grid")
        if not isinstance(g, dict) or not all(k in g for k in ("lo", "hi", "shape")):
            raise ValueError("grid: give lo, hi and shape (one entry per state axis "
                             f"{list(self.dynamics.axis_names)})")
        periodic = [d in self.dynamics.periodic_axes for d in range(n)]
        self.grid = Grid(_number_list(g["lo"], "grid.lo", n), _number_list(g["hi"], "grid.hi", n),
                         _number_list(g["shape"], "grid.shape", n, integer=True), periodic)
        s = dict(cfg.get("solver") or {})
        self.solver_name = s.pop("name", "march")
        if self.solver_name not in SOLVERS:
            raise ValueError(f"solver.name: unknown solver {self.solver_name!r}; choose one of {sorted(SOLVERS)}")
        unknown = sorted(set(s) - _SETTING_NAMES)
        if unknown:
            raise ValueError(f"solver: unknown setting(s) {unknown}; known: {sorted(_SETTING_NAMES)}")
        self.settings = SolverSettings(**s)
        self.settings.validate()
        nom = dict(cfg.get("nominal") or {"type": "failure_margin"})
        if nom.get("type") not in NOMINAL_TYPES:
            raise ValueError(f"nominal.type: unknown {nom.get('type')!r}; choose one of {list(NOMINAL_TYPES)}")
        self.nominal = nom
        cert = dict(cfg.get("certificate") or {})
        self.certificate_eps = float(cert.get("eps") or self.settings.eps)
        self.certificate_below = float(cert.get("below") or self.settings.below)
        self.certificate_tol = float(cert.get("tol") if cert.get("tol") is not None else self.settings.tol)

    @classmethod
    def from_dict(cls, config: dict) -> "RefineProblem":
        return cls(config)

    @classmethod
    def from_file(cls, path: str) -> "RefineProblem":
        return cls(load_config(path))

    def with_overrides(self, solver: str | None = None, scheme: str | None = None,
                       grid_shape=None, eps: float | None = None, **settings) -> "RefineProblem":
        """A copy with some fields replaced (None / empty / 0 keeps the configured value)."""
        cfg = copy.deepcopy(self.config)
        cfg.setdefault("solver", {})
        if solver:
            cfg["solver"]["name"] = solver
        if scheme:
            cfg["solver"]["scheme"] = scheme
        if eps:
            cfg["solver"]["eps"] = float(eps)
        for key, value in settings.items():
            if value is not None:
                cfg["solver"][key] = value
        if grid_shape is not None and len(grid_shape):
            cfg["grid"] = dict(cfg["grid"], shape=[int(v) for v in grid_shape])
        return RefineProblem(cfg)

    # ---- inputs ---------------------------------------------------------
    def initial_values(self) -> np.ndarray:
        """V_0 = l(x) from the nominal CBF source, on the grid."""
        kind = self.nominal["type"]
        x = self.grid.mesh()
        if kind == "failure_margin":
            fm = getattr(self.dynamics, "failure_margin", None)
            if fm is None:
                raise ValueError(f"nominal.type: system '{self.dynamics.name}' has no failure_margin(); "
                                 "use nominal.type: boxes or grid_file")
            return np.asarray(fm(x), dtype=np.float64)
        if kind == "boxes":
            boxes = self.nominal.get("boxes")
            if not isinstance(boxes, list) or not boxes:
                raise ValueError("nominal.boxes: give a list of failure boxes {lo: [...], hi: [...]}")
            failure = np.zeros(self.grid.shape, dtype=bool)
            n = self.grid.ndim
            for i, b in enumerate(boxes):
                lo = _number_list(b.get("lo"), f"nominal.boxes[{i}].lo", n)
                hi = _number_list(b.get("hi"), f"nominal.boxes[{i}].hi", n)
                inside = np.ones(self.grid.shape, dtype=bool)
                for d in range(n):
                    inside &= (x[d] >= lo[d]) & (x[d] <= hi[d])
                failure |= inside
            return signed_distance(self.grid, ~failure)
        if kind == "mlp":
            return self._mlp_initial_values()
        path = self.nominal.get("path")
        if not path:
            raise ValueError("nominal.path: give the .npz value-grid file for nominal.type grid_file")
        vg = ValueGrid.load(path)
        if vg.grid.shape != self.grid.shape:
            raise ValueError(f"nominal.path: {path} has shape {vg.grid.shape}, grid.shape is "
                             f"{self.grid.shape}; make them match")
        return vg.values.copy()

    def _mlp_initial_values(self) -> np.ndarray:
        """Thesis 5.2.1: L = {h < 0} (joined with the system's own failure set, so a network that
        is positive somewhere in the failure set cannot put those cells in the kernel), values
        re-initialised to the signed distance to L."""
        from .neural.source import mlp_values_on_grid

        path = self.nominal.get("path")
        if not path:
            raise ValueError("nominal.path: give the MLP .npz for nominal.type mlp")
        inside = mlp_values_on_grid(self.grid, self.resolve_path(path)) >= 0
        fm = getattr(self.dynamics, "failure_margin", None)
        if fm is not None:
            inside &= np.asarray(fm(self.grid.mesh())) >= 0
        if inside.all() or not inside.any():
            raise ValueError(f"nominal.path: {path}: h >= 0 on {'every' if inside.all() else 'no'} safe grid cell, "
                             "so there is no boundary; check the network and grid.lo/hi")
        return signed_distance(self.grid, inside)

    @staticmethod
    def resolve_path(path: str) -> str:
        """A relative nominal path is looked up as given, then next to the shipped configs."""
        import os
        import sys

        if os.path.exists(path) or os.path.isabs(path):
            return path
        here = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "config")
        for base in (here, os.path.join(sys.prefix, "share", "march_ros", "config")):
            cand = os.path.normpath(os.path.join(base, path))
            if os.path.exists(cand):
                return cand
        return path

    def problem_hash(self) -> str:
        """sha256 of everything that determines the result (file sources by checksum)."""
        nominal = dict(self.nominal)
        if nominal["type"] in ("grid_file", "mlp") and nominal.get("path"):
            import hashlib as _h

            with open(self.resolve_path(nominal["path"]), "rb") as fh:
                nominal["file_sha256"] = _h.sha256(fh.read()).hexdigest()
            nominal.pop("path")
        desc = {"system": self.dynamics.name, "params": self.dynamics.params, "grid": self.grid.to_dict(),
                "nominal": nominal, "solver": self.solver_name, "settings": self.settings.to_dict(),
                "certificate": [self.certificate_eps, self.certificate_below, self.certificate_tol]}
        return hashlib.sha256(json.dumps(desc, sort_keys=True, default=str).encode()).hexdigest()[:16]

    # ---- solving --------------------------------------------------------
    def solve(self, progress=None, show_progress: bool = False, certified=None) -> RefineResult:
        """Run the configured solver from :meth:`initial_values` and attach the certificate."""
        solver = make_solver(self.solver_name, self.grid, self.dynamics, self.settings,
                             progress=progress, show_progress=show_progress)
        v0 = self.initial_values()
        result = solver.run(v0, certified) if self.solver_name == "march" else solver.run(v0)
        result.certificate = certify(self.grid, self.dynamics, result.values, self.settings.scheme,
                                     self.certificate_eps, self.certificate_tol, self.settings.boundary,
                                     exclude=certified,
                                     below=max(self.certificate_below, result.settings.get("band_floor", 0.0)),
                                     dissipation=self.settings.dissipation,
                                     outside_cells=self.settings.outside_cells)
        return result

    def value_grid(self, result: RefineResult) -> ValueGrid:
        """Package a result with this problem's hash for saving / publishing."""
        return ValueGrid.from_result(result, self.dynamics, {"problem_hash": self.problem_hash(),
                                                             "certified": bool(result.certificate
                                                                               and result.certificate.passed)})
