"""The march's memory per cell: a flag byte and two one-byte epoch stamps instead of two int32
iteration stamps, no dynamics table with compiled dynamics, the failure-side depth without grid-sized
copies; the same cells and numbers."""
import tracemalloc

import numpy as np
import pytest

from march_ros import certificate
from march_ros.config_files import find_config
from march_ros.dilation import CellFlags, stale_cells
from march_ros.grid import Grid
from march_ros.problem import RefineProblem
from march_ros.solvers import make_solver


@pytest.mark.parametrize("epoch", [255, 5, 1])
@pytest.mark.parametrize("shape,periodic,radius", [((13, 11), (False, False), 3), ((9, 8, 7), (False, True, False), 2),
                                                   ((6, 5, 7, 4), (False, False, True, False), 3), ((4, 9), (True, True), 5)])
@pytest.mark.parametrize("threaded", [False, True])
def test_flags_give_the_stale_cells_of_the_stamps(shape, periodic, radius, epoch, threaded, monkeypatch):
    """A random history of evaluations and lowerings, kept both ways: after every iteration the
    flags' stale cells are those of full int32 stamps, and the lowered cells since the last check too,
    across epochs of the one-byte stamps (folded every ``epoch`` iterations); ``threaded``: the flags
    marked (and the dilations run) by the threaded builds."""
    from march_ros import dilation

    monkeypatch.setattr(dilation, "PARALLEL_MIN_CELLS", 1 if threaded else 10**9)
    grid = Grid(lo=[0.0] * len(shape), hi=[1.0] * len(shape), shape=shape, periodic=periodic)
    rng = np.random.default_rng(11)
    last_eval = np.full(grid.size, -1, dtype=np.int32)
    last_change = np.full(grid.size, -1, dtype=np.int32)
    flags = CellFlags(grid, radius, epoch=epoch)
    last_check = 0
    for it in range(40):
        if it % 7 == 6:  # a check: the cells lowered since the previous check (its own iteration included)
            np.testing.assert_array_equal(flags.take_lowered(), np.flatnonzero(last_change >= last_check))
            last_check = it
        q = np.unique(rng.integers(0, grid.size, rng.integers(1, grid.size // 3 + 2)))
        qm = q[rng.random(q.size) < 0.3]
        last_eval[q] = it
        flags.evaluated(q)
        last_change[qm] = it
        flags.lowered(qm)
        cand = np.unique(rng.integers(0, grid.size, grid.size // 2))
        np.testing.assert_array_equal(flags.stale(cand), stale_cells(grid, radius, cand, last_change, last_eval))
        np.testing.assert_array_equal(flags.never_evaluated(), last_eval < 0)


@pytest.mark.parametrize("shape,periodic", [((13, 11), (False, False)), ((9, 8, 12), (False, False, True)),
                                            ((7, 6, 9, 5), (False, False, True, False)), ((3, 4), (True, True))])
def test_failure_side_depth_is_the_numpy_median(shape, periodic, monkeypatch):
    grid = Grid(lo=[0.0] * len(shape), hi=[1.0] * len(shape), shape=shape, periodic=periodic)
    rng = np.random.default_rng(2)
    cases = [rng.normal(size=shape), np.abs(rng.normal(size=shape))]
    spiked = rng.normal(size=shape)
    spiked.reshape(-1)[3] = np.inf
    cases.append(spiked)
    compiled = [certificate.failure_side_depth(grid, v, 3) for v in cases]
    monkeypatch.setattr(certificate, "_jumps_across", None)  # the numpy path
    assert compiled == [certificate.failure_side_depth(grid, v, 3) for v in cases]


def test_the_march_keeps_no_table_and_allocates_a_few_bytes_per_cell():
    """config/quadcopter_neural.yaml's band march on 21x17x31x17: with compiled dynamics no table is
    built, and the march allocates (numpy, tracemalloc peak) at least 90 bytes per cell less than with
    the table (which alone takes 97); the same counts as with the table."""
    base = RefineProblem.from_file(str(find_config("quadcopter_neural.yaml"))).with_overrides(
        grid_shape=[21, 17, 31, 17], max_iterations=60)
    v0 = base.initial_values()
    out = {}
    for source in ("table", "compiled"):
        problem = base.with_overrides(dynamics=source)
        solver = make_solver(problem.solver_name, problem.grid, problem.dynamics, problem.settings)
        solver.run(v0.copy())  # compile
        solver = make_solver(problem.solver_name, problem.grid, problem.dynamics, problem.settings)
        start = v0.copy()  # the caller's input, not counted
        tracemalloc.start()
        res = solver.run(start)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        out[source] = (res.hamiltonians, len(res.iterations), res.kernel_cells, peak / problem.grid.size,
                       solver.evaluator.table is None)
    assert out["table"][:3] == out["compiled"][:3]
    assert out["compiled"][4] and not out["table"][4]
    assert out["table"][3] - out["compiled"][3] > 90, out
