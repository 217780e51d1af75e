"""Soundness for any band: certified kernels against exact kernels derived by hand.

Four systems with kernels known in closed form (march_ros/systems): a double
integrator with a bounded disturbance, the cruise system with other mass, force
and limits on a wider grid, a 3-D product (double integrator x unstable mode)
and a system with a periodic axis. For each, ``eps`` (and with it the default
failure-side depth) goes from far too thin to wide, and other settings a user may
give (a thin ``band_below``, ``halo: 1``, a tube, RK1) are tried: a result that
says certified must hold no grid point more than one cell outside the exact
kernel. A march that never evaluates cells above its band fails these tests
(the double integrator's ``l`` ignores braking, so it is wrong deep inside).
"""
from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest
import yaml
from kernel_checks import beyond_one_cell

from march_ros import cli
from march_ros.problem import RefineProblem
from march_ros.systems import exact_kernel

CASES = {
    "double_integrator": ({"name": "double_integrator", "params": {"u_max": 1.0, "d_max": 0.25, "x_max": 1.0}},
                          [-1.5, -2.5], [1.5, 2.5], [61, 61]),
    "cruise_other": ({"name": "cruise", "params": {"mass": 1200.0, "u_max": 3000.0, "r_min": 30.0, "r_max": 70.0}},
                     [-25.0, 10.0], [25.0, 90.0], [81, 81]),
    "product_3d": ({"name": "double_integrator_unstable"}, [-1.5, -2.0, -1.5], [1.5, 2.0, 1.5], [25, 25, 25]),
    "periodic": ({"name": "rotating_drift"}, [-np.pi, -1.5], [np.pi, 1.5], [48, 41]),
}
EPS = (0.02, 0.2, 3.0)


def solve(case: str, solver: str, **settings):
    system, lo, hi, shape = CASES[case]
    cfg = {"system": system, "grid": {"lo": lo, "hi": hi, "shape": shape}, "nominal": {"type": "failure_margin"},
           "solver": dict({"name": solver, "scheme": "weno5", "rk_order": 3, "tol": 1e-3, "max_iterations": 20000},
                          **settings)}
    problem = RefineProblem.from_dict(cfg)
    result = problem.solve()
    exact = exact_kernel(problem.dynamics, problem.grid.mesh())
    return problem, result, exact


def test_beyond_one_cell_counts_cells_past_the_dilation():
    exact = np.zeros((9, 9), bool)
    exact[3:6, 3:6] = True
    kernel = exact.copy()
    kernel[2, 2] = kernel[6, 3] = True  # one cell out (diagonal and along an axis): allowed
    assert beyond_one_cell(kernel, exact, (False, False)) == 0
    kernel[7, 4] = kernel[0, 0] = True
    assert beyond_one_cell(kernel, exact, (False, False)) == 2
    wrap = np.zeros((9, 9), bool)
    wrap[0, 4] = True
    far = np.zeros((9, 9), bool)
    far[8, 4] = True  # next to row 0 across the periodic edge only
    assert beyond_one_cell(far, wrap, (True, False)) == 0 and beyond_one_cell(far, wrap, (False, False)) == 1


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("solver", ["march", "local"])
def test_certified_kernels_stay_within_one_cell_for_every_eps(case, solver):
    certified = 0
    for eps in EPS:
        problem, r, exact = solve(case, solver, eps=eps)
        out = beyond_one_cell(r.kernel, exact, problem.grid.periodic)
        ok = r.succeeded and r.certificate.passed
        assert not ok or out == 0, f"{case} {solver} eps={eps}: certified with {out} cells outside the exact kernel"
        if not ok:  # a run that does not certify must say why
            assert r.certificate.reasons() or not r.succeeded
        certified += ok
        assert r.kernel_cells > 0.5 * exact.sum(), f"{case} {solver} eps={eps}: kernel eroded"
    assert certified == len(EPS), "every eps should end certified on these problems"


@pytest.mark.parametrize("case", sorted(CASES))
def test_global_certified_kernels_stay_within_one_cell(case):
    for eps in (EPS[0], EPS[-1]):
        problem, r, exact = solve(case, "global", eps=eps)
        assert r.succeeded and r.certificate.passed
        assert beyond_one_cell(r.kernel, exact, problem.grid.periodic) == 0


