"""The three solvers, all on the one evaluation core."""
from .base import Cancelled, Solver, SolverSettings
from .global_solver import GlobalReachability
from .local import LocalReachability
from .march import BoundaryMarch

__all__ = ["Cancelled", "Solver", "SolverSettings", "GlobalReachability", "LocalReachability",
           "BoundaryMarch", "SOLVERS", "make_solver"]

SOLVERS = {"march": BoundaryMarch, "global": GlobalReachability, "local": LocalReachability}


def make_solver(name: str, grid, dynamics, settings=None, **kwargs) -> Solver:
    """Build a solver by name (march, global, local)."""
    try:
        cls = SOLVERS[name]
    except (KeyError, TypeError):
        raise ValueError(f"solver: unknown solver {name!r}; choose one of {sorted(SOLVERS)}") from None
    return cls(grid, dynamics, settings, **kwargs)
