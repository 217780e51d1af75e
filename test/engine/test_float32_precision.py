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
from march_ros.certificate import certified_region, certify
from march_ros.dynamics_table import kernel_bounds
from march_ros.hamiltonian import HamiltonianEvaluator
from march_ros.problem import RefineProblem
from march_ros.solvers import Cancelled, make_solver
from march_ros.solvers import march as march_module
from march_ros.solvers.base import Solver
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
    monkeypatch.setattr(march_module, "FLOAT32_MIN_CELLS", 1)


@pytest.fixture
def last_precision(monkeypatch):
    """Per evaluator, the precision of each cell's last evaluation (0: never, 1: float32, 2: float64) and
    whether it ever evaluated in float32. The later stages of RK2/RK3 (``Solver.rate``, at intermediate
    values) are not a cell's evaluation and are not recorded."""
    original = HamiltonianEvaluator.evaluate
    original_rate = Solver.rate
    records: dict[int, dict] = {}
    inside_rate = [0]

    def recording(self, values, cells, threaded=None):
        ev = original(self, values, cells, threaded)
        if inside_rate[0]:
            return ev
        rec = records.setdefault(id(self), {"last": np.zeros(self.grid.size, dtype=np.int8), "float32": False,
                                            "evaluator": self})  # (a reference: the id is not reused)
        rec["last"][np.asarray(cells).reshape(-1)] = 1 if self.single else 2
        rec["float32"] |= self.single
        return ev

    def rate(self, values, cells):
        inside_rate[0] += 1
        try:
            return original_rate(self, values, cells)
        finally:
            inside_rate[0] -= 1

    monkeypatch.setattr(HamiltonianEvaluator, "evaluate", recording)
    monkeypatch.setattr(Solver, "rate", rate)
    return records


def _march_record(records: dict) -> np.ndarray:
    """The record of the evaluator that evaluated in float32 (the march's; the certificate has its own)."""
    marches = [r["last"] for r in records.values() if r["float32"]]
    assert len(marches) == 1, "exactly one evaluator ran in float32"
    return marches[0]


def _assert_region_ends_in_float64(problem: RefineProblem, r, records: dict) -> None:
    """The march's stop condition: every cell of the certified region was last evaluated in float64."""
    region = certified_region(problem.grid, r.values, r.settings["band_floor"], problem.settings.outside_cells)
    last = _march_record(records).reshape(problem.grid.shape)
    assert np.all(last[region] == 2), f"{np.count_nonzero(last[region] != 2)} region cells last evaluated in float32"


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
    # the CFL rates come from the float64 table or the cell function, as in float64
    np.testing.assert_array_equal(h32.cfl_rate, h64.cfl_rate)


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


@pytest.mark.parametrize("settings", [
    {},                                                          # RK3 (its later stages in float64), eps 3
    {"eps": 0.05},                                               # a thin Q_0: the sweep finds the rest
    {"eps": 0.05, "rk_order": 1, "halo": 1},                     # small halo with checks
    {"eps": 0.05, "band_below": 0.5, "outside_cells": 3},        # the tube
    {"band_below": "auto", "rk_order": 1, "time_step": "local"}, # the floor deepened as the boundary steepens
    {"value_cap": 0.5, "rk_order": 1},
    {"eps": 0.05, "rk_order": 2, "halo": 2},
])
def test_float32_march_is_sound_against_the_exact_kernel(every_set_in_float32, last_precision, settings):
    problem = _problem(DOUBLE_INTEGRATOR, precision="float32", **settings)
    r = problem.solve()
    assert any(s.precision == "float32" for s in r.iterations)
    assert r.iterations[-1].precision == "float64"
    assert r.succeeded and r.certificate.passed, r.certificate.reasons()
    exact = exact_kernel(problem.dynamics, problem.grid.mesh())
    assert beyond_one_cell(r.kernel, exact, problem.grid.periodic) == 0
    assert r.kernel_cells > 0.9 * exact.sum()
    _assert_region_ends_in_float64(problem, r, last_precision)


