"""CBF-QP safety filter core (no ROS imports): value-function queries and the filter logic."""
from .cbf_qp_filter import (FAULT_REASONS, Decision, FilterConfig, FilterSolution, SafetyFilter,  # noqa: F401
                            cbf_qp_filter)
from .value_function import ValueFunction, gradient_grids  # noqa: F401

__all__ = ["ValueFunction", "gradient_grids", "cbf_qp_filter", "FilterSolution", "SafetyFilter",
           "FilterConfig", "Decision", "FAULT_REASONS"]
