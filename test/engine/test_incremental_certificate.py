"""IncrementalCertifier against the full certificate: field for field, planted defects included.

The incremental certificate reuses a cell's Hamiltonian when nothing in its stencil cross changed.
That rests on two facts checked here first: a compiled build computes each cell from its own
stencil and dynamics (bit for bit the same in any batch, order or subset), and a value outside a
cell's cross does not change its Hamiltonian (edges and periodic wrap included).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from march_ros import fused_derivatives as fused
from march_ros.certificate import IncrementalCertifier, certify
from march_ros.dilation import dilate
from march_ros.hamiltonian import HamiltonianEvaluator
from march_ros.obstacles import parse_obstacles
from march_ros.problem import RefineProblem
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]

UNICYCLE = str(REPO_ROOT / "config" / "unicycle.yaml")
CRUISE = str(REPO_ROOT / "config" / "cruise.yaml")
QUAD = str(REPO_ROOT / "config" / "quadcopter.yaml")
BOX = {"name": "crate", "box": {"lo": [-1.0, -0.6], "hi": [-0.6, 0.2]}}


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


@pytest.fixture(scope="module")
def unicycle():
    """The unicycle on 25x25x16: the refined grid, and the grid after a box appeared (warm start)."""
    problem = RefineProblem.from_file(UNICYCLE).with_overrides(grid_shape=[25, 25, 16])
    r0 = problem.solve()
    new = problem.with_obstacles(problem.obstacles() + parse_obstacles([BOX]))
    r1 = new.solve(initial_values=np.minimum(r0.values, new.initial_values()), warm_from=r0.values,
                   warm_floor=r0.settings["band_floor"])
    assert r0.certificate.passed and r1.certificate.passed
    return problem, r0, new, r1


def settings_of(problem, result):
    s = problem.settings
    return dict(scheme=s.scheme, boundary=s.boundary, dissipation=s.dissipation), dict(
        eps=problem.certificate_eps, tol=problem.certificate_tol,
        below=max(problem.certificate_below, result.settings["band_floor"]), outside_cells=s.outside_cells)


def full(problem, values, how, counts, constraint=None, exclude=None):
    return certify(problem.grid, problem.dynamics, values, how["scheme"], counts["eps"], counts["tol"],
                   how["boundary"], exclude=exclude, below=counts["below"], dissipation=how["dissipation"],
                   outside_cells=counts["outside_cells"], constraint=constraint)


def same(a, b, cert=None, problem=None, values=None, how=None):
    """Field for field; with ``cert``, also its Hamiltonians against certify's own evaluation, bit for bit."""
    assert dataclasses.asdict(a) == dataclasses.asdict(b)
    if cert is not None and cert.cells.size:
        ev = HamiltonianEvaluator(problem.grid, problem.dynamics, how["scheme"], how["boundary"],
                                  dissipation=how["dissipation"])
        flat = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
        np.testing.assert_array_equal(bits(cert.hamiltonians), bits(ev.evaluate(flat, cert.cells).hamiltonian))


@pytest.mark.parametrize("config, shape, scheme, dissipation", [
    (UNICYCLE, [21, 21, 16], "weno5", "auto"), (UNICYCLE, [21, 21, 16], "eno2", "upwind"),
    (QUAD, [9, 7, 11, 7], "weno5", "auto"), (CRUISE, [41, 41], "weno5", "upwind"), (CRUISE, [41, 41], "first", "auto")])
