"""march_ros: certified control barrier functions by HJ Boundary March, and a CBF-QP filter.

The numerical core (this package's top-level modules, ``systems`` and
``solvers``) has no ROS imports. ROS nodes live in ``march_ros.nodes``; the
generated interfaces are ``march_ros.msg``, ``march_ros.srv`` and
``march_ros.action`` (found through the installed copy of the package).
The public API below is imported lazily, so ``import march_ros.msg`` in a node
does not pay for scipy and numba.
"""
from importlib import import_module
from pkgutil import extend_path

__path__ = extend_path(__path__, __name__)

#: the package version; package.xml holds the same string (`make lint` checks it)
__version__ = "0.1.0"

_EXPORTS = {
    "Grid": "grid", "signed_distance": "grid",
    "ControlAffineDynamics": "dynamics",
    "Cruise": "systems", "Quadcopter": "systems", "make_system": "systems", "cruise_exact_kernel": "systems",
    "SCHEMES": "finite_differences", "get_scheme": "finite_differences",
    "HamiltonianEvaluator": "hamiltonian",
    "SolverSettings": "solvers", "BoundaryMarch": "solvers", "GlobalReachability": "solvers",
    "LocalReachability": "solvers", "make_solver": "solvers",
    "certify": "certificate",
    "Certificate": "result", "IterationStats": "result", "RefineResult": "result",
    "RefineProblem": "problem", "ValueGrid": "value_grid",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'march_ros' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + __all__)
