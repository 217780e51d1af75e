"""Compiled per-cell dynamics: the same f, g, k and Hamiltonians as the table and the numpy reference."""
import numpy as np
import pytest

from march_ros import cell_dynamics
from march_ros.config_files import find_config
from march_ros.dynamics_table import dynamics_arrays
from march_ros.grid import Grid
from march_ros.hamiltonian import HamiltonianEvaluator
from march_ros.problem import RefineProblem
from march_ros.solvers import SolverSettings
from march_ros.systems import BUILTIN_SYSTEMS, Quadcopter

pytestmark = pytest.mark.skipif(not cell_dynamics.AVAILABLE, reason="numba missing")

#: a box per system that covers its usual states (and past them)
BOXES = {"cruise": ([-20.0, 20.0], [20.0, 80.0]),
         "quadcopter": ([0.0, -8.0, -np.pi, -10.0], [10.0, 8.0, np.pi, 10.0]),
         "unicycle": ([-2.0, -2.0, 0.0], [2.0, 2.0, 2 * np.pi]),
         "double_integrator": ([-1.5, -2.0], [1.5, 2.0]),
         "double_integrator_unstable": ([-1.5, -2.0, -1.5], [1.5, 2.0, 1.5]),
         "rotating_drift": ([-np.pi, -1.5], [np.pi, 1.5]),
         "planar_quadrotor": ([-5.0, -8.0, 0.0, -8.0, -np.pi, -10.0], [5.0, 8.0, 10.0, 8.0, np.pi, 10.0])}
SHAPES = {2: (23, 19), 3: (11, 9, 12), 4: (9, 7, 11, 8), 6: (5, 4, 6, 4, 7, 5)}
SCHEMES = [("first", "upwind"), ("eno2", "upwind"), ("eno2", "llf"), ("weno3", "llf"), ("weno3", "upwind"),
           ("weno5", "llf"), ("weno5", "upwind")]


def _grid(name):
    dyn = BUILTIN_SYSTEMS[name]()
    lo, hi = BOXES[name]
    periodic = tuple(d in dyn.periodic_axes for d in range(dyn.state_dim))
    return Grid(lo=lo, hi=hi, shape=SHAPES[dyn.state_dim], periodic=periodic), dyn


def test_every_builtin_system_has_a_cell_function_the_kernel_knows():
    for name, cls in BUILTIN_SYSTEMS.items():
        found = cell_dynamics.compiled_dynamics(cls())
        assert found is not None, name
        assert cell_dynamics.CELL_FUNCTIONS[found[0]] is cls.cell_function


@pytest.mark.parametrize("name", sorted(BUILTIN_SYSTEMS))
def test_cell_function_gives_the_numpy_f_g_k_to_the_bit(name):
    grid, dyn = _grid(name)
    rng = np.random.default_rng(1)
    lo, hi = np.array(BOXES[name][0]), np.array(BOXES[name][1])
    states = lo + (hi - lo) * rng.uniform(-0.2, 1.2, size=(200, grid.ndim))
    states[:20] = np.array(grid.coordinates(rng.integers(0, grid.size, 20))).T  # grid points too
    sid, params = cell_dynamics.compiled_dynamics(dyn)
    n, nu, nd = dyn.state_dim, dyn.control_dim, dyn.disturbance_dim
    f, g, k = dynamics_arrays(dyn, [states[:, d] for d in range(n)], states.shape[0])
    for t, x in enumerate(states):
        fc, gc, kc = np.full(n, np.nan), np.full((n, nu), np.nan), np.full((n, nd), np.nan)
        cell_dynamics.cell_dynamics(sid, np.ascontiguousarray(x), params, fc, gc, kc)
        np.testing.assert_array_equal(fc, f[:, t])
        np.testing.assert_array_equal(gc, g[:, :, t])
        np.testing.assert_array_equal(kc, k[:, :, t])