def test_each_build_computes_a_cell_from_its_own_stencil_alone(config, shape, scheme, dissipation, monkeypatch):
    """Bit for bit: any subset, order or batch of cells gives each cell the same Hamiltonian in one
    build; changing values outside a cell's cross (past edges, across the periodic wrap) changes
    nothing there."""
    problem = RefineProblem.from_file(config).with_overrides(grid_shape=shape)
    ev = HamiltonianEvaluator(problem.grid, problem.dynamics, scheme, dissipation=dissipation)
    rng = np.random.default_rng(5)
    v = problem.initial_values().reshape(-1) + 0.1 * rng.normal(size=problem.grid.size)
    cells = np.arange(problem.grid.size)
    for threaded in (False, True):
        whole = ev.evaluate(v, cells, threaded=threaded).hamiltonian
        perm = rng.permutation(cells)
        got = np.empty_like(whole)
        got[perm] = ev.evaluate(v, perm, threaded=threaded).hamiltonian
        np.testing.assert_array_equal(bits(got), bits(whole))
        sub = np.sort(rng.choice(cells, 97, replace=False))
        np.testing.assert_array_equal(bits(ev.evaluate(v, sub, threaded=threaded).hamiltonian), bits(whole[sub]))
        # values outside the cross of the changed cells: the Hamiltonians there are unchanged
        changed = np.unique(np.concatenate([rng.choice(cells, 5, replace=False), [0, cells[-1]]]))
        w = v.copy()
        w[changed] += rng.normal(size=changed.size)
        after = ev.evaluate(w, cells, threaded=threaded).hamiltonian
        touched = np.zeros(cells.size, dtype=bool)
        touched[dilate(problem.grid, ev.radius, changed)] = True
        np.testing.assert_array_equal(bits(after[~touched]), bits(whole[~touched]))
        assert np.any(bits(after[touched]) != bits(whole[touched]))


