"""User systems for the input-validation tests, loaded as ``user_systems:Class``.

``DisturbedIntegrator`` is a working system with a disturbance; the others
each get one thing wrong (a shape, a NaN, an exception, a bound).
"""
import numpy as np

from march_ros.dynamics import ControlAffineDynamics


class DisturbedIntegrator(ControlAffineDynamics):
    """``x' = v``, ``v' = u + d``, ``|u| <= u_max``, ``d`` in ``[-0.2, 0.2]``; keep ``|x| <= 1``."""

    name = "disturbed double integrator"  # a display name make_system cannot build from
    axis_names = ("x", "v")
    axis_units = ("m", "m/s")
    control_names = ("u",)
    default_params = {"u_max": 1.0}
    disturbance_lo = np.array([-0.2])
    disturbance_hi = np.array([0.2])

    @property
    def control_lo(self):
        return np.array([-self.params["u_max"]])

    @property
    def control_hi(self):
        return np.array([self.params["u_max"]])

    def f(self, x):
        return [x[1], 0.0 * x[1]]

    def g(self, x):
        return [[0.0], [1.0]]

    def k(self, x):
        return [[0.0], [1.0]]

    def failure_margin(self, x):
        return np.minimum(x[0] + 1.0, 1.0 - x[0])


class FewRowsF(DisturbedIntegrator):
    def f(self, x):
        return [x[1]]


class WideG(DisturbedIntegrator):
    def g(self, x):
        return [[0.0, 0.0], [1.0, 0.0]]


class NarrowK(DisturbedIntegrator):
    def k(self, x):
        return [[], [1.0]]


class ShortEntryF(DisturbedIntegrator):
    def f(self, x):
        return [x[1][:-1], 0.0]


class NaNCornerF(DisturbedIntegrator):
    """f is NaN only at the corner x = 1.5, v = 2 (the last cell of the tests' grid)."""

    def f(self, x):
        xx, v = x
        return [v, np.where((xx > 1.45) & (v > 1.9), np.nan, 0.0)]


class RaisingF(DisturbedIntegrator):
    def f(self, x):
        raise TypeError("f() needs the speed limit")


class RaisingConstructor(DisturbedIntegrator):
    def __init__(self, **params):
        raise RuntimeError("calibration file missing")


class RaisingMargin(DisturbedIntegrator):
    def failure_margin(self, x):
        raise ZeroDivisionError("division by zero")


class NaNMargin(DisturbedIntegrator):
    def failure_margin(self, x):
        return np.where(x[0] > 0.5, np.nan, super().failure_margin(x))


class InfiniteControl(DisturbedIntegrator):
    @property
    def control_hi(self):
        return np.array([np.inf])


class NoDeclaredBounds(DisturbedIntegrator):
    """Has k but declares no disturbance bounds: the problem file gives them."""

    disturbance_lo = np.zeros(0)
    disturbance_hi = np.zeros(0)


class CornerDrift(ControlAffineDynamics):
    """``x' = 1 + u``, ``y' = -1 + u``, ``|u| <= 2``; no failure set. At the corner ``x = hi, y = lo``
    staying in the grid needs ``u <= -1`` and ``u >= 1`` at once; every other edge cell has a control
    that keeps it in (the corner check of ``certificate.edge_exits``)."""

    name = "corner drift"
    axis_names = ("x", "y")
    axis_units = ("m", "m")
    control_names = ("u",)
    control_lo = np.array([-2.0])
    control_hi = np.array([2.0])

    def f(self, x):
        return [1.0 + 0.0 * x[0], -1.0 + 0.0 * x[0]]

    def g(self, x):
        return [[1.0], [1.0]]


class ConstantDrift(ControlAffineDynamics):
    """Constant ``f``, ``g`` (set per instance as ``F`` (3,) and ``G`` (3, 2)), two controls in [-1, 1]^2,
    three axes (random systems for the edge checks against one linear programme per cell)."""

    name = "constant drift"
    axis_names = ("a", "b", "c")
    control_names = ("u", "w")
    control_lo = np.array([-1.0, -1.0])
    control_hi = np.array([1.0, 1.0])

    def f(self, x):
        return [self.F[i] + 0.0 * x[0] for i in range(3)]

    def g(self, x):
        return [[self.G[i][j] + 0.0 * x[0] for j in range(2)] for i in range(3)]