@pytest.mark.parametrize("settings", [
    {"eps": 3.0, "band_below": 0.01},           # a failure side far thinner than one cell of slope
    {"eps": 3.0, "band_below": "auto"},         # the floor the certificate needs, and no deeper
    {"eps": 3.0, "band_below": "auto", "rk_order": 1, "time_step": "local"},  # the fastest 6-D settings
    {"eps": 0.05, "halo": 1},
    {"eps": 0.05, "band_below": 0.5, "outside_cells": 3},
    {"eps": 0.05, "rk_order": 1, "time_step": "local"},
])
@pytest.mark.parametrize("case", ["double_integrator", "cruise_other", "periodic"])
def test_march_is_sound_for_other_settings(case, settings):
    problem, r, exact = solve(case, "march", **settings)
    out = beyond_one_cell(r.kernel, exact, problem.grid.periodic)
    assert r.succeeded and r.certificate.passed, r.certificate.reasons()
    assert out == 0, f"{case} {settings}: certified with {out} cells outside the exact kernel"


@pytest.mark.parametrize("case, settings", [
    ("cruise_other", {"eps": 3.0, "band_below": "auto"}),
    ("cruise_other", {"eps": 3.0, "band_below": 1.0}),
    ("cruise_other", {"eps": 0.02}),                              # the symmetric band, as thin as eps
    ("cruise_other", {"eps": 0.02, "solver_name": "local"}),
    ("double_integrator", {"eps": 3.0, "band_below": 1.0}),
    ("double_integrator", {"eps": 3.0, "band_below": "auto"}),
    ("double_integrator", {"eps": 0.02}),
    ("double_integrator", {"eps": 3.0, "band_below": "auto", "dissipation": "llf"}),
    ("double_integrator", {"eps": 0.02, "dissipation": "llf"}),
    ("double_integrator", {"eps": 0.02, "dissipation": "llf", "solver_name": "local"}),
])
def test_the_first_order_scheme_is_sound_with_thin_floors(case, settings):
    """``scheme: first`` (radius 1) with thin failure sides: a floor of one stencil radius of slope froze
    the cells the upwind stencils of leaky boundary cells read, and certified kernels held cells more
    than one cell outside the exact kernel (a review found 18-72 on cruise). At 3 slopes the double
    integrator still held 2 (upwind) and 12 (llf) such cells: the first-order floor is
    ``MIN_DEPTH_CELLS_FIRST_ORDER`` (5) slopes deep, the other schemes' ``MIN_DEPTH_CELLS`` (3)."""
    settings = dict(settings)
    solver = settings.pop("solver_name", "march")
    settings.setdefault("dissipation", "upwind")
    problem, r, exact = solve(case, solver, scheme="first", rk_order=1, **settings)
    out = beyond_one_cell(r.kernel, exact, problem.grid.periodic)
    assert not (r.succeeded and r.certificate.passed) or out == 0, f"{case} {settings}: {out} cells beyond"
    assert r.succeeded and r.certificate.passed, r.certificate.reasons()


def test_the_failure_side_depth_is_five_slopes_for_the_first_order_scheme():
    """``failure_side_depth``: a line of slope 0.1 per cell crosses zero with jumps of 0.1, and the
    floor is 5 of them for radius 1, 3 for radius 2 and 3, the radius above that."""
    from march_ros.certificate import failure_side_depth
    from march_ros.grid import Grid

    grid = Grid([0.0, 0.0], [2.0, 1.0], [21, 5])
    v = grid.mesh()[0] - 1.05
    got = [failure_side_depth(grid, v, r) for r in (1, 2, 3, 4)]
    np.testing.assert_allclose(got, [0.5, 0.3, 0.3, 0.4], rtol=1e-12)


def test_thin_eps_costs_far_less_than_global_and_marches_above_the_band():
    """The double integrator's l is wrong deep inside (high speed): with a thin band those
    cells are reached by the dilation or the sweep, and the work stays far below global's."""
    _, thin, exact = solve("double_integrator", "march", eps=0.05)
    _, glob, _ = solve("double_integrator", "global", eps=0.05)
    assert thin.certificate.passed and beyond_one_cell(thin.kernel, exact, (False, False)) == 0
    assert glob.hamiltonians >= 3 * thin.hamiltonians
    l = RefineProblem.from_dict({"system": CASES["double_integrator"][0],
                                 "grid": dict(zip(("lo", "hi", "shape"), CASES["double_integrator"][1:])),
                                 "solver": {"eps": 0.05}}).initial_values()
    lowered_above = (thin.values < l - 1e-12) & (l >= 0.05)
    assert lowered_above.sum() > 100, "cells above the band must have been lowered"