def test_the_float32_phase_ends_when_the_sets_get_small(monkeypatch, last_precision):
    monkeypatch.setattr(march_module, "FLOAT32_MIN_CELLS", 400)
    problem = _problem(DOUBLE_INTEGRATOR, precision="float32", eps=0.05, rk_order=1, halo=1)
    r = problem.solve()
    prec = [s.precision for s in r.iterations]
    first64 = prec.index("float64")
    assert first64 > 0 and set(prec[first64:]) == {"float64"}
    assert all(s.active_cells >= 400 for s in r.iterations[:first64])
    assert r.iterations[first64].check and r.certificate.passed
    _assert_region_ends_in_float64(problem, r, last_precision)


def test_small_problems_stay_float64_to_the_bit():
    """Below 50,000 active cells nothing runs in float32, and nothing is evaluated twice: the float64 march."""
    v0 = _problem(DOUBLE_INTEGRATOR).initial_values()
    r64 = _problem(DOUBLE_INTEGRATOR).solve(initial_values=v0)
    r32 = _problem(DOUBLE_INTEGRATOR, precision="float32").solve(initial_values=v0)
    assert {s.precision for s in r32.iterations} == {"float64"}
    np.testing.assert_array_equal(r32.values, r64.values)
    assert r32.hamiltonians == r64.hamiltonians


def test_a_warm_start_in_float32_ends_in_float64(every_set_in_float32, last_precision):
    """An obstacle in a certified grid (warm_from): the few changed cells march in float32, then float64."""
    problem = _problem(DOUBLE_INTEGRATOR, precision="float32", eps=0.05, rk_order=1, halo=1)
    base = _problem(DOUBLE_INTEGRATOR, eps=0.05, rk_order=1, halo=1).solve()
    x, v = problem.grid.mesh()
    obstacle = (np.abs(x - 0.2) < 0.15) & (np.abs(v) < 0.3)
    start = np.where(obstacle, -0.2, base.values)
    r = problem.solve(initial_values=start, warm_from=base.values, warm_floor=base.settings["band_floor"])
    assert r.iterations[0].precision == "float32" and r.iterations[-1].precision == "float64"
    assert r.succeeded and r.certificate.passed, r.certificate.reasons()
    assert not np.any(r.kernel & obstacle)
    _assert_region_ends_in_float64(problem, r, last_precision)


def test_compiled_dynamics_march_in_float32(every_set_in_float32, last_precision):
    """Without the table: float32 derivatives, the Hamiltonian in float64 from the cell function's arrays."""
    problem = _problem(QUADCOPTER, precision="float32", dynamics="compiled")
    r = problem.solve()
    assert any(s.precision == "float32" for s in r.iterations)
    assert r.stop_reason == "no_leaks" and r.certificate.passed
    _assert_region_ends_in_float64(problem, r, last_precision)


def test_a_float32_march_cut_off_by_max_iterations_says_so(every_set_in_float32):
    """max_iterations inside the float32 phase: the stop says max_iterations (never no_leaks), the
    certificate (float64) judges the values, and the evaluator is back in float64."""
    problem = _problem(DOUBLE_INTEGRATOR, precision="float32", max_iterations=5)
    solver = make_solver("march", problem.grid, problem.dynamics, problem.settings)
    r = solver.run(problem.initial_values())
    assert r.stop_reason == "max_iterations" and not r.succeeded
    assert {s.precision for s in r.iterations} == {"float32"}
    assert solver.evaluator.single is False
    assert not problem.solve().certificate.passed  # l is wrong inside: 5 iterations do not fix it


def test_float32_march_with_a_certified_mask(every_set_in_float32, last_precision):
    """Cells certified by an oracle (C) are taken out of Q_0 and evaluated later like any other: in the end
    in float64 too."""
    problem = _problem(DOUBLE_INTEGRATOR, precision="float32", eps=0.05, rk_order=1, halo=1)
    v0 = problem.initial_values()
    c = np.zeros(problem.grid.shape, dtype=bool)
    c[25:36, 25:36] = True  # the middle of the grid (inside the exact kernel)
    r = problem.solve(initial_values=v0, certified=c)
    assert any(s.precision == "float32" for s in r.iterations)
    assert r.succeeded and r.certificate.passed
    _assert_region_ends_in_float64(problem, r, last_precision)


