"""``solver.precision: float32``: the march's float32 phase, and what keeps the result float64's.

The LF block kernel's float32 derivatives (and Hamiltonian, with the table) against its float64 values;
the march with a float32 phase against exact kernels derived by hand and against the float64 march;
a float32 kernel that is wrong (optimistic, or overflowing) must not change what is certified.
"""
from __future__ import annotations

import numpy as np
import pytest
from kernel_checks import beyond_one_cell

from march_ros import fused_derivatives as fused
from march_ros.certificate import certify
from march_ros.hamiltonian import HamiltonianEvaluator
from march_ros.problem import RefineProblem
from march_ros.solvers import make_solver
from march_ros.solvers import march as march_module
from march_ros.systems import exact_kernel

pytestmark = pytest.mark.skipif(not fused.AVAILABLE, reason="numba is not installed")

QUADCOPTER = {"system": {"name": "quadcopter"},
              "grid": {"lo": [0.0, -8.0, -np.pi, -10.0], "hi": [10.0, 8.0, np.pi, 10.0], "shape": [13, 11, 15, 11]},
              "nominal": {"type": "failure_margin"},
              "solver": {"name": "march", "scheme": "weno5", "rk_order": 1, "cfl": 0.9, "eps": 4.5, "halo": 1,
                         "tol": 1e-3, "max_iterations": 20000}}

DOUBLE_INTEGRATOR = {"system": {"name": "double_integrator", "params": {"u_max": 1.0, "d_max": 0.25, "x_max": 1.0}},
                     "grid": {"lo": [-1.5, -2.5], "hi": [1.5, 2.5], "shape": [61, 61]},
                     "nominal": {"type": "failure_margin"},
                     "solver": {"name": "march", "scheme": "weno5", "rk_order": 3, "tol": 1e-3, "eps": 3.0,
                                "max_iterations": 20000}}


def _problem(cfg: dict, **solver) -> RefineProblem:
    cfg = dict(cfg, solver=dict(cfg["solver"], **solver))
    return RefineProblem.from_dict(cfg)


@pytest.fixture
def every_set_in_float32(monkeypatch):
    """The float32 phase on these small grids too (by default it needs 50,000 active cells)."""
    monkeypatch.setattr(march_module, "FLOAT32_MIN_CELLS", 0)


def _band_values(problem: RefineProblem) -> np.ndarray:
    """A partly refined quadcopter value function (a few float64 march iterations from l)."""
    short = problem.with_overrides(max_iterations=40)
    solver = make_solver("march", short.grid, short.dynamics, short.settings)
    return solver.run(short.initial_values()).values.reshape(-1)


@pytest.mark.parametrize("source", ["table", "compiled"])
@pytest.mark.parametrize("threaded", [False, True])
def test_float32_hamiltonians_equal_float64_to_float32_rounding(source, threaded):
    problem = _problem(QUADCOPTER)
    v = _band_values(problem)
    cells = np.flatnonzero(np.abs(v) < 3.0)
    e = HamiltonianEvaluator(problem.grid, problem.dynamics, "weno5", dissipation="llf", dynamics_source=source)
    h64 = e.evaluate(v, cells, threaded=threaded)
    e.single = True
    h32 = e.evaluate(v, cells, threaded=threaded)
    assert h32.hamiltonian.dtype == np.float64 and np.all(np.isfinite(h32.hamiltonian))
    assert not np.array_equal(h32.hamiltonian, h64.hamiltonian)  # the float32 path ran
    # the scale of the terms of H: |p| |f| summed over the axes, p from float64 central differences
    scale = np.abs(h64.hamiltonian) + 1.0
    assert np.max(np.abs(h32.hamiltonian - h64.hamiltonian) / scale) < 1e-4
    # the CFL rate comes from the table (float32 copy) or the cell function: equal to float32 rounding
    np.testing.assert_allclose(h32.cfl_rate, h64.cfl_rate, rtol=1e-6)