def test_verify_with_a_thin_band_still_finds_the_leaks_of_an_unsound_file(tmp_path):
    """A file whose values are the double integrator's l (leaky deep inside, at speed) and that claims
    a certificate on a thin band: ``march verify`` with that band, or an even thinner one, fails it
    and counts the leaks above the band; the refine path writes no such file."""
    problem, r, _ = solve("double_integrator", "march", eps=0.05, max_iterations=1)
    assert not r.certificate.passed and r.certificate.leaky_above_band > 0
    vg = problem.value_grid(r)
    vg.meta["certified"] = True  # a hand-edited claim
    vg.meta["certificate"] = dict(vg.meta.get("certificate") or {}, eps=0.01, below=0.01, leaky_cells=0)
    path = tmp_path / "unsound.npz"
    vg.save(str(path))
    for extra in ([], ["--eps", "0.001", "--below", "0.001"]):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            code = cli.main(["verify", str(path), "--json", *extra])
        got = json.loads(buf.getvalue())
        assert code == 3 and not got["passed"], got
        assert got["leaky_above_band"] > 0 and got["reasons"]
    cfg = tmp_path / "di.yaml"
    cfg.write_text(yaml.safe_dump({"system": CASES["double_integrator"][0],
                                   "grid": {"lo": [-1.5, -2.5], "hi": [1.5, 2.5], "shape": [61, 61]},
                                   "nominal": {"type": "failure_margin"},
                                   "solver": {"name": "march", "eps": 0.05, "max_iterations": 1}}))
    dest = tmp_path / "never.npz"
    assert cli.main(["refine", "--config", str(cfg), "--out", str(dest), "--json"]) == 3
    assert not dest.exists()


def test_a_flagged_grid_whose_kernel_holds_failure_states_is_not_certified():
    """A flat positive plateau over failure states has no leaky cell; the constraint check catches it,
    in the problem's certificate and in the one a consumer recomputes from the file alone."""
    from march_ros.certificate import certify_value_grid

    problem, r, _ = solve("cruise_other", "march", eps=3.0)
    assert r.certificate.passed and r.certificate.constraint_checked and r.certificate.unsafe_kernel_cells == 0
    v = r.values.copy()
    v[:, :8] = 1.0  # r < 36 m, below r_min = 30 m at the low end: failure states marked safe, flat
    c = problem.certify(v, r.settings["band_floor"])
    assert not c.passed and c.unsafe_kernel_cells > 0 and any("failure set" in s for s in c.reasons())
    vg = problem.value_grid(r)
    vg.values = v
    c2, _ = certify_value_grid(vg, problem.dynamics)
    assert not c2.passed and c2.unsafe_kernel_cells == c.unsafe_kernel_cells


@pytest.mark.parametrize("units, tol", [(1e-4, 1e-3), (1e-2, 1e-2), (1.0, 0.2)])
def test_a_tolerance_that_hides_leaks_is_not_certified(units, tol):
    """The double integrator in units ``units`` times smaller (l, the grid, u_max and d_max scaled; its
    Hamiltonians scale with them) and a tolerance that is not small against them: the march stops on
    leaks slower than ``tol`` and held 90 (units 1, tol 0.2) to 1,216 (units 1e-4, tol 1e-3) cells more
    than one cell outside the exact kernel, certified. The certificate compares ``tol`` with the rate at
    which V changes at its zero level and refuses, naming the tolerance that would be checked."""
    from march_ros.certificate import TOL_RATE_FRACTION

    s = units
    cfg = {"system": {"name": "double_integrator", "params": {"u_max": s, "d_max": 0.25 * s, "x_max": s}},
           "grid": {"lo": [-1.5 * s, -2.5 * s], "hi": [1.5 * s, 2.5 * s], "shape": [61, 61]},
           "nominal": {"type": "failure_margin"},
           "solver": {"name": "march", "scheme": "weno5", "rk_order": 3, "tol": tol, "eps": 0.2 * s,
                      "max_iterations": 20000}}
    problem = RefineProblem.from_dict(cfg)
    r = problem.solve()
    exact = exact_kernel(problem.dynamics, problem.grid.mesh())
    assert beyond_one_cell(r.kernel, exact, (False, False)) > 50  # the tolerance did hide leaks
    c = r.certificate
    assert not c.passed
    assert c.rate_scale == pytest.approx(2.0 * s, rel=0.25)  # median CFL rate ~40 per s x slope 0.05 s
    why = [w for w in c.reasons() if w.startswith(f"tol {tol:g} is")]
    assert why and f"<= {TOL_RATE_FRACTION * c.rate_scale:.3g}" in why[0], c.reasons()
    # the same problem with the tolerance the reason names: certified, within one cell of the exact kernel
    cfg["solver"]["tol"] = 0.5 * TOL_RATE_FRACTION * c.rate_scale
    r2 = RefineProblem.from_dict(cfg).solve()
    assert r2.succeeded and r2.certificate.passed, r2.certificate.reasons()
    assert beyond_one_cell(r2.kernel, exact, (False, False)) == 0


