"""CBF-QP safety filter core (no ROS imports): value-function queries, the QP and the filter logic."""
from .qp import SLACK_TOL, CachedOsqpQp, FilterSolution, cbf_qp_filter
from .safety_filter import (FAULT_REASONS, MAX_CERTIFICATE_TOL, NORMAL_REASONS, Decision, FilterConfig,
                            SafetyFilter, hold_time_for)
from .value_function import ValueFunction, gradient_grids

__all__ = ["ValueFunction", "gradient_grids", "cbf_qp_filter", "CachedOsqpQp", "FilterSolution", "SLACK_TOL",
           "SafetyFilter", "FilterConfig", "Decision", "FAULT_REASONS", "NORMAL_REASONS", "MAX_CERTIFICATE_TOL",
           "hold_time_for"]
