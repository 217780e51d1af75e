"""DynamicsTable: the cached f, g, k give the same Hamiltonians, each cell computed once."""
import numpy as np

from march_ros.dynamics_table import DynamicsTable
from march_ros.grid import Grid
from march_ros.hamiltonian import HamiltonianEvaluator
from march_ros.systems.quadcopter import Quadcopter

GRID = Grid(lo=[0.0, -8.0, -np.pi, -10.0], hi=[10.0, 8.0, np.pi, 10.0], shape=(11, 9, 13, 9),
            periodic=(False, False, True, False))


def test_table_gives_the_same_hamiltonians_and_computes_each_cell_once():
    rng = np.random.default_rng(3)
    values = rng.normal(size=GRID.size)
    with_table = HamiltonianEvaluator(GRID, Quadcopter(), "weno5")
    without = HamiltonianEvaluator(GRID, Quadcopter(), "weno5", table_bytes=0)
    assert with_table.table is not None and without.table is None
    a_cells = np.unique(rng.integers(0, GRID.size, size=300))
    b_cells = np.unique(rng.integers(0, GRID.size, size=300))
    for cells in (a_cells, b_cells, a_cells):
        a = with_table.evaluate(values, cells)
        b = without.evaluate(values, cells)
        np.testing.assert_array_equal(a.hamiltonian, b.hamiltonian)
        np.testing.assert_array_equal(a.cfl_rate, b.cfl_rate)
    assert with_table.table.computed == np.union1d(a_cells, b_cells).size


def test_table_is_not_made_when_over_the_limit():
    need = DynamicsTable.nbytes(GRID, Quadcopter())
    assert HamiltonianEvaluator(GRID, Quadcopter(), "weno5", table_bytes=need - 1).table is None
    assert HamiltonianEvaluator(GRID, Quadcopter(), "weno5", table_bytes=need).table is not None