@pytest.mark.parametrize("name", sorted(BUILTIN_SYSTEMS))
@pytest.mark.parametrize("whole,threaded", [(True, False), (True, True), (False, False), (False, True)])
def test_the_table_filled_by_the_cell_function_holds_numpys_f_g_k(name, whole, threaded, monkeypatch):
    """The dynamics table is filled by the compiled cell function (the whole grid at the first miss, or
    the new cells of each call; serial or threaded): numpy's f, g, k at the cells' coordinates to the
    bit, so the table and the compiled path read the same numbers as numpy's fill would give."""
    from march_ros import dynamics_table, fused_derivatives

    grid, dyn = _grid(name)
    assert cell_dynamics.compiled_dynamics(dyn) is not None  # the fill below runs the cell function
    if not whole:
        monkeypatch.setattr(dynamics_table, "FILL_ALL_CELLS", 0)
    monkeypatch.setattr(dynamics_table, "_COMPILED_FILL_THREADED_CELLS", 1 if threaded else 10**9)
    table = dynamics_table.DynamicsTable(grid, dyn)
    rng = np.random.default_rng(13)
    cells = np.unique(rng.integers(0, grid.size, size=grid.size // 2))
    table.ensure(cells, lambda c: fused_derivatives.fused_coordinates(c, grid))
    filled = np.arange(grid.size) if whole else cells
    assert table.known[filled].all() and table.computed == filled.size
    f, g, k = dynamics_arrays(dyn, list(fused_derivatives.fused_coordinates(filled, grid)), filled.size)
    np.testing.assert_array_equal(table.f[:, filled], f)
    np.testing.assert_array_equal(table.g[:, :, filled], g)
    np.testing.assert_array_equal(table.k[:, :, filled], k)


@pytest.mark.parametrize("name", sorted(BUILTIN_SYSTEMS))
@pytest.mark.parametrize("scheme,dissipation", SCHEMES)
def test_compiled_dynamics_match_the_table_and_numpy(name, scheme, dissipation):
    """Random cells (edges and periodic wraps included) of random values: the compiled cell function and
    the dynamics table agree to the bit and with the numpy reference to 1e-12 relative, in both builds;
    the compiled path builds no table."""
    grid, dyn = _grid(name)
    rng = np.random.default_rng(7)
    values = rng.normal(size=grid.size) + np.linspace(-1.0, 1.0, grid.size)
    cells = np.unique(rng.integers(0, grid.size, size=400))
    compiled = HamiltonianEvaluator(grid, dyn, scheme, dissipation=dissipation, dynamics_source="compiled")
    table = HamiltonianEvaluator(grid, dyn, scheme, dissipation=dissipation, dynamics_source="table")
    ref = HamiltonianEvaluator(grid, dyn, scheme, dissipation=dissipation, backend="numpy").evaluate(values, cells)
    scale = max(1.0, float(np.abs(ref.hamiltonian).max()))
    rscale = max(1.0, float(np.abs(ref.cfl_rate).max()))
    for threaded in (False, True):
        a = compiled.evaluate(values, cells, threaded=threaded)
        b = table.evaluate(values, cells, threaded=threaded)
        for got in (a, b):
            assert np.max(np.abs(got.hamiltonian - ref.hamiltonian)) <= 1e-12 * scale
            assert np.max(np.abs(got.cfl_rate - ref.cfl_rate)) <= 1e-12 * rscale
        # the kernel runs the same loop on both (the compiled dynamics go through block columns): to the bit
        np.testing.assert_array_equal(a.hamiltonian, b.hamiltonian)
        np.testing.assert_array_equal(a.cfl_rate, b.cfl_rate)
    assert compiled.compiled_dynamics and compiled.table is None
    assert not table.compiled_dynamics and table.table is not None


def test_auto_takes_the_table_when_it_fits_else_the_cell_function():
    from march_ros.dynamics_table import DynamicsTable

    grid, dyn = _grid("quadcopter")
    assert not HamiltonianEvaluator(grid, dyn).compiled_dynamics
    assert HamiltonianEvaluator(grid, dyn).table is not None
    need = DynamicsTable.nbytes(grid, dyn)
    small = HamiltonianEvaluator(grid, dyn, table_bytes=need - 1)
    assert small.compiled_dynamics and small.table is None
    assert HamiltonianEvaluator(grid, dyn, dynamics_source="compiled").compiled_dynamics
    assert not HamiltonianEvaluator(grid, dyn, dynamics_source="table").compiled_dynamics
    assert HamiltonianEvaluator(grid, dyn, dynamics_source="table", table_bytes=need - 1).table is None
    assert not HamiltonianEvaluator(grid, dyn, backend="numpy").compiled_dynamics
    with pytest.raises(ValueError, match="dynamics: unknown source"):
        HamiltonianEvaluator(grid, dyn, dynamics_source="fast")


class _LowerCeiling(Quadcopter):
    """A quadcopter subclass with its own drift: it must not inherit the compiled cell function."""

    def f(self, x):
        out = super().f(x)
        return [out[0], out[1] - 1.0, out[2], out[3]]


def test_a_subclass_that_overrides_f_keeps_the_table():
    grid, _ = _grid("quadcopter")
    dyn = _LowerCeiling()
    assert cell_dynamics.compiled_dynamics(dyn) is None
    ev = HamiltonianEvaluator(grid, dyn, table_bytes=1)  # too small for a table: still no cell function
    assert not ev.compiled_dynamics and ev.table is None
    with pytest.raises(ValueError, match="no compiled cell function"):
        HamiltonianEvaluator(grid, dyn, dynamics_source="compiled")
    values = np.random.default_rng(2).normal(size=grid.size)
    cells = np.arange(0, grid.size, 7)
    ref = HamiltonianEvaluator(grid, dyn, backend="numpy").evaluate(values, cells)
    np.testing.assert_allclose(ev.evaluate(values, cells).hamiltonian, ref.hamiltonian, rtol=1e-12, atol=1e-12)


class _DriftyInstance(BUILTIN_SYSTEMS["double_integrator"]):
    """The double integrator with ``x' = v + 0.8``, set on the instance in ``__init__``."""

    def __init__(self, **params):
        super().__init__(**params)
        self.f = lambda x: [x[1] + 0.8, 0.0 * x[1]]


def test_an_instance_that_sets_f_is_evaluated_with_its_own_f():
    """A system that picks its ``f`` on the instance: the compiled cell function (the class's) is not
    used, the table and the certificate see the drift (found by a review: certified with the plain
    double integrator's kernel)."""
    from march_ros.certificate import certify

    grid, _ = _grid("double_integrator")
    dyn = _DriftyInstance()
    assert cell_dynamics.compiled_dynamics(dyn) is None
    assert cell_dynamics.compiled_dynamics(BUILTIN_SYSTEMS["double_integrator"]()) is not None
    values = np.random.default_rng(3).normal(size=grid.size)
    cells = np.arange(grid.size)
    ref = HamiltonianEvaluator(grid, dyn, backend="numpy").evaluate(values, cells)
    ev = HamiltonianEvaluator(grid, dyn)
    assert not ev.compiled_dynamics
    np.testing.assert_allclose(ev.evaluate(values, cells).hamiltonian, ref.hamiltonian, rtol=1e-12, atol=1e-12)
    plain = HamiltonianEvaluator(grid, BUILTIN_SYSTEMS["double_integrator"]()).evaluate(values, cells)
    assert np.max(np.abs(plain.hamiltonian - ref.hamiltonian)) > 0.1  # the drift changes them
    # the plain system's kernel leaks under the drift
    p = RefineProblem.from_dict({"system": {"name": "double_integrator"},
                                 "grid": {"lo": list(grid.lo), "hi": list(grid.hi), "shape": list(grid.shape)},
                                 "nominal": {"type": "failure_margin"}, "solver": {"name": "march"}})
    r = p.solve()
    assert r.certificate.passed
    assert certify(grid, dyn, r.values, p.settings.scheme, p.settings.eps, p.settings.tol,
                   below=r.settings["band_floor"]).leaky_cells > 0


def test_parameters_are_read_at_every_call():
    grid, dyn = _grid("quadcopter")
    ev = HamiltonianEvaluator(grid, dyn, dynamics_source="compiled")
    values = np.random.default_rng(4).normal(size=grid.size)
    cells = np.arange(grid.size)
    before = ev.evaluate(values, cells).hamiltonian
    dyn.params["gravity"] = 5.0
    after = ev.evaluate(values, cells).hamiltonian
    ref = HamiltonianEvaluator(grid, dyn, dynamics_source="table").evaluate(values, cells).hamiltonian
    assert not np.allclose(before, after)
    np.testing.assert_allclose(after, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_the_cache_depends_on_the_cell_function_files():
    """numba keys a cache by its function's own file: the locator of cell_dynamics' functions adds the
    files of the cell functions (and of jit_cell), so editing one recompiles what inlines it."""
    for fn in (cell_dynamics.block_dynamics, cell_dynamics._cell_arrays_serial, cell_dynamics._cell_arrays_parallel):
        stamp = fn._cache._impl.locator.get_source_stamp()
        assert isinstance(stamp, tuple) and len(stamp) == 1 + len(cell_dynamics.DEPENDENCIES)
    assert {p.rsplit("/", 1)[-1] for p in cell_dynamics.DEPENDENCIES} == {
        "cruise.py", "quadcopter.py", "unicycle.py", "double_integrator.py", "double_integrator_unstable.py",
        "rotating_drift.py", "planar_quadrotor.py", "dynamics.py"}


def test_solver_setting_dynamics():
    with pytest.raises(ValueError, match="dynamics: must be one of"):
        SolverSettings(dynamics="fast").validate()


def test_cruise_march_counts_are_the_same_with_the_table_and_compiled():
    """The march of config/cruise.yaml with either source: the same iterations, Hamiltonians, kernel
    and values to rounding (the figures of docs/benchmarks.md's March vs global)."""
    base = RefineProblem.from_file(str(find_config("cruise.yaml")))
    runs = {}
    for source in ("table", "compiled"):
        problem = base.with_overrides()
        problem.settings.dynamics = source
        runs[source] = problem.solve()
    a, b = runs["table"], runs["compiled"]
    assert [s.hamiltonians for s in a.iterations] == [s.hamiltonians for s in b.iterations]
    assert (len(a.iterations), a.hamiltonians, a.kernel_cells) == (len(b.iterations), b.hamiltonians, b.kernel_cells)
    assert (a.hamiltonians, a.kernel_cells) == (139455, 667)
    np.testing.assert_array_equal(a.values, b.values)


def test_a_call_over_chunk_cells_is_the_tables_to_the_bit():
    """More than CHUNK cells: the compiled dynamics are made COMPILED_CHUNK cells at a time, each chunk in
    the build the whole call runs, so the result is the one call of the table path, to the bit."""
    from march_ros.hamiltonian import CHUNK

    problem = RefineProblem.from_file(str(find_config("quadcopter.yaml"))).with_overrides(grid_shape=[19, 17, 29, 17])
    assert problem.grid.size > CHUNK and problem.grid.size % CHUNK < 50_000  # a last chunk under the threads
    values = problem.initial_values().reshape(-1) + np.random.default_rng(5).normal(size=problem.grid.size) * 0.1
    cells = np.arange(problem.grid.size)
    a = HamiltonianEvaluator(problem.grid, problem.dynamics, dynamics_source="compiled").evaluate(values, cells)
    b = HamiltonianEvaluator(problem.grid, problem.dynamics, dynamics_source="table").evaluate(values, cells)
    np.testing.assert_array_equal(a.hamiltonian, b.hamiltonian)
    np.testing.assert_array_equal(a.cfl_rate, b.cfl_rate)