def test_the_tolerance_check_is_relative_to_the_rate_scale():
    from march_ros.result import Certificate

    base = dict(band_cells=10, leaky_cells=0, min_hamiltonian=0.0, eps=1.0, scheme="weno5", kernel_cells=5,
                edge_unverified_cells=0)
    assert Certificate(tol=1e-3, rate_scale=0.1, **base).passed          # 0.01 of the scale: at the limit
    assert not Certificate(tol=1.1e-3, rate_scale=0.1, **base).passed
    assert Certificate(tol=1e-3, rate_scale=0.0, **base).passed          # no zero level: nothing to compare


def _flattened(case: str, k: float):
    """The march from ``l exp(-k z)``, z the second axis mapped to [-2.5, 2.5]: the same zero level as
    ``l``, its slope e^(2.5 k) times smaller at one end of that axis than at the other."""
    system, lo, hi, shape = CASES[case]
    cfg = {"system": system, "grid": {"lo": lo, "hi": hi, "shape": shape}, "nominal": {"type": "failure_margin"},
           "solver": {"name": "march", "scheme": "weno5", "rk_order": 3, "tol": 1e-3, "max_iterations": 20000,
                      "eps": 0.2}}
    problem = RefineProblem.from_dict(cfg)
    x = problem.grid.mesh()
    z = (x[1] - x[1].min()) / (x[1].max() - x[1].min()) * 5.0 - 2.5
    r = problem.solve(initial_values=problem.dynamics.failure_margin(x) * np.exp(-k * z))
    return problem, r, exact_kernel(problem.dynamics, x)


@pytest.mark.parametrize("case, k", [("double_integrator", 3), ("double_integrator", 5), ("cruise_other", 5),
                                     ("periodic", 3)])
def test_a_candidate_flattened_along_its_zero_level_is_not_certified(case, k):
    """With every Hamiltonian above ``-tol``, the march from a candidate much flatter along part of its zero
    level held 66 to 574 cells more than one cell outside the exact kernel, certified: ``tol`` moved the
    flat part of the boundary fast. The certificate compares each zero-level cell with its own rate
    (``flat_leaky_cells``) and refuses."""
    problem, r, exact = _flattened(case, k)
    assert beyond_one_cell(r.kernel, exact, problem.grid.periodic) > 20  # not a vacuous refusal
    c = r.certificate
    assert c.leaky_cells == 0 and c.flat_leaky_cells > 0 and not c.passed
    assert any("cells at the zero level leak faster than 0.01 of their own rate" in w for w in c.reasons())


@pytest.mark.parametrize("case, k", [("double_integrator", 0), ("double_integrator", 1), ("cruise_other", 3),
                                     ("periodic", 1)])
def test_a_mildly_flattened_candidate_is_certified_and_sound(case, k):
    problem, r, exact = _flattened(case, k)
    assert r.succeeded and r.certificate.passed, r.certificate.reasons()
    assert r.certificate.flat_leaky_cells == 0
    assert beyond_one_cell(r.kernel, exact, problem.grid.periodic) == 0


@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="open: the per-cell rate test misses a boundary flattened by e^5 (min H / rate -0.0046)")
def test_a_candidate_flattened_by_e5_is_sound_or_refused():
    """``l exp(-2 z)`` on the double integrator: certified with 3 cells two cells outside the exact kernel;
    its worst zero-level cell leaks at 0.0046 of its own rate, under the 0.01 the certificate allows."""
    problem, r, exact = _flattened("double_integrator", 2)
    assert not (r.succeeded and r.certificate.passed) or beyond_one_cell(r.kernel, exact, (False, False)) == 0


def test_the_rate_scale_does_not_depend_on_excluded_cells():
    """``exclude`` (oracle-certified cells) takes cells out of the check, not out of the rate scale: with
    every cell near the zero level excluded the scale is the same, and a large tol is still refused."""
    from march_ros.certificate import certify

    problem, r, _ = solve("double_integrator", "march", eps=0.2)
    v = r.values
    full = certify(problem.grid, problem.dynamics, v, "weno5", eps=0.2, tol=0.2, below=0.5)
    near = np.abs(v) < 0.3
    part = certify(problem.grid, problem.dynamics, v, "weno5", eps=0.2, tol=0.2, below=0.5, exclude=near)
    assert part.excluded_cells > 100 and full.rate_scale > 0
    assert part.rate_scale == full.rate_scale
    assert any(w.startswith("tol 0.2 is") for w in part.reasons())