def test_float32_kernel_builds_agree_bit_for_bit():
    problem = _problem(QUADCOPTER)
    v = _band_values(problem)
    cells = np.flatnonzero(np.abs(v) < 3.0)
    e = HamiltonianEvaluator(problem.grid, problem.dynamics, "weno5", dissipation="llf")
    e.single = True
    serial = e.evaluate(v, cells, threaded=False)
    threaded = e.evaluate(v, cells, threaded=True)
    assert np.array_equal(serial.hamiltonian, threaded.hamiltonian)
    assert np.array_equal(serial.cfl_rate, threaded.cfl_rate)


@pytest.mark.parametrize("scheme", ["weno5", "first"])
def test_flat_values_give_finite_float32_hamiltonians(scheme):
    """Equal values everywhere: every difference is 0 and WENO5's weights rest on the floor of the
    regularisation alone (1e-99, squared twice, is 0 in float32: 0 / 0 without the float32 floor)."""
    problem = _problem(QUADCOPTER)
    e = HamiltonianEvaluator(problem.grid, problem.dynamics, scheme, dissipation="llf")
    e.single = True
    v = np.full(problem.grid.size, 2.5)
    ev = e.evaluate(v, np.arange(problem.grid.size, dtype=np.int64))
    assert np.all(np.isfinite(ev.hamiltonian))
    assert np.max(np.abs(ev.hamiltonian)) < 1e-12  # a flat function: p = 0, the jump 0, H = 0


def test_float32_march_ends_in_float64_and_certified(every_set_in_float32):
    p64 = _problem(QUADCOPTER)
    p32 = _problem(QUADCOPTER, precision="float32")
    v0 = p64.initial_values()
    r64 = p64.solve(initial_values=v0)
    r32 = p32.solve(initial_values=v0)
    assert r64.stop_reason == r32.stop_reason == "no_leaks"
    assert r64.certificate.passed and r32.certificate.passed
    prec = [s.precision for s in r32.iterations]
    first64 = prec.index("float64")
    assert first64 > 10 and set(prec[:first64]) == {"float32"} and set(prec[first64:]) == {"float64"}
    # the first float64 iteration evaluates the whole certified region (a check)
    assert r32.iterations[first64].check
    assert r32.iterations[first64].active_cells >= r32.certificate.band_cells
    k64, k32 = r64.kernel, r32.kernel
    iou = np.count_nonzero(k64 & k32) / np.count_nonzero(k64 | k32)
    assert iou > 0.99, iou
    assert set(p64.settings.to_dict()) == set(p32.settings.to_dict())
    assert p64.problem_hash() != p32.problem_hash()


def test_the_default_settings_keep_their_problem_hash():
    """``precision: float64`` (the default) leaves the hashes of existing problems (and their cached results) as
    they were."""
    plain = _problem(QUADCOPTER)
    explicit = _problem(QUADCOPTER, precision="float64")
    assert plain.problem_hash() == explicit.problem_hash()
    settings = plain.settings.to_dict()
    settings.pop("precision")
    assert "precision" not in settings


def test_float32_march_is_sound_against_the_exact_kernel(every_set_in_float32):
    for extra in ({}, {"rk_order": 1, "halo": 1, "eps": 0.05}):
        problem = _problem(DOUBLE_INTEGRATOR, precision="float32", **extra)
        r = problem.solve()
        assert any(s.precision == "float32" for s in r.iterations)
        assert r.succeeded and r.certificate.passed, r.certificate.reasons()
        exact = exact_kernel(problem.dynamics, problem.grid.mesh())
        assert beyond_one_cell(r.kernel, exact, problem.grid.periodic) == 0
        assert r.kernel_cells > 0.9 * exact.sum()


