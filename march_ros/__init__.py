"""march_ros: HJ-reachability refinement of control barrier functions + CBF-QP safety filter."""
from pkgutil import extend_path
__path__ = extend_path(__path__, __name__)