def test_another_solver_drops_the_march_precision_of_the_file():
    """A request for the global or local solver on a problem whose file sets precision: float32 (a request
    cannot change precision) runs that solver in float64; naming precision with it is still refused."""
    problem = _problem(DOUBLE_INTEGRATOR, precision="float32")
    assert problem.with_overrides(solver="global").settings.precision == "float64"
    assert problem.with_overrides(solver="march").settings.precision == "float32"
    with pytest.raises(ValueError, match="precision: float32 is a setting of the march"):
        problem.with_overrides(solver="local", precision="float32")


def test_a_cancelled_float32_march_leaves_its_evaluator_in_float64(every_set_in_float32):
    problem = _problem(QUADCOPTER, precision="float32")
    solver = make_solver("march", problem.grid, problem.dynamics, problem.settings,
                         progress=lambda st: st.iteration < 3)
    with pytest.raises(Cancelled):
        solver.run(problem.initial_values())
    assert solver.evaluator.single is False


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
    problem = _problem(DOUBLE_INTEGRATOR, precision="float32", eps=0.05)
    v0 = problem.initial_values()
    r = problem.solve(initial_values=v0)
    prec = [s.precision for s in r.iterations]
    assert prec[0] == "float32" and r.iterations[0].leaky_cells == 0  # the float32 phase lowered nothing
    assert r.iterations[0].active_cells < np.count_nonzero(v0 > -r.settings["band_floor"])  # a thin Q_0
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


def test_a_non_finite_first_float32_iteration_switches_to_float64(every_set_in_float32, monkeypatch):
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


@pytest.mark.parametrize("after", [2, 5])
def test_a_later_non_finite_float32_iteration_evaluates_the_region_in_float64(every_set_in_float32, monkeypatch,
                                                                             last_precision, after):
    """A float32 overflow after float32 iterations whose results were kept: the cells they found non-leaky are
    evaluated again in float64 (the whole region, from that iteration), so the march's stop is float64's."""
    recording = HamiltonianEvaluator.evaluate  # (last_precision's)
    calls = {"float32": 0}

    def overflowing(self, values, cells, threaded=None):
        ev = recording(self, values, cells, threaded)
        if self.single:
            calls["float32"] += 1
            if calls["float32"] > after:
                ev.hamiltonian[::7] = np.nan
        return ev

    monkeypatch.setattr(HamiltonianEvaluator, "evaluate", overflowing)
    problem = _problem(DOUBLE_INTEGRATOR, precision="float32", eps=0.05, rk_order=1, halo=1)
    r = problem.solve()
    prec = [s.precision for s in r.iterations]
    assert prec[:after] == ["float32"] * after and set(prec[after:]) == {"float64"}
    assert r.iterations[after].check  # the region pass
    assert r.succeeded and r.certificate.passed
    _assert_region_ends_in_float64(problem, r, last_precision)


@pytest.mark.parametrize("cfg, solver, message", [
    (QUADCOPTER, {"precision": "float16"}, "precision: must be one of"),
    (QUADCOPTER, {"precision": "float32", "name": "global"}, "precision: float32 is a setting of the march"),
    (QUADCOPTER, {"precision": "float32", "name": "local"}, "set solver.precision: float64"),
    (DOUBLE_INTEGRATOR, {"precision": "float32", "scheme": "first"},
     r"got scheme first, dissipation upwind\): set solver.dissipation: llf"),
    (DOUBLE_INTEGRATOR, {"precision": "float32", "scheme": "eno2"}, "precision: float32 needs scheme weno5 or first"),
    (DOUBLE_INTEGRATOR, {"precision": "float32", "dissipation": "upwind"}, "dissipation upwind"),
])
def test_settings_the_float32_phase_cannot_run_are_refused_when_the_problem_loads(cfg, solver, message):
    with pytest.raises(ValueError, match=message):
        _problem(cfg, **solver)


def test_first_order_with_llf_runs_in_float32(every_set_in_float32):
    problem = _problem(DOUBLE_INTEGRATOR, precision="float32", scheme="first", dissipation="llf", rk_order=1)
    r = problem.solve()
    assert any(s.precision == "float32" for s in r.iterations) and r.stop_reason == "no_leaks"
    assert r.certificate.passed


