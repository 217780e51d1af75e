"""DynamicsTable (``dynamics_source="table"``): the cached f, g, k give the same Hamiltonians, each cell computed once."""
import numpy as np
import pytest

from march_ros.dynamics_table import DynamicsTable
from march_ros.grid import Grid
from march_ros.hamiltonian import HamiltonianEvaluator
from march_ros.systems.quadcopter import Quadcopter

GRID = Grid(lo=[0.0, -8.0, -np.pi, -10.0], hi=[10.0, 8.0, np.pi, 10.0], shape=(11, 9, 13, 9),
            periodic=(False, False, True, False))


@pytest.mark.parametrize("fill_all", [False, True])
def test_table_gives_the_same_hamiltonians_and_computes_each_cell_once(fill_all, monkeypatch):
    """Filled cell by cell (a grid over FILL_ALL_CELLS) or whole at the first miss: the same
    Hamiltonians as the dynamics computed at every call, each cell's dynamics computed once."""
    from march_ros import dynamics_table

    monkeypatch.setattr(dynamics_table, "FILL_ALL_CELLS", GRID.size if fill_all else GRID.size - 1)
    rng = np.random.default_rng(3)
    values = rng.normal(size=GRID.size)
    with_table = HamiltonianEvaluator(GRID, Quadcopter(), "weno5", dynamics_source="table")
    without = HamiltonianEvaluator(GRID, Quadcopter(), "weno5", table_bytes=0, dynamics_source="table")
    assert with_table.table is not None and without.table is None
    assert with_table.table.alpha is not None  # WENO5 llf: the table keeps the LF coefficients and rates
    a_cells = np.unique(rng.integers(0, GRID.size, size=300))
    b_cells = np.unique(rng.integers(0, GRID.size, size=300))
    for cells in (a_cells, b_cells, a_cells):
        a = with_table.evaluate(values, cells)
        b = without.evaluate(values, cells)
        np.testing.assert_array_equal(a.hamiltonian, b.hamiltonian)
        np.testing.assert_array_equal(a.cfl_rate, b.cfl_rate)
    assert with_table.table.computed == (GRID.size if fill_all else np.union1d(a_cells, b_cells).size)


def test_table_is_not_made_when_over_the_limit():
    need = DynamicsTable.nbytes(GRID, Quadcopter())
    assert HamiltonianEvaluator(GRID, Quadcopter(), "weno5", table_bytes=need - 1, dynamics_source="table").table is None
    assert HamiltonianEvaluator(GRID, Quadcopter(), "weno5", table_bytes=need, dynamics_source="table").table is not None


def test_table_keeps_llf_rates_only_when_they_fit_and_for_its_own_bounds():
    """The LF coefficients and CFL rates come with the table when the table fits with them (else the
    kernel computes them: the same bits); they are read only for the bounds they were computed for."""
    rng = np.random.default_rng(5)
    values = rng.normal(size=GRID.size)
    cells = np.unique(rng.integers(0, GRID.size, size=400))
    plain = DynamicsTable.nbytes(GRID, Quadcopter())
    full = DynamicsTable.nbytes(GRID, Quadcopter(), with_llf_rates=True)
    assert full == plain + GRID.size * 8 * (GRID.ndim + 1)
    out = []
    for budget, rates in ((full, True), (full - 1, False)):
        ev = HamiltonianEvaluator(GRID, Quadcopter(), "weno5", table_bytes=budget, dynamics_source="table")
        assert (ev.table.alpha is not None) == rates
        out.append(ev.evaluate(values, cells))
    np.testing.assert_array_equal(out[0].hamiltonian, out[1].hamiltonian)
    np.testing.assert_array_equal(out[0].cfl_rate, out[1].cfl_rate)
    first = HamiltonianEvaluator(GRID, Quadcopter(), "first", table_bytes=full, dynamics_source="table")
    assert first.table.alpha is None  # other schemes do not read them
    table = HamiltonianEvaluator(GRID, Quadcopter(), "weno5", table_bytes=full, dynamics_source="table").table
    q = Quadcopter()
    lo, hi = (np.atleast_1d(np.asarray(b, dtype=float)) for b in (q.control_lo, q.control_hi))
    none = np.zeros(0)
    assert table.llf_rates(lo, hi, none, none) is not None
    assert table.llf_rates(lo, 0.5 * hi, none, none) is None
    assert table.llf_rates(lo[:1], hi[:1], none, none) is None
