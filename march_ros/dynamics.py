"""Control-affine dynamics ``x' = f(x) + g(x) u + k(x) d`` with box bounds.

States are passed as a list of coordinate arrays, one per axis (the layout the
evaluation core gathers); every method is vectorised over those arrays. A
system's ``f`` returns one array per axis, ``g`` an ``ndim x control_dim``
nested list and ``k`` an ``ndim x disturbance_dim`` nested list whose entries
are arrays or scalars (a scalar 0.0 is how a structural zero is written).

The disturbance ``d`` lies in the box ``disturbance_lo <= d <= disturbance_hi``
(one entry per column of ``k``); a system without a disturbance keeps the
defaults (no ``k`` columns, empty bounds). A system with ``k`` declares its
bounds as ``disturbance_lo`` / ``disturbance_hi`` (properties or class
attributes); a problem file replaces them per instance with
``system: {disturbance: {lo: [...], hi: [...]}}`` (see
:meth:`ControlAffineDynamics.set_disturbance_bounds`).

The Hamiltonian of viability (the control keeps the state safe, the
disturbance works against it) is ``H(x, p) = max_u min_d p . (f + g u + k d)``.
"""
from __future__ import annotations

import math

from typing import Sequence

import numpy as np

try:  # numba is a dependency, but the core still works without it
    import numba as nb
except ImportError:  # pragma: no cover
    nb = None

__all__ = ["ControlAffineDynamics", "jit_cell"]

Array = np.ndarray
States = Sequence[Array]

_BOUND_INDEX = {"disturbance_lo": 0, "disturbance_hi": 1}


def _overridable_bound(attr: str, declared):
    """A property returning the instance's disturbance bound override, else the declared one."""
    index = _BOUND_INDEX[attr]

    def get(self):
        override = self.__dict__.get("_disturbance_override")
        if override is not None:
            return override[index]
        return declared.fget(self) if isinstance(declared, property) else declared

    return property(get, doc=getattr(declared, "__doc__", None) if isinstance(declared, property) else None)


def jit_cell(fn):
    """``fn(x, p, f, g, k)`` compiled for the Hamiltonian kernel (None without numba): the
    :attr:`ControlAffineDynamics.cell_function` of a system. Not ``fastmath``: the kernel then gets
    the same ``f``, ``g``, ``k`` as the system's numpy methods, to the bit (``fastmath=False`` is
    explicit because a callee inherits the fastmath of a caller that sets it). Inlined into its
    caller (``inline="always"``): a call per cell would cost more than the dynamics."""
    return nb.njit(cache=True, fastmath=False, inline="always", error_model="numpy")(fn) if nb is not None else None