def test_six_axes_march_in_float32_with_float64_hamiltonians(every_set_in_float32, last_precision):
    """The planar quadrotor (6 axes, more than LLF_ACROSS_MAX_DIM): float32 derivatives, the Hamiltonian in
    float64 from the float64 table; certified, every region cell last evaluated in float64."""
    problem = RefineProblem.from_dict({
        "system": {"name": "planar_quadrotor", "params": {"x_min": -4.0, "x_max": 4.0}},
        "grid": {"lo": [-5.0, -8.0, 0.0, -8.0, -np.pi, -10.0], "hi": [5.0, 8.0, 10.0, 8.0, np.pi, 10.0],
                 "shape": [5, 5, 7, 5, 8, 5]},
        "nominal": {"type": "failure_margin"},
        "solver": dict(QUADCOPTER["solver"], precision="float32", dynamics="table")})
    e = HamiltonianEvaluator(problem.grid, problem.dynamics, "weno5", dissipation="llf", dynamics_source="table")
    v = problem.initial_values().reshape(-1)
    cells = np.arange(problem.grid.size, dtype=np.int64)
    h64 = e.evaluate(v, cells)
    e.single = True
    assert e.table.float32_arrays(*kernel_bounds(problem.dynamics)) is not None  # a float32 copy exists, but 6 > 4 axes
    h32 = e.evaluate(v, cells)
    assert not np.array_equal(h32.hamiltonian, h64.hamiltonian)
    np.testing.assert_allclose(h32.hamiltonian, h64.hamiltonian, rtol=0, atol=1e-4 * (1 + np.abs(h64.hamiltonian).max()))
    last_precision.clear()  # (this test's own evaluator)
    r = problem.solve()
    assert any(s.precision == "float32" for s in r.iterations)
    # on so coarse a grid the kernel erodes to nothing, in float64 as well
    r64 = problem.with_overrides(precision="float64").solve()
    assert r.stop_reason == r64.stop_reason and r.kernel_cells == r64.kernel_cells
    _assert_region_ends_in_float64(problem, r, last_precision)


def test_a_table_filled_cell_by_cell_gets_its_float32_copy_once_whole(every_set_in_float32, last_precision,
                                                                     monkeypatch):
    """A table not filled whole at its first use (grids above FILL_ALL_CELLS): no float32 copy until every cell
    is known, float32 derivatives with the float64 Hamiltonian meanwhile; the march ends certified."""
    from march_ros import dynamics_table

    monkeypatch.setattr(dynamics_table, "FILL_ALL_CELLS", 0)
    problem = _problem(QUADCOPTER, precision="float32", eps=1.0)
    e = HamiltonianEvaluator(problem.grid, problem.dynamics, "weno5", dissipation="llf")
    v = problem.initial_values().reshape(-1)
    some = np.flatnonzero(np.abs(v) < 1.0)
    e.single = True
    e.evaluate(v, some)
    assert e.table.computed < problem.grid.size and e.table.float32_arrays(*kernel_bounds(problem.dynamics)) is None
    e.evaluate(v, np.arange(problem.grid.size, dtype=np.int64))
    assert e.table.float32_arrays(*kernel_bounds(problem.dynamics)) is not None
    e.release_float32()
    assert e.table._float32 is None
    last_precision.clear()  # (this test's own evaluator)
    r = problem.solve()
    assert any(s.precision == "float32" for s in r.iterations)
    assert r.stop_reason == "no_leaks" and r.certificate.passed
    _assert_region_ends_in_float64(problem, r, last_precision)


def test_float32_hamiltonians_do_not_depend_on_the_size_of_the_values():
    """V and V + 1e5 have the same derivatives. The float32 stencil is taken relative to the cell's value in
    float64, so the float32 Hamiltonians of both agree to float32 rounding of the differences (rounding the
    values themselves to float32 would cost about 1e5 * 6e-8 / h per derivative)."""
    problem = _problem(QUADCOPTER)
    v = _band_values(problem)
    cells = np.flatnonzero(np.abs(v) < 3.0)
    e = HamiltonianEvaluator(problem.grid, problem.dynamics, "weno5", dissipation="llf")
    h64 = e.evaluate(v, cells).hamiltonian
    e.single = True
    near = e.evaluate(v, cells).hamiltonian
    far = e.evaluate(v + 1e5, cells).hamiltonian
    scale = np.abs(h64) + 1.0
    assert np.max(np.abs(far - h64) / scale) < 1e-4
    assert np.max(np.abs(far - near) / scale) < 1e-4
