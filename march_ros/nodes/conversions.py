"""Conversions between core objects and march_ros messages."""
from __future__ import annotations

import array
import json

import numpy as np

from march_ros.certificate import certificate_settings
from march_ros.grid import Grid
from march_ros.msg import ValueGrid as ValueGridMsg
from march_ros.value_grid import ValueGrid

__all__ = ["value_grid_to_msg", "msg_to_value_grid"]


def value_grid_to_msg(vg: ValueGrid, stamp=None, frame_id: str = "") -> ValueGridMsg:
    """Build a ValueGrid message carrying everything a consumer needs."""
    m = ValueGridMsg()
    if stamp is not None:
        m.header.stamp = stamp
    m.header.frame_id = frame_id
    g = vg.grid
    m.system = vg.system
    m.system_params_json = json.dumps(vg.system_params, sort_keys=True)
    m.axis_names = list(vg.axis_names)
    m.axis_units = list(vg.axis_units)
    m.lo = [float(v) for v in g.lo]
    m.hi = [float(v) for v in g.hi]
    m.shape = [int(n) for n in g.shape]
    m.periodic = [bool(p) for p in g.periodic]
    m.data_order = "C"
    m.values = array.array("d", np.ascontiguousarray(vg.values, dtype=np.float64).tobytes())
    m.control_lo = [float(v) for v in vg.control_lo]
    m.control_hi = [float(v) for v in vg.control_hi]
    box = vg.disturbance_box()
    if box is not None:
        m.disturbance_lo, m.disturbance_hi = box
    meta = vg.meta
    cert = meta.get("certificate") or {}
    m.kernel_cells = int(vg.kernel_cells)
    m.certificate_leaky_cells = int(cert.get("leaky_cells", meta.get("leaky_cells", 0)) or 0)
    m.certified = bool(meta.get("certified", cert.get("leaky_cells", 1) == 0))
    m.certificate_json = json.dumps(certificate_settings(meta))
    m.problem_hash = str(meta.get("problem_hash", ""))
    m.solver = str(meta.get("solver", ""))
    m.scheme = str(meta.get("scheme", ""))
    m.iterations = int(meta.get("iterations", 0))
    m.hamiltonians = int(meta.get("hamiltonians", 0))
    m.wall_time = float(meta.get("wall_time", 0.0))
    m.stop_reason = str(meta.get("stop_reason", ""))
    return m


def msg_to_value_grid(m: ValueGridMsg) -> ValueGrid:
    """Rebuild and validate a ValueGrid from a message; ValueError names the bad field."""
    n = len(m.shape)
    for name in ("lo", "hi", "periodic"):
        if len(getattr(m, name)) != n:
            raise ValueError(f"ValueGrid.{name}: has {len(getattr(m, name))} entries, shape has {n}")
    if m.data_order not in ("C", ""):
        raise ValueError(f"ValueGrid.data_order: only 'C' is supported, got {m.data_order!r}")
    values = np.frombuffer(memoryview(m.values), dtype=np.float64) if len(m.values) else np.zeros(0)
    expected = int(np.prod([int(s) for s in m.shape])) if n else 0
    if values.size != expected or expected == 0:
        raise ValueError(f"ValueGrid.values: has {values.size} entries, prod(shape) = {expected}")
    if not np.all(np.isfinite(values)):
        raise ValueError("ValueGrid.values: contains NaN/Inf")
    grid = Grid(list(m.lo), list(m.hi), [int(s) for s in m.shape], [bool(p) for p in m.periodic])
    try:
        params = json.loads(m.system_params_json) if m.system_params_json else {}
    except json.JSONDecodeError as exc:
        raise ValueError(f"ValueGrid.system_params_json: not JSON ({exc})") from None
    meta = {"problem_hash": m.problem_hash, "solver": m.solver, "scheme": m.scheme,
            "iterations": int(m.iterations), "hamiltonians": int(m.hamiltonians),
            "wall_time": float(m.wall_time), "stop_reason": m.stop_reason, "certified": bool(m.certified),
            "certificate": {"leaky_cells": int(m.certificate_leaky_cells)}}
    if m.certificate_json:  # how to recompute the certificate (only the known keys are taken)
        try:
            cs = json.loads(m.certificate_json)
        except ValueError as exc:
            raise ValueError(f"ValueGrid.certificate_json: not JSON ({exc})") from None
        if not isinstance(cs, dict):
            raise ValueError("ValueGrid.certificate_json: must be a JSON object")
        meta["certificate"].update({k: cs[k] for k in ("eps", "below", "tol", "outside_cells") if k in cs})
        meta["settings"] = {k: cs[k] for k in ("dissipation", "boundary") if k in cs}
    dlo, dhi = (np.array(getattr(m, f"disturbance_{k}"), dtype=float) for k in ("lo", "hi"))
    if dlo.size != dhi.size:
        raise ValueError(f"ValueGrid.disturbance_lo/disturbance_hi: have {dlo.size}/{dhi.size} entries; give "
                         "both with one entry per disturbance input, or leave both empty")
    if not (np.all(np.isfinite(dlo)) and np.all(np.isfinite(dhi)) and np.all(dlo <= dhi)):
        raise ValueError(f"ValueGrid.disturbance_lo/disturbance_hi: need finite bounds with lo <= hi, got "
                         f"{dlo.tolist()} / {dhi.tolist()}")
    disturbance = {} if dlo.size == 0 else {"disturbance_lo": dlo, "disturbance_hi": dhi}
    return ValueGrid(grid=grid, values=values.reshape(grid.shape).copy(), system=m.system,
                     system_params=params, axis_names=list(m.axis_names), axis_units=list(m.axis_units),
                     control_lo=np.array(m.control_lo, dtype=float), control_hi=np.array(m.control_hi, dtype=float),
                     meta=meta, **disturbance)
