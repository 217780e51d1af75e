"""Neural CBF candidates: numpy MLP barrier, grid source, leakiness report, certification of band cells.

Numerical core only (no ROS imports). Training lives in scripts/train_neural_cbf.py
(a separate torch venv, see requirements-train.txt); at run time the network is
plain numpy arrays. One module, one job:

* ``mlp``: the barrier network ``h`` (value and input gradient);
* ``source``: ``h`` on a grid and ``V_0`` = signed distance to ``{h < 0}``;
* ``leakiness``: the CBF condition at points and the leaky share near ``h = 0``;
* ``intervals``: interval arithmetic (products, sin/cos, tanh derivatives);
* ``bound_propagation``: intervals of ``h``, ``grad h``, ``Hess h`` over boxes (IBP);
* ``quadcopter_intervals``: the quadcopter's ``f + g u`` over boxes;
* ``condition_bound``: a lower bound of the CBF condition over boxes
  (``condition_bound_numba``: the same bound compiled, box by box);
* ``band_certification``: Algorithm 1 step 2, branch and bound over band cells.

Imports are lazy so ``march_ros.neural.mlp`` needs numpy only.
"""
from importlib import import_module

_EXPORTS = {"MLP": "mlp",
            "mlp_initial_values": "source", "mlp_values_on_grid": "source",
            "barrier_condition": "leakiness", "leakiness": "leakiness",
            "interval_sin": "intervals", "interval_cos": "intervals",
            "ibp_value_gradient": "bound_propagation",
            "quadcopter_interval_terms": "quadcopter_intervals",
            "cell_condition_lower_bound": "condition_bound",
            "certify_band": "band_certification", "certify_for_problem": "band_certification"}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'march_ros.neural' has no attribute {name!r}")
