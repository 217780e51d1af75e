"""Built-in systems and the loader for user systems ('module:Class')."""
from __future__ import annotations

import importlib

from ..dynamics import ControlAffineDynamics
from .cruise import Cruise, cruise_exact_kernel
from .double_integrator import DoubleIntegrator, double_integrator_exact_kernel
from .double_integrator_unstable import DoubleIntegratorUnstable, double_integrator_unstable_exact_kernel
from .quadcopter import Quadcopter
from .rotating_drift import RotatingDrift, rotating_drift_exact_kernel

__all__ = ["Cruise", "Quadcopter", "DoubleIntegrator", "DoubleIntegratorUnstable", "RotatingDrift",
           "cruise_exact_kernel", "double_integrator_exact_kernel", "double_integrator_unstable_exact_kernel",
           "rotating_drift_exact_kernel", "exact_kernel", "make_system", "BUILTIN_SYSTEMS"]

BUILTIN_SYSTEMS = {"cruise": Cruise, "quadcopter": Quadcopter, "double_integrator": DoubleIntegrator,
                   "double_integrator_unstable": DoubleIntegratorUnstable, "rotating_drift": RotatingDrift}

_EXACT_KERNELS = {"cruise": cruise_exact_kernel, "double_integrator": double_integrator_exact_kernel,
                  "double_integrator_unstable": double_integrator_unstable_exact_kernel,
                  "rotating_drift": rotating_drift_exact_kernel}


def exact_kernel(system: ControlAffineDynamics, mesh) -> "np.ndarray | None":
    """The exact viability kernel of a built-in system with one on the mesh's points, else None."""
    fn = _EXACT_KERNELS.get(system.name)
    return None if fn is None or not isinstance(system, BUILTIN_SYSTEMS[system.name]) else fn(system, *mesh)


def make_system(name: str, params: dict | None = None) -> ControlAffineDynamics:
    """Build a system by built-in name or ``'package.module:ClassName'``.

    Raises ValueError naming the field and the fix for an unknown system.
    """
    params = dict(params or {})
    if not isinstance(name, str) or not name:
        raise ValueError("system: give a built-in name "
                         f"({', '.join(BUILTIN_SYSTEMS)}) or 'module:Class'")
    if name in BUILTIN_SYSTEMS:
        return BUILTIN_SYSTEMS[name](**params)
    if ":" not in name:
        raise ValueError(f"system: unknown system '{name}'; use one of "
                         f"{sorted(BUILTIN_SYSTEMS)} or 'module:Class' for your own")
    module_name, _, cls_name = name.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"system: cannot import module '{module_name}' ({exc})") from None
    cls = getattr(module, cls_name, None)
    if not (isinstance(cls, type) and issubclass(cls, ControlAffineDynamics)):
        raise ValueError(f"system: '{name}' is not a ControlAffineDynamics subclass")
    return cls(**params)
