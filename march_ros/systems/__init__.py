"""Built-in systems and the loader for user systems ('module:Class')."""
from __future__ import annotations

import importlib

import numpy as np

from ..dynamics import ControlAffineDynamics
from .cruise import Cruise, cruise_exact_kernel
from .double_integrator import DoubleIntegrator, double_integrator_exact_kernel
from .double_integrator_unstable import DoubleIntegratorUnstable, double_integrator_unstable_exact_kernel
from .planar_quadrotor import PlanarQuadrotor
from .quadcopter import Quadcopter
from .rotating_drift import RotatingDrift, rotating_drift_exact_kernel
from .unicycle import Unicycle

__all__ = ["Cruise", "Quadcopter", "PlanarQuadrotor", "DoubleIntegrator", "DoubleIntegratorUnstable", "RotatingDrift", "Unicycle",
           "cruise_exact_kernel", "double_integrator_exact_kernel", "double_integrator_unstable_exact_kernel",
           "rotating_drift_exact_kernel", "exact_kernel", "make_system", "system_spec", "disturbance_of",
           "BUILTIN_SYSTEMS"]

BUILTIN_SYSTEMS = {"cruise": Cruise, "quadcopter": Quadcopter, "double_integrator": DoubleIntegrator,
                   "double_integrator_unstable": DoubleIntegratorUnstable, "rotating_drift": RotatingDrift,
                   "unicycle": Unicycle, "planar_quadrotor": PlanarQuadrotor}

_EXACT_KERNELS = {"cruise": cruise_exact_kernel, "double_integrator": double_integrator_exact_kernel,
                  "double_integrator_unstable": double_integrator_unstable_exact_kernel,
                  "rotating_drift": rotating_drift_exact_kernel}


def exact_kernel(system: ControlAffineDynamics, mesh) -> "np.ndarray | None":
    """The exact viability kernel of a built-in system with one on the mesh's points, else None."""
    fn = _EXACT_KERNELS.get(system.name)
    return None if fn is None or not isinstance(system, BUILTIN_SYSTEMS[system.name]) else fn(system, *mesh)


DISTURBANCE_KEYS = ("lo", "hi")


def system_spec(dynamics: ControlAffineDynamics) -> str:
    """What :func:`make_system` rebuilds ``dynamics`` from: the built-in name or ``'module:Class'``.

    The spec a system was made from is kept (so ``pkg:Class`` stays ``pkg:Class``
    when the class is defined in a submodule); otherwise the built-in name of its
    class, else ``'<class module>:<class qualname>'``. The class's ``name``
    attribute (its display name) plays no part.
    """
    spec = dynamics.__dict__.get("_system_spec")
    if spec:
        return spec
    cls = type(dynamics)
    for name, builtin in BUILTIN_SYSTEMS.items():
        if cls is builtin:
            return name
    return f"{cls.__module__}:{cls.__qualname__}"


def _disturbance_bounds(disturbance, label: str):
    if not isinstance(disturbance, dict):
        raise ValueError(f"system.disturbance: give {{lo: [...], hi: [...]}} for system '{label}', "
                         f"got {disturbance!r}")
    unknown = sorted(set(disturbance) - set(DISTURBANCE_KEYS))
    if unknown:
        raise ValueError(f"system.disturbance: unknown key(s) {unknown}; known: {list(DISTURBANCE_KEYS)}")
    missing = [k for k in DISTURBANCE_KEYS if disturbance.get(k) is None]
    if missing:
        raise ValueError(f"system.disturbance.{missing[0]}: required (one entry per disturbance input)")
    return disturbance["lo"], disturbance["hi"]


def make_system(name: str, params: dict | None = None, disturbance: dict | None = None) -> ControlAffineDynamics:
    """Build a system by built-in name or ``'package.module:ClassName'``.

    ``disturbance`` (``{lo: [...], hi: [...]}``) replaces the disturbance box the
    class declares. Raises ValueError naming the field and the fix for an unknown
    system, bad parameters or bounds; an exception raised by a user system's
    constructor becomes a ValueError naming the system.
    """
    if params is not None and not isinstance(params, dict):
        raise ValueError(f"system.params: must be a mapping of parameter names to values, got {params!r}")
    params = dict(params or {})
    if not isinstance(name, str) or not name:
        raise ValueError("system: give a built-in name "
                         f"({', '.join(BUILTIN_SYSTEMS)}) or 'module:Class'")
    if name in BUILTIN_SYSTEMS:
        cls = BUILTIN_SYSTEMS[name]
    else:
        if ":" not in name:
            raise ValueError(f"system: unknown system '{name}'; use one of "
                             f"{sorted(BUILTIN_SYSTEMS)} or 'module:Class' for your own")
        module_name, _, cls_name = name.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            raise ValueError(f"system: cannot import module '{module_name}' ({exc})") from None
        except Exception as exc:  # the user's module failed while importing
            raise ValueError(f"system '{name}': importing module '{module_name}' raised "
                             f"{type(exc).__name__}: {exc}") from None
        cls = getattr(module, cls_name, None)
        if not (isinstance(cls, type) and issubclass(cls, ControlAffineDynamics)):
            raise ValueError(f"system: '{name}' is not a ControlAffineDynamics subclass")
    try:
        dynamics = cls(**params)
    except ValueError as exc:  # the class's validate(): named by the spec, not the display name
        message, display = str(exc), f"system '{getattr(cls, 'name', '')}'"
        if message.startswith(display):
            message = f"system '{name}'" + message[len(display):]
        elif not message.startswith("system"):
            message = f"system '{name}': {message}"
        raise ValueError(message) from None
    except Exception as exc:
        raise ValueError(f"system '{name}': constructor raised {type(exc).__name__}: {exc}") from None
    dynamics.__dict__["_system_spec"] = name
    if disturbance is not None:
        lo, hi = _disturbance_bounds(disturbance, name)
        try:
            dynamics.set_disturbance_bounds(lo, hi, label=name)
        except ValueError:
            raise
        except Exception as exc:  # the class's declared bounds (user code) raised
            raise ValueError(f"system '{name}': disturbance bounds raised {type(exc).__name__}: {exc}") from None
    return dynamics


def disturbance_of(dynamics: ControlAffineDynamics) -> dict | None:
    """The ``{lo, hi}`` box of a system with a disturbance input (lists), else None."""
    lo = np.atleast_1d(np.asarray(dynamics.disturbance_lo, dtype=float))
    if lo.size == 0:
        return None
    return {"lo": lo.tolist(), "hi": np.atleast_1d(np.asarray(dynamics.disturbance_hi, dtype=float)).tolist()}
