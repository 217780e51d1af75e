"""A refined value grid as a file: atomic, checksummed ``.npz`` (``allow_pickle=False``).

Keys: ``values``, ``lo``, ``hi``, ``shape``, ``periodic``, ``axis_0`` ...
(coordinates of each axis), ``axis_names``, ``axis_units``, ``system`` (what
:func:`~march_ros.systems.make_system` rebuilds it from: the built-in name or
the import path ``module:Class`` of a user system), ``system_name`` (the class's
display ``name``), ``system_params_json``, ``control_lo``, ``control_hi``,
``disturbance_lo``, ``disturbance_hi`` (the disturbance box the result was
computed with; empty without a disturbance), ``meta_json`` (solver, scheme,
stop reason, kernel cells, certificate, problem hash, ...), per-iteration stats
``stats_<field>`` and ``checksum`` (sha256 of everything else), so a consumer
needs nothing but the file (:meth:`ValueGrid.rebuild_system`). Files written
before ``system_name`` and the disturbance keys load with ``system_name`` ""
and the disturbance None (the class's own bounds).
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass, field

import numpy as np

from .grid import Grid

__all__ = ["ValueGrid", "STAT_FIELDS", "remove_stale_temps"]

STAT_FIELDS = ("iteration", "active_cells", "leaky_cells", "hamiltonians", "kernel_cells", "dt", "wall_time", "check",
               "precision")


def _checksum(arrays: dict) -> str:
    h = hashlib.sha256()
    for key in sorted(arrays):
        if key == "checksum":
            continue
        a = np.ascontiguousarray(arrays[key])
        h.update(key.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temps(folder: str) -> list:
    """Delete ``.tmp-<pid>-*.npz`` left by a :meth:`ValueGrid.save` whose process is gone (killed mid-save).

    Temp files of running processes are kept (they may be writing); files of the older naming
    (``.tmp-*.npz`` without a pid) are removed when older than an hour. Returns the removed paths.
    """
    import glob
    import re
    import time

    removed = []
    for path in glob.glob(os.path.join(folder, ".tmp-*.npz")):
        m = re.match(r"\.tmp-(\d+)-", os.path.basename(path))
        try:
            stale = (not _pid_alive(int(m.group(1)))) if m else (time.time() - os.path.getmtime(path) > 3600)
            if stale:
                os.unlink(path)
                removed.append(path)
        except OSError:
            continue
    return removed


@dataclass
class ValueGrid:
    """Values on a grid plus everything needed to use them as a CBF."""

    grid: Grid
    values: np.ndarray
    system: str
    system_params: dict
    axis_names: list
    axis_units: list
    control_lo: np.ndarray
    control_hi: np.ndarray
    meta: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    #: the class's display name (``system`` is the spec that rebuilds it)
    system_name: str = ""
    #: disturbance box of the result (empty: no disturbance; None: not recorded, the class's bounds)
    disturbance_lo: np.ndarray | None = None
    disturbance_hi: np.ndarray | None = None

    def __post_init__(self):
        self.values = np.asarray(self.values, dtype=np.float64)
        if self.values.shape != self.grid.shape:
            raise ValueError(f"values: shape {self.values.shape} does not match grid shape {self.grid.shape}")
        self.control_lo = np.atleast_1d(np.asarray(self.control_lo, dtype=float))
        self.control_hi = np.atleast_1d(np.asarray(self.control_hi, dtype=float))
        if (self.disturbance_lo is None) != (self.disturbance_hi is None):
            raise ValueError("disturbance_lo/disturbance_hi: give both or neither")
        if self.disturbance_lo is not None:
            self.disturbance_lo = np.atleast_1d(np.asarray(self.disturbance_lo, dtype=float))
            self.disturbance_hi = np.atleast_1d(np.asarray(self.disturbance_hi, dtype=float))
            if self.disturbance_lo.shape != self.disturbance_hi.shape or self.disturbance_lo.ndim != 1:
                raise ValueError(f"disturbance_lo/disturbance_hi: need two 1-D arrays of one length, got "
                                 f"{self.disturbance_lo.shape} and {self.disturbance_hi.shape}")

    @classmethod
    def from_result(cls, result, dynamics, meta: dict | None = None) -> "ValueGrid":
        """Wrap a :class:`~march_ros.result.RefineResult` for saving or publishing."""
        m = dict(result.summary())
        m.update(meta or {})
        from .systems import system_spec

        stats = {f: np.array([getattr(s, f) for s in result.iterations]) for f in STAT_FIELDS}
        return cls(grid=result.grid, values=result.values, system=system_spec(dynamics),
                   system_params=dict(dynamics.params), axis_names=list(dynamics.axis_names),
                   axis_units=list(dynamics.axis_units), control_lo=dynamics.control_lo,
                   control_hi=dynamics.control_hi, meta=m, stats=stats, system_name=str(dynamics.name),
                   disturbance_lo=dynamics.disturbance_lo, disturbance_hi=dynamics.disturbance_hi)

    def disturbance_box(self) -> list | None:
        """``[lo, hi]`` (lists of floats) of the recorded disturbance box; None when none is recorded."""
        if self.disturbance_lo is None:
            return None
        return [self.disturbance_lo.tolist(), self.disturbance_hi.tolist()]

    def rebuild_system(self):
        """The system this grid was computed for, from what the file records (spec, parameters,
        disturbance box); ValueError when it cannot be imported or built."""
        from .systems import make_system

        disturbance = None
        if self.disturbance_lo is not None and self.disturbance_lo.size:
            disturbance = {"lo": self.disturbance_lo.tolist(), "hi": self.disturbance_hi.tolist()}
        return make_system(self.system, self.system_params, disturbance=disturbance)

    @property
    def kernel_cells(self) -> int:
        return int(np.count_nonzero(self.values >= 0))

    def to_arrays(self) -> dict:
        g = self.grid
        arrays = {"values": self.values, "lo": np.array(g.lo), "hi": np.array(g.hi),
                  "shape": np.array(g.shape, dtype=np.int64), "periodic": np.array(g.periodic, dtype=bool),
                  "axis_names": np.array(self.axis_names, dtype=str),
                  "axis_units": np.array(self.axis_units, dtype=str), "system": np.array(self.system),
                  "system_params_json": np.array(json.dumps(self.system_params, sort_keys=True)),
                  "control_lo": self.control_lo, "control_hi": self.control_hi,
                  "system_name": np.array(self.system_name),
                  "meta_json": np.array(json.dumps(self.meta, sort_keys=True, default=float))}
        if self.disturbance_lo is not None:
            arrays["disturbance_lo"] = self.disturbance_lo
            arrays["disturbance_hi"] = self.disturbance_hi
        for d, ax in enumerate(g.axes):
            arrays[f"axis_{d}"] = ax
        for key, col in self.stats.items():
            arrays[f"stats_{key}"] = np.asarray(col)
        arrays["checksum"] = np.array(_checksum(arrays))
        return arrays

    def save(self, path: str) -> str:
        """Write atomically (temp file in the same folder, fsync, rename). Returns the path."""
        path = os.path.abspath(path)
        folder = os.path.dirname(path)
        os.makedirs(folder, exist_ok=True)
        remove_stale_temps(folder)
        fd, tmp = tempfile.mkstemp(prefix=f".tmp-{os.getpid()}-", suffix=".npz", dir=folder)
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, **self.to_arrays())
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        return path

    @classmethod
    def load(cls, path: str) -> "ValueGrid":
        """Read and verify a file written by :meth:`save`; ValueError says what is wrong."""
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise
        except Exception as exc:  # zip / format errors
            raise ValueError(f"{path}: not a readable value-grid file ({exc})") from None
        missing = [k for k in ("values", "lo", "hi", "periodic", "checksum") if k not in arrays]
        if missing:
            raise ValueError(f"{path}: missing keys {missing}; write it with ValueGrid.save or `march refine`")
        if str(arrays["checksum"]) != _checksum(arrays):
            raise ValueError(f"{path}: checksum mismatch, the file is corrupt or was edited; refine again")
        try:
            return cls._from_arrays(arrays)
        except (TypeError, KeyError, IndexError, ValueError) as exc:  # a field of the wrong kind or shape
            raise ValueError(f"{path}: not a valid value grid file ({type(exc).__name__}: {exc}); refine again "
                             "or save it with ValueGrid.save") from None

    @classmethod
    def _from_arrays(cls, arrays: dict) -> "ValueGrid":
        values = arrays["values"]
        grid = Grid(arrays["lo"], arrays["hi"], values.shape, arrays["periodic"])
        stats = {k[len("stats_"):]: arrays[k] for k in arrays if k.startswith("stats_")}
        return cls(grid=grid, values=values, system=str(arrays.get("system", "")),
                   system_params=json.loads(str(arrays.get("system_params_json", "{}"))),
                   axis_names=[str(a) for a in arrays.get("axis_names", [])],
                   axis_units=[str(a) for a in arrays.get("axis_units", [])],
                   control_lo=arrays.get("control_lo", np.zeros(0)),
                   control_hi=arrays.get("control_hi", np.zeros(0)),
                   meta=json.loads(str(arrays.get("meta_json", "{}"))), stats=stats,
                   system_name=str(arrays.get("system_name", "")),
                   disturbance_lo=arrays.get("disturbance_lo"), disturbance_hi=arrays.get("disturbance_hi"))