def test_an_optimistic_float32_phase_does_not_change_what_is_certified(every_set_in_float32, monkeypatch):
    """A float32 kernel that says nothing leaks (H = 0 at every cell): the march must find the leaks in its
    float64 phase and end at a certified kernel, within a cell of the exact one."""
    original = HamiltonianEvaluator.evaluate

    def optimistic(self, values, cells, threaded=None):
        ev = original(self, values, cells, threaded)
        if self.single:
            ev.hamiltonian[:] = 0.0
        return ev

    monkeypatch.setattr(HamiltonianEvaluator, "evaluate", optimistic)
    problem = _problem(DOUBLE_INTEGRATOR, precision="float32")
    v0 = problem.initial_values()
    r = problem.solve(initial_values=v0)
    prec = [s.precision for s in r.iterations]
    assert prec[0] == "float32" and r.iterations[0].leaky_cells == 0  # the float32 phase lowered nothing
    assert r.succeeded and r.certificate.passed, r.certificate.reasons()
    exact = exact_kernel(problem.dynamics, problem.grid.mesh())
    assert beyond_one_cell(r.kernel, exact, problem.grid.periodic) == 0
    assert r.kernel_cells < np.count_nonzero(v0 >= 0)  # the float64 phase marched (l is wrong inside)
    # and an independent certificate of the result, with the float64 evaluator, agrees
    cert = certify(problem.grid, problem.dynamics, r.values, problem.settings.scheme, tol=problem.settings.tol,
                   eps=problem.settings.eps, below=r.settings["band_floor"])
    assert cert.passed


def test_float32_overflows_where_float64_does_not():
    """Slopes of about 1e22 per unit: their squares (WENO5's smoothness) overflow float32, not float64."""
    problem = _problem(DOUBLE_INTEGRATOR)
    v = problem.initial_values().reshape(-1) * 1e21
    cells = np.arange(problem.grid.size, dtype=np.int64)
    e = HamiltonianEvaluator(problem.grid, problem.dynamics, "weno5", dissipation="llf")
    assert np.all(np.isfinite(e.evaluate(v, cells).hamiltonian))
    e.single = True
    assert not np.all(np.isfinite(e.evaluate(v, cells).hamiltonian))


def test_a_non_finite_float32_phase_switches_to_float64(every_set_in_float32, monkeypatch):
    """A float32 Hamiltonian that is not finite (an overflow, above) is never used: that iteration is evaluated
    again in float64 and the march goes on in float64, to the float64 march's result."""
    original = HamiltonianEvaluator.evaluate
    calls = {"float32": 0}

    def overflowing(self, values, cells, threaded=None):
        ev = original(self, values, cells, threaded)
        if self.single:
            calls["float32"] += 1
            ev.hamiltonian[::7] = np.nan
        return ev

    problem = _problem(DOUBLE_INTEGRATOR, precision="float32")
    v0 = problem.initial_values()
    plain = _problem(DOUBLE_INTEGRATOR).solve(initial_values=v0)
    monkeypatch.setattr(HamiltonianEvaluator, "evaluate", overflowing)
    r = problem.solve(initial_values=v0)
    assert calls["float32"] == 1 and {s.precision for s in r.iterations} == {"float64"}
    assert r.stop_reason == plain.stop_reason == "no_leaks" and r.certificate.passed
    np.testing.assert_array_equal(r.values, plain.values)
    assert r.hamiltonians == plain.hamiltonians


@pytest.mark.parametrize("cfg, solver, message", [
    (QUADCOPTER, {"precision": "float16"}, "precision: must be one of"),
    (QUADCOPTER, {"precision": "float32", "name": "global"}, "precision: float32 is a setting of the march"),
    (DOUBLE_INTEGRATOR, {"precision": "float32", "scheme": "first"}, "precision: float32 needs the compiled LF"),
    (DOUBLE_INTEGRATOR, {"precision": "float32", "scheme": "eno2"}, "precision: float32 needs the compiled LF"),
])
def test_settings_the_float32_phase_cannot_run_are_refused(cfg, solver, message):
    with pytest.raises(ValueError, match=message):
        _problem(cfg, **solver).solve()