class ControlAffineDynamics:
    """Base class of control-affine systems with box control/disturbance bounds.

    Subclasses set the class attributes below and implement :meth:`f` and
    :meth:`g` (and :meth:`k` with ``disturbance_lo`` / ``disturbance_hi`` when
    there is a disturbance). Parameters passed as keyword arguments override
    ``default_params``; unknown names are refused. The disturbance bounds a
    subclass declares can be replaced on an instance by
    :meth:`set_disturbance_bounds`.
    """

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        for attr in _BOUND_INDEX:  # a subclass's declared bounds yield to an instance override
            declared = cls.__dict__.get(attr)
            if declared is not None and (isinstance(declared, property) or not callable(declared)):
                setattr(cls, attr, _overridable_bound(attr, declared))

    #: name used in configs and messages
    name: str = "system"
    axis_names: tuple = ()
    axis_units: tuple = ()
    periodic_axes: tuple = ()
    #: the period of every periodic axis (an angle: 2 pi); a grid must span exactly one period along it
    axis_period: float = 2 * math.pi
    control_names: tuple = ()
    default_params: dict = {}
    #: optional compiled per-cell dynamics: a :func:`jit_cell` function ``(x, p, f, g, k)`` that writes
    #: ``f (n,)``, ``g (n, m)`` and ``k (n, d)`` at one state vector ``x`` from ``p =``
    #: :meth:`cell_parameters`, in the arithmetic of :meth:`f`, :meth:`g`, :meth:`k`. The Hamiltonian
    #: kernel then computes each cell's dynamics from its coordinates instead of reading a grid-sized
    #: table; a subclass that overrides ``f``, ``g`` or ``k`` does not inherit it. The built-in
    #: systems have one; the kernel knows the functions of :mod:`march_ros.cell_dynamics` (others keep
    #: the table).
    cell_function = None

    def __init__(self, **params):
        unknown = sorted(set(params) - set(self.default_params))
        if unknown:
            raise ValueError(
                f"system '{self.name}': unknown parameter(s) {unknown}; "
                f"known: {sorted(self.default_params)}")
        merged = dict(self.default_params)
        for key, value in params.items():
            default = self.default_params[key]
            try:
                merged[key] = (np.asarray(value, dtype=float).tolist()
                               if isinstance(default, (list, tuple)) else float(value))
            except (TypeError, ValueError):
                raise ValueError(
                    f"system '{self.name}': parameter '{key}' must be a number"
                    f"{' list' if isinstance(default, (list, tuple)) else ''}, got {value!r}") from None
        self.params = merged
        self.validate()

    # ---- to be provided by systems -------------------------------------
    @property
    def state_dim(self) -> int:
        return len(self.axis_names)

    @property
    def control_lo(self) -> Array:
        raise NotImplementedError

    @property
    def control_hi(self) -> Array:
        raise NotImplementedError

    @property
    def disturbance_lo(self) -> Array:
        """Lower corner of the disturbance box, one entry per column of ``k``; none by default."""
        override = self.__dict__.get("_disturbance_override")
        return np.zeros(0) if override is None else override[0]

    @property
    def disturbance_hi(self) -> Array:
        """Upper corner of the disturbance box, one entry per column of ``k``; none by default."""
        override = self.__dict__.get("_disturbance_override")
        return np.zeros(0) if override is None else override[1]

    @property
    def has_disturbance_input(self) -> bool:
        """Whether the class defines ``k`` (a disturbance input), whatever its bounds."""
        return type(self).k is not ControlAffineDynamics.k

    def set_disturbance_bounds(self, lo, hi, label: str | None = None) -> None:
        """Replace this instance's disturbance box by ``lo <= d <= hi``.

        ValueError (naming ``system.disturbance``) when the system has no ``k``, the
        lengths differ from the declared bounds' (when it declares any) or from each
        other, an entry is not finite, or ``lo > hi``.
        """
        name = label or self.name
        if not self.has_disturbance_input:
            raise ValueError(f"system.disturbance: system '{name}' has no disturbance input k(x); "
                             "remove system.disturbance or give the class a k()")
        arrays = []
        for key, value in (("lo", lo), ("hi", hi)):
            try:
                arr = np.atleast_1d(np.asarray(value, dtype=float))
            except (TypeError, ValueError):
                raise ValueError(f"system.disturbance.{key}: must be a list of numbers, got {value!r}") from None
            if arr.ndim != 1 or arr.size == 0:
                raise ValueError(f"system.disturbance.{key}: must be a list of numbers, got {value!r}")
            arrays.append(arr)
        lo_a, hi_a = arrays
        previous = self.__dict__.pop("_disturbance_override", None)
        try:
            d = self.disturbance_dim  # of the bounds the class declares
        finally:
            if previous is not None:
                self.__dict__["_disturbance_override"] = previous
        if d and lo_a.size != d:
            raise ValueError(f"system.disturbance.lo: system '{name}' has {d} disturbance input(s) "
                             f"(columns of k), got {lo_a.size} entries {lo_a.tolist()}")
        if hi_a.size != lo_a.size:
            raise ValueError(f"system.disturbance.hi: must have {lo_a.size} entries like lo, got {hi_a.tolist()}")
        for key, arr in (("lo", lo_a), ("hi", hi_a)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"system.disturbance.{key}: entries must be finite, got {arr.tolist()}")
        bad = np.flatnonzero(lo_a > hi_a)
        if bad.size:
            j = int(bad[0])
            raise ValueError(f"system.disturbance: need lo <= hi, got lo[{j}]={lo_a[j]} > hi[{j}]={hi_a[j]}")
        self.__dict__["_disturbance_override"] = (lo_a, hi_a)

    def check_grid(self, grid, label: str = "grid") -> None:
        """ValueError unless ``grid`` wraps exactly this system's periodic axes, each over one period
        (``hi - lo == axis_period``): a grid that wrapped a shorter range would join states that are not
        neighbours, and its Hamiltonians would describe another system."""
        names = list(self.axis_names) or [f"x{d}" for d in range(self.state_dim)]
        if grid.ndim != self.state_dim:
            raise ValueError(f"{label}: {grid.ndim} axes, system '{self.name}' has {self.state_dim} states "
                             f"{names}")
        for d in range(self.state_dim):
            want = d in self.periodic_axes
            if bool(grid.periodic[d]) != want:
                raise ValueError(f"{label}.periodic: axis {names[d]} is {'periodic' if want else 'not periodic'} "
                                 f"in system '{self.name}', the grid has it {'wrapped' if grid.periodic[d] else 'open'}")
            if want:
                span = float(grid.hi[d]) - float(grid.lo[d])
                if not math.isclose(span, self.axis_period, rel_tol=1e-9, abs_tol=0.0):
                    raise ValueError(f"{label}.hi - {label}.lo along the periodic axis {names[d]} must be its period "
                                     f"{self.axis_period:.12g} (e.g. lo {-self.axis_period / 2:.12g}, hi "
                                     f"{self.axis_period / 2:.12g}), got {span:.12g}")

    def validate(self) -> None:
        """Check parameters; raise ValueError naming the bad one."""
        lo, hi = np.asarray(self.control_lo), np.asarray(self.control_hi)
        if np.any(~np.isfinite(lo)) or np.any(~np.isfinite(hi)) or np.any(lo > hi):
            raise ValueError(f"system '{self.name}': control bounds must be finite with lo <= hi, "
                             f"got lo={lo.tolist()} hi={hi.tolist()}")

    def cell_parameters(self) -> np.ndarray:
        """The numbers :attr:`cell_function` reads (float64, from :attr:`params`); none by default."""
        return np.zeros(0)

    def f(self, x: States) -> list:
        """Drift, one array (or scalar) per state axis."""
        raise NotImplementedError

    def g(self, x: States) -> list:
        """Control matrix as ``[axis][control]`` arrays or scalars."""
        raise NotImplementedError

    def k(self, x: States) -> list:
        """Disturbance matrix as ``[axis][disturbance]``; none by default."""
        return [[] for _ in range(self.state_dim)]

    # ---- derived quantities --------------------------------------------
    @property
    def control_dim(self) -> int:
        return len(np.atleast_1d(self.control_lo))

    @property
    def disturbance_dim(self) -> int:
        return len(np.atleast_1d(self.disturbance_lo))

    def _affine_terms(self, x: States, p: Sequence[Array]):
        """Return ``p.f``, the control coefficients ``b = g^T p`` and ``c = k^T p``."""
        f = self.f(x)
        g = self.g(x)
        pf = sum(p[i] * f[i] for i in range(self.state_dim))
        b = [sum(p[i] * g[i][j] for i in range(self.state_dim)) for j in range(self.control_dim)]
        kk = self.k(x)
        c = [sum(p[i] * kk[i][j] for i in range(self.state_dim)) for j in range(self.disturbance_dim)]
        return pf, b, c

    def hamiltonian(self, x: States, p: Sequence[Array]) -> Array:
        """``max_u min_d p . (f + g u + k d)`` over the control and disturbance boxes."""
        pf, b, c = self._affine_terms(x, p)
        ulo, uhi = np.atleast_1d(self.control_lo), np.atleast_1d(self.control_hi)
        h = pf + 0.0
        for j, bj in enumerate(b):
            h = h + np.maximum(bj * ulo[j], bj * uhi[j])
        dlo, dhi = np.atleast_1d(self.disturbance_lo), np.atleast_1d(self.disturbance_hi)
        for j, cj in enumerate(c):
            h = h + np.minimum(cj * dlo[j], cj * dhi[j])
        return h

    def max_speed(self, x: States) -> list:
        """Per-axis bound ``max_{u,d} |x_i'|`` at each state (the CFL rate; local Lax-Friedrichs alpha)."""
        f = self.f(x)
        g = self.g(x)
        kk = self.k(x)
        ulo, uhi = np.atleast_1d(self.control_lo), np.atleast_1d(self.control_hi)
        dlo, dhi = np.atleast_1d(self.disturbance_lo), np.atleast_1d(self.disturbance_hi)
        out = []
        for i in range(self.state_dim):
            centre = f[i] + sum(g[i][j] * (0.5 * (ulo[j] + uhi[j])) for j in range(self.control_dim))
            centre = centre + sum(kk[i][j] * (0.5 * (dlo[j] + dhi[j])) for j in range(self.disturbance_dim))
            radius = sum(np.abs(g[i][j]) * (0.5 * (uhi[j] - ulo[j])) for j in range(self.control_dim))
            radius = radius + sum(np.abs(kk[i][j]) * (0.5 * (dhi[j] - dlo[j]))
                                  for j in range(self.disturbance_dim))
            out.append(np.abs(centre) + radius)
        return out

    def dynamics(self, x: Array, u: Array) -> Array:
        """``f(x) + g(x) u`` for one state vector ``x`` and control ``u`` (no disturbance)."""
        xs = [np.asarray(v, dtype=float) for v in np.asarray(x, dtype=float)]
        f = self.f(xs)
        g = self.g(xs)
        u = np.atleast_1d(np.asarray(u, dtype=float))
        return np.array([float(f[i] + sum(g[i][j] * u[j] for j in range(self.control_dim)))
                         for i in range(self.state_dim)])

    def drift_and_input(self, x: Array) -> tuple[Array, Array]:
        """``f(x)`` (ndim,) and ``g(x)`` (ndim, control_dim) at one state vector."""
        xs = [np.asarray(v, dtype=float) for v in np.asarray(x, dtype=float)]
        f = np.array([float(v) for v in self.f(xs)])
        g = np.array([[float(gij) for gij in row] for row in self.g(xs)]).reshape(
            self.state_dim, self.control_dim)
        return f, g

    def drift_and_input_batch(self, x: Array) -> tuple[Array, Array]:
        """``f`` (k, ndim) and ``g`` (k, ndim, control_dim) at a batch of state vectors ``x`` (k, ndim)."""
        x = np.asarray(x, dtype=float)
        k, n = x.shape
        xs = [x[:, i] for i in range(n)]
        f = np.empty((k, n))
        for i, fi in enumerate(self.f(xs)):
            f[:, i] = fi
        gl = self.g(xs)
        g = np.empty((k, n, len(gl[0])))
        for i, row in enumerate(gl):
            for j, gij in enumerate(row):
                g[:, i, j] = gij
        return f, g

