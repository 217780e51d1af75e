"""Maneuver witnesses for the refined 6-D planar-quadrotor kernel, without trusting the solver.

Grid: config/planar_quadrotor.yaml on 9^6 (the ``planar_quadrotor_9`` fixture of test/conftest.py). The maneuvers are the
braking family of march_ros/nominal_controllers/planar_braking.py, simulated in continuous time
(RK4 at 100 Hz) for 10 s.

* Inside: sampled kernel nodes on the boundary (a node of the kernel with an axis neighbour
  outside it) and one node deeper (the whole radius-1 cross in the kernel). A witness is a member
  that stays in the failure box and ends nearly at rest. This is evidence for the kernel, not a
  proof of it: the grid kernel is only resolved to about a cell (docs/algorithm.md), and a start no
  member saves may be viable by a maneuver outside the family (the misses seen on 11^6 were mostly
  fast climbs towards the ceiling, which may need a flip the family does not do). The counts are
  asserted as measured.
* Outside: nodes two or more cells outside the kernel (no kernel node among their 12 axis
  neighbours) where V_0 >= 0 (the march removed them). The
  march's constraint set is {V_0 >= 0}: the box, the braking margin of nominal.braking and V4, and
  a trajectory that stays in the z band forever stays in the 4-D kernel, so the witness constraint
  is the box and the braking margin. A witness there shows that the refined kernel leaves out a
  state that can stay in the constraint set: the kernel is conservative by two cells or more at
  that node (this says nothing against soundness). On 9^6 the family saves 36 of 150 such nodes,
  on 11^6 11 of 150 (docs/benchmarks.md): the coarse grids' kernels are conservative, less so as
  the grid is refined. A node the family does not save may still be viable.
"""
from __future__ import annotations

import numpy as np
import pytest

from march_ros.nominal_controllers.planar_braking import braking_witnesses

N = 9
SAMPLES = 150


@pytest.fixture(scope="module")
def refined(planar_quadrotor_9):
    problem, result, vg = planar_quadrotor_9
    assert result.stop_reason == "no_leaks" and result.certificate.passed
    assert list(vg.grid.shape) == [N] * 6
    return problem, vg


def _cross(mask, periodic, combine):
    out = mask.copy()
    for ax in range(mask.ndim):
        for s in (-1, 1):
            sh = np.roll(mask, s, axis=ax)
            if not periodic[ax]:  # no neighbour past a bounded edge: the edge node stands in for it
                idx = [slice(None)] * mask.ndim
                idx[ax] = 0 if s == 1 else -1
                sh[tuple(idx)] = mask[tuple(idx)]
            out = combine(out, sh)
    return out


def _nodes(problem, mask, k, seed):
    rng = np.random.default_rng(seed)
    flat = np.flatnonzero(mask)
    pick = rng.choice(flat, size=min(k, flat.size), replace=False)
    idx = np.unravel_index(pick, mask.shape)
    return np.column_stack([problem.grid.axes[d][idx[d]] for d in range(mask.ndim)])


def test_kernel_nodes_have_braking_witnesses(refined):
    problem, vg = refined
    kernel = vg.values >= 0
    inner = _cross(kernel, problem.grid.periodic, np.logical_and)
    boundary = kernel & ~inner
    params = vg.system_params
    found = {}
    for name, mask in (("boundary", boundary), ("inner", inner)):
        w = braking_witnesses(_nodes(problem, mask, SAMPLES, seed=1), params)
        found[name] = int(w["witness"].sum())
    print(found)
    # measured 141 of 150 (148 with grid_edges: continue); the 9 misses all climb at v_z >= 6 m/s (5 of them
    # on the v_z = 8 edge, 4 at |omega| = 10), the maneuvers the family lacks
    assert found["boundary"] >= 140
    assert found["inner"] >= 148      # measured 149 of 150


def test_nodes_two_cells_outside_are_mostly_not_saved(refined):
    problem, vg = refined
    kernel = vg.values >= 0
    near = _cross(kernel, problem.grid.periodic, np.logical_or)
    v0 = problem.initial_values()
    removed = ~near & (v0 >= 0)   # >= 2 cells outside the kernel, inside {V_0 >= 0}
    assert removed.sum() > 1000
    starts = _nodes(problem, removed, SAMPLES, seed=2)
    braking = problem.nominal["braking"]
    system = problem.dynamics

    def constraint(s):
        xs = [s[:, i] for i in range(6)]
        pos, vel = s[:, 0], s[:, 1]
        two_a = 2.0 * braking["accel"]
        b = np.minimum(pos - braking["lo"] - np.maximum(0.0, -vel) ** 2 / two_a,
                       braking["hi"] - pos - np.maximum(0.0, vel) ** 2 / two_a)
        return np.minimum(system.failure_margin(xs), b)

    w = braking_witnesses(starts, vg.system_params, constraint=constraint)
    print("outside witnessed", int(w["witness"].sum()), "of", len(starts))
    assert len(starts) == SAMPLES
    assert int(w["witness"].sum()) <= 40   # measured 36 of 150: conservative by >= 2 cells there


def test_kernel_is_mirror_symmetric(refined):
    """(x, v_x, phi, omega) -> -(x, v_x, phi, omega) with T1 <-> T2 maps the dynamics, the box, the braking
    margin and the grid (symmetric about 0 on those axes) onto themselves, so it maps the kernel onto itself.
    The solver does not use this; measured on 9^6: the same kernel, values within 5.3e-11."""
    _, vg = refined
    v = vg.values
    n = v.shape[4]
    mirror = v[::-1, ::-1, :, :, :, ::-1][:, :, :, :, (-np.arange(n)) % n, :]
    assert np.array_equal(v >= 0, mirror >= 0)
    assert np.abs(v - mirror).max() < 1e-8
