"""Neural CBF candidates: numpy MLP barrier, grid source, leakiness report, certification oracle.

Numerical core only (no ROS imports). Training lives in scripts/train_neural_cbf.py
(a separate torch venv, see requirements-train.txt); at run time the network is
plain numpy arrays. Imports are lazy so ``march_ros.neural.mlp`` needs numpy only.
"""
from importlib import import_module

_EXPORTS = {"MLP": "mlp", "barrier_condition": "leakiness", "leakiness": "leakiness",
            "certify_band": "oracle", "cell_condition_lower_bound": "oracle",
            "ibp_value_gradient": "oracle", "mlp_initial_values": "source"}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'march_ros.neural' has no attribute {name!r}")
