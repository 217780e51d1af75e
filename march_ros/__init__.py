"""march_ros: certified control barrier functions by HJ Boundary March, and a CBF-QP filter.

The numerical core (this package's top-level modules, ``systems`` and
``solvers``) has no ROS imports. ROS nodes live in ``march_ros.nodes``; the
generated interfaces are ``march_ros.msg``, ``march_ros.srv`` and
``march_ros.action`` (found through the installed copy of the package).
"""
from pkgutil import extend_path

__path__ = extend_path(__path__, __name__)

from .certificate import certify  # noqa: E402
from .dynamics import ControlAffineDynamics  # noqa: E402
from .finite_differences import SCHEMES, get_scheme  # noqa: E402
from .grid import Grid, signed_distance  # noqa: E402
from .hamiltonian import HamiltonianEvaluator  # noqa: E402
from .result import Certificate, IterationStats, RefineResult  # noqa: E402
from .solvers import (BoundaryMarch, GlobalReachability, LocalReachability, SolverSettings,  # noqa: E402
                      make_solver)
from .systems import Cruise, Quadcopter, cruise_exact_kernel, make_system  # noqa: E402

__all__ = ["Grid", "signed_distance", "ControlAffineDynamics", "Cruise", "Quadcopter", "make_system",
           "cruise_exact_kernel", "SCHEMES", "get_scheme", "HamiltonianEvaluator", "SolverSettings",
           "BoundaryMarch", "GlobalReachability", "LocalReachability", "make_solver", "certify",
           "Certificate", "IterationStats", "RefineResult"]