def test_incremental_equals_full_through_an_obstacle_and_planted_defects(unicycle, monkeypatch):
    """The grid in use, the grid after the box, then planted defects and their repair: every
    certificate equals the full one, field for field; the defects are caught."""
    monkeypatch.setattr(fused, "PARALLEL_MIN_CELLS", 10**9)  # one build throughout (the next test mixes them)
    problem, r0, new, r1 = unicycle
    how, counts = settings_of(new, r1)
    cert = IncrementalCertifier(new.grid, new.dynamics, **how)
    assert cert.incremental
    l0, l1 = problem.initial_values(), new.initial_values()
    seq = [("grid in use", r0.values, l0, True), ("after the box", r1.values, l1, True)]
    kernel = np.argwhere(r1.values >= 0.3)
    deep = tuple(kernel[len(kernel) // 2])
    bump = r1.values.copy()
    bump[deep] += 0.05  # a spike deep in the kernel: leaky, far from anything that changed
    seq.append(("spike deep inside", bump, l1, False))
    seq.append(("spike removed", r1.values, l1, True))
    edge = r1.values.copy()
    edge[0, 12, 3] += 0.3  # an edge cell: the ghost values of its line change too
    seq.append(("edge cell raised", edge, l1, None))
    wrap = r1.values.copy()
    ij = tuple(kernel[len(kernel) // 3][:2])
    wrap[ij + (0,)] += 0.05  # theta index 0: the cells at the top of the periodic axis read it
    seq.append(("periodic wrap", wrap, l1, False))
    nan = r1.values.copy()
    nan[deep] = np.nan
    seq.append(("NaN value", nan, l1, False))
    sunk = r1.values.copy()
    sunk[deep] = -5.0  # out of the region, its stencil neighbours change
    seq.append(("cell sunk below the floor", sunk, l1, False))
    risen = r1.values.copy()
    risen[l1 < -0.05] = 0.5  # failure states (inside the box, past the walls) join the kernel
    seq.append(("failure cells raised into the kernel", risen, l1, False))
    seq.append(("back", r1.values, l1, True))
    seq.append(("same grid again", r1.values.copy(), l1, True))
    for name, values, lmargin, passes in seq:
        a = cert.certify(values, constraint=lmargin, **counts)
        b = full(new, values, how, counts, constraint=lmargin)
        same(a, b, cert, new, values, how)
        if passes is not None:
            assert a.passed == passes, (name, a.reasons())
    assert cert.evaluated == 0 and cert.reused > 0  # the same grid again: nothing evaluated


def test_incremental_follows_the_build_certify_would_use(unicycle, monkeypatch):
    """Regions above and below the threshold of the threaded build: the certifier evaluates with the
    build certify uses for the whole region (the builds differ by ulps), so the fields stay equal."""
    problem, r0, new, r1 = unicycle
    how, counts = settings_of(new, r1)
    cert = IncrementalCertifier(new.grid, new.dynamics, **how)
    n_region = full(new, r1.values, how, counts).band_cells
    rng = np.random.default_rng(2)
    for threshold in (1, 10**9, n_region, n_region + 1, 1):
        monkeypatch.setattr(fused, "PARALLEL_MIN_CELLS", threshold)
        v = r1.values.copy()
        idx = rng.integers(0, new.grid.size, size=3)
        v.reshape(-1)[idx] += 0.01
        same(cert.certify(v, **counts), full(new, v, how, counts), cert, new, v, how)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_sequences_with_exclude_and_constraint(unicycle, seed):
    problem, r0, new, r1 = unicycle
    how, counts = settings_of(new, r1)
    cert = IncrementalCertifier(new.grid, new.dynamics, **how)
    rng = np.random.default_rng(seed)
    v = r1.values.copy()
    lmargin = new.initial_values()
    for step in range(6):
        n = int(rng.integers(1, 400))
        idx = rng.integers(0, new.grid.size, size=n)
        v.reshape(-1)[idx] += rng.normal(scale=0.05, size=n)
        exclude = rng.random(new.grid.shape) < 0.01 if step % 2 else None
        below = counts["below"] * (1.0 if step % 3 else 1.5)
        c = dict(counts, below=below)
        same(cert.certify(v, constraint=lmargin, exclude=exclude, **c),
             full(new, v, how, c, constraint=lmargin, exclude=exclude), cert, new, v, how)


def test_tube_and_a_two_dimensional_system():
    """cruise with its tube (outside_cells 9): a region that moves with the kernel."""
    problem = RefineProblem.from_file(CRUISE)
    r = problem.solve()
    s = problem.settings
    how = dict(scheme=s.scheme, boundary=s.boundary, dissipation=s.dissipation)
    counts = dict(eps=problem.certificate_eps, tol=problem.certificate_tol,
                  below=max(problem.certificate_below, r.settings["band_floor"]), outside_cells=s.outside_cells)
    cert = IncrementalCertifier(problem.grid, problem.dynamics, **how)
    v = r.values.copy()
    same(cert.certify(v, **counts), full(problem, v, how, counts))
    k = np.argwhere(v >= 0)
    v[tuple(k[0])] = -1.0  # the kernel loses a cell: the tube moves
    v[tuple(k[len(k) // 2])] += 1.0
    a = cert.certify(v, **counts)
    same(a, full(problem, v, how, counts))
    assert not a.passed
    same(cert.certify(r.values, **counts), full(problem, r.values, how, counts))
    deep = np.flatnonzero(r.values.reshape(-1) < -counts["below"] - 1.0)
    assert deep.size
    v = r.values.copy()
    v.reshape(-1)[deep[: deep.size // 2]] = 0.2  # cells never in the region before join the kernel
    a = cert.certify(v, **counts)
    same(a, full(problem, v, how, counts), cert, problem, v, how)
    assert a.band_cells > full(problem, r.values, how, counts).band_cells


def test_a_certifier_is_for_one_system_and_scheme(unicycle):
    problem, r0, new, r1 = unicycle
    how, _ = settings_of(new, r1)
    cert = IncrementalCertifier(new.grid, new.dynamics, **how)
    assert cert.matches(new.grid, new.dynamics, **how)
    other = RefineProblem.from_file(UNICYCLE).with_overrides(grid_shape=[25, 25, 16])
    other.config["system"]["params"]["omega_max"] = 0.5
    other = RefineProblem(other.config)
    assert not cert.matches(other.grid, other.dynamics, **how)
    assert not cert.matches(new.grid, new.dynamics, **dict(how, scheme="weno3"))
    assert not cert.matches(new.grid, new.dynamics, **dict(how, boundary="away_from_zero"))
    assert not cert.matches(new.grid, new.dynamics, **dict(how, dissipation="upwind"))
    bigger = RefineProblem.from_file(UNICYCLE).with_overrides(grid_shape=[25, 25, 18])
    assert not cert.matches(bigger.grid, bigger.dynamics, **how)


def test_without_a_whole_table_every_call_is_the_full_certificate(unicycle, monkeypatch):
    """With the dynamics table (solver.dynamics: table) of a grid too large to fill whole, no reuse;
    with the compiled cell dynamics, reuse on any grid size, and the same certificates."""
    from march_ros import dynamics_table

    problem, r0, new, r1 = unicycle
    monkeypatch.setattr(dynamics_table, "FILL_ALL_CELLS", new.grid.size - 1)
    how, counts = settings_of(new, r1)
    cert = IncrementalCertifier(new.grid, new.dynamics, dynamics_source="table", **how)
    assert not cert.incremental
    for v in (r0.values, r1.values, r1.values):
        same(cert.certify(v, **counts), full(new, v, how, counts))
        assert cert.reused == 0
    compiled = IncrementalCertifier(new.grid, new.dynamics, dynamics_source="compiled", **how)
    assert compiled.incremental and compiled.evaluator.table is None
    for v in (r0.values, r1.values, r1.values):
        same(compiled.certify(v, **counts), full(new, v, how, counts))
    assert compiled.reused > 0


def test_the_receiver_keeps_its_certifier_and_catches_a_planted_defect(unicycle):
    """recertify(keep=...): the second grid re-evaluates only what changed, with the full verdict; a
    spiked copy fails with the full certificate's reasons; a grid asking for another scheme is
    certified afresh."""
    from march_ros.nodes.grid_receiver import recertify

    problem, r0, new, r1 = unicycle
    keep: dict = {}
    first = recertify(problem.value_grid(r0), keep=keep)
    assert first["passed"] and first["evaluated"] == first["checked_cells"]
    vg1 = new.value_grid(r1)
    second = recertify(vg1, keep=keep)
    assert second == dict(recertify(vg1), evaluated=second["evaluated"])
    assert second["passed"] and 0 < second["evaluated"] < second["checked_cells"]
    bad = new.value_grid(r1)
    bad.values = bad.values.copy()
    k = np.argwhere(bad.values >= 0.3)
    bad.values[tuple(k[len(k) // 2])] += 0.05
    third = recertify(bad, keep=keep)
    assert not third["passed"] and third["reasons"] == recertify(bad)["reasons"]
    assert third["evaluated"] < 100
    other = new.value_grid(r1)
    other.meta["scheme"] = "weno3"
    fourth = recertify(other, keep=keep)
    assert fourth == dict(recertify(other), evaluated=fourth["evaluated"])
    assert fourth["evaluated"] == fourth["checked_cells"]  # another scheme: a new certifier, every cell


def test_the_refinement_job_certifies_a_warm_start_incrementally(unicycle, tmp_path):
    from march_ros.refinement_job import OK, RefinementJob

    problem, r0, new, r1 = unicycle
    job = RefinementJob(str(tmp_path))
    out, vg = job.run(problem, force=True)
    assert out.code == OK and job.certifier is not None
    full_cells = job.certifier.evaluated
    warm = {"initial_values": np.minimum(vg.values, new.initial_values()), "warm_from": vg.values,
            "warm_floor": float(vg.meta["settings"]["band_floor"])}
    out2, vg2 = job.run(new, force=True, solve_kwargs=warm)
    assert out2.code == OK
    assert 0 < job.certifier.evaluated < full_cells
    how, counts = settings_of(new, r1)
    same(job.certifier.certify(vg2.values, constraint=new.initial_values(), **counts),
         full(new, vg2.values, how, counts, constraint=new.initial_values()))
