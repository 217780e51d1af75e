"""Stencil dilation (march_ros.dilation) against a brute-force roll-based reference."""
import numpy as np
import pytest

from march_ros.dilation import dilate, dilate_in_band
from march_ros.grid import Grid


def brute_force(shape, periodic, radius, cells):
    m = np.zeros(shape, dtype=bool).reshape(-1)
    m[cells] = True
    m = m.reshape(shape)
    out = m.copy()
    for d, n in enumerate(shape):
        for o in range(-radius, radius + 1):
            if o == 0:
                continue
            shifted = np.roll(m, o, axis=d)
            if not periodic[d]:  # cells rolled across the edge do not count
                sl = [slice(None)] * len(shape)
                sl[d] = slice(0, o) if o > 0 else slice(n + o, n)
                shifted[tuple(sl)] = False
            out |= shifted
    return np.flatnonzero(out)


@pytest.mark.parametrize("shape,periodic", [((7, 9), (False, False)), ((5, 6, 8), (False, True, False)),
                                            ((6, 5, 7, 4), (False, False, True, True))])
@pytest.mark.parametrize("radius", [1, 2, 3, 6])  # 6: past the length of the periodic axes of 4 and 7
def test_dilate_matches_brute_force(shape, periodic, radius):
    grid = Grid(lo=[0.0] * len(shape), hi=[1.0] * len(shape), shape=shape, periodic=periodic)
    rng = np.random.default_rng(radius)
    cells = np.unique(rng.integers(0, grid.size, size=max(3, grid.size // 20)))
    mark = np.zeros(grid.size, dtype=bool)
    got = dilate(grid, radius, cells, mark)
    np.testing.assert_array_equal(got, brute_force(shape, periodic, radius, cells))
    assert not mark.any(), "the scratch mark must be left all-False"
    # edge and corner cells (wrap or clip)
    corners = np.array([0, grid.size - 1])
    np.testing.assert_array_equal(dilate(grid, radius, corners), brute_force(shape, periodic, radius, corners))


@pytest.mark.parametrize("spread", ["scattered", "compact"])
@pytest.mark.parametrize("periodic", [(False, False, False), (True, False, True)])
def test_serial_dilation_scans_or_sorts_to_the_same_list(spread, periodic):
    """A few cells far apart (a long marked span: the listed cells are sorted) and a compact blob
    (a short span: it is scanned in order) give the brute-force list either way."""
    from march_ros import dilation

    shape = (60, 50, 40)
    grid = Grid(lo=[0.0] * 3, hi=[1.0] * 3, shape=shape, periodic=periodic)
    rng = np.random.default_rng(7)
    if spread == "scattered":
        cells = np.unique(rng.integers(0, grid.size, size=6))
        assert cells[-1] - cells[0] > dilation._SCAN_PER_SORTED * 6 * 7 * 4  # the sort branch
    else:
        blob = np.stack(np.meshgrid(np.arange(20, 24), np.arange(10, 15), np.arange(0, 40), indexing="ij"), -1)
        cells = np.ravel_multi_index(blob.reshape(-1, 3).T, shape)
        cells = np.unique(cells[rng.random(cells.size) < 0.5])
    mark = np.zeros(grid.size, dtype=bool)
    for radius in (1, 3):
        np.testing.assert_array_equal(dilate(grid, radius, cells, mark), brute_force(shape, periodic, radius, cells))
        assert not mark.any()
        values = rng.uniform(-1, 1, size=grid.size)
        full = brute_force(shape, periodic, radius, cells)
        np.testing.assert_array_equal(dilate_in_band(grid, radius, cells, values, -0.5, 0.5, mark),
                                      full[(values[full] > -0.5) & (values[full] < 0.5)])
        assert not mark.any()


def test_dilate_in_band_keeps_only_band_cells():
    grid = Grid(lo=[0.0, 0.0], hi=[1.0, 1.0], shape=(20, 30), periodic=(False, True))
    rng = np.random.default_rng(0)
    values = rng.uniform(-2, 2, size=grid.size)
    cells = np.unique(rng.integers(0, grid.size, size=40))
    full = dilate(grid, 3, cells)
    got = dilate_in_band(grid, 3, cells, values, -0.5, 1.0)
    np.testing.assert_array_equal(got, full[(values[full] > -0.5) & (values[full] < 1.0)])
    assert dilate(grid, 3, np.array([], dtype=np.int64)).size == 0


@pytest.mark.parametrize("use_band", [False, True])
def test_threaded_dilation_matches_serial(use_band, monkeypatch):
    """Above PARALLEL_MIN_CELLS the threaded build runs: same sorted cells, mark left clear."""
    from march_ros import dilation

    monkeypatch.setattr(dilation, "DENSE_MIN_FRACTION_INV", 1)  # the sparse build unless the set is the whole grid
    ran = []
    threaded = dilation._dilate_threaded
    monkeypatch.setattr(dilation, "_dilate_threaded", lambda *a: ran.append(1) or threaded(*a))
    grid = Grid(lo=[0.0] * 4, hi=[1.0] * 4, shape=(23, 17, 25, 19), periodic=(False, False, True, False))
    rng = np.random.default_rng(7)
    cells = np.unique(rng.integers(0, grid.size, size=3 * dilation.PARALLEL_MIN_CELLS))
    assert cells.size >= dilation.PARALLEL_MIN_CELLS
    values = rng.uniform(-2, 2, size=grid.size)
    mark = np.zeros(grid.size, dtype=bool)
    if use_band:
        got = dilate_in_band(grid, 3, cells, values, -0.5, 1.0, mark)
        full = brute_force(grid.shape, grid.periodic, 3, cells)
        ref = full[(values[full] > -0.5) & (values[full] < 1.0)]
    else:
        got = dilate(grid, 3, cells, mark)
        ref = brute_force(grid.shape, grid.periodic, 3, cells)
    np.testing.assert_array_equal(got, ref)
    assert not mark.any()
    assert ran == [1], "the threaded build must have run"


def test_threaded_build_takes_sets_of_a_short_span(monkeypatch):
    """From SPAN_PARALLEL_MIN_CELLS cells the threaded build runs when the span it scans is short: a
    compact 4-D slab does (and gives the brute-force list), a thin slab of a 6-D grid (whose span
    holds two strides of the first axis) and a scattered 4-D set stay serial."""
    from march_ros import dilation

    monkeypatch.setattr(dilation, "DENSE_MIN_FRACTION_INV", 1)  # the sparse builds
    calls = []
    for name in ("_dilate", "_dilate_threaded"):
        build = getattr(dilation, name)
        monkeypatch.setattr(dilation, name, lambda *a, _b=build, _n=name: calls.append(_n) or _b(*a))
    grid4 = Grid(lo=[0.0] * 4, hi=[1.0] * 4, shape=(31, 25, 41, 25), periodic=(False, False, True, False))
    slab = np.arange(grid4.size // 3, grid4.size // 3 + dilation.SPAN_PARALLEL_MIN_CELLS)
    np.testing.assert_array_equal(dilate(grid4, 1, slab), brute_force(grid4.shape, grid4.periodic, 1, slab))
    assert calls == ["_dilate_threaded"]
    assert not dilation._threaded_pays(grid4, 1, slab[:-1])  # below SPAN_PARALLEL_MIN_CELLS
    scattered = np.unique(np.random.default_rng(3).integers(0, grid4.size, size=2 * slab.size))
    assert not dilation._threaded_pays(grid4, 1, scattered)
    grid6 = Grid(lo=[0.0] * 6, hi=[1.0] * 6, shape=(21,) * 6, periodic=(False,) * 4 + (True, False))
    assert not dilation._threaded_pays(grid6, 1, np.arange(10**6, 10**6 + 40_000))
    assert dilation._threaded_pays(grid6, 1, np.arange(10**6, 10**6 + dilation.PARALLEL_MIN_CELLS))


@pytest.mark.parametrize("shape,periodic", [((6, 5, 7, 4), (False, False, True, True)), ((3, 9), (True, False)),
                                            ((2, 11, 5), (False, True, True)), ((40, 30, 50), (False, True, False))])
@pytest.mark.parametrize("radius", [1, 2, 3])
@pytest.mark.parametrize("use_band", [False, True])
def test_dense_dilation_of_large_sets_matches_brute_force(shape, periodic, radius, use_band):
    """A set of at least 1/DENSE_MIN_FRACTION_INV of the grid takes the dense path (shifted masks):
    the same sorted cells as the brute force and as the sparse builds, the scratch mark left clear.
    The shapes include axes shorter than the stencil, periodic and not, and a grid of several blocks
    of the threaded band test and listing."""
    from march_ros import dilation

    grid = Grid(lo=[0.0] * len(shape), hi=[1.0] * len(shape), shape=shape, periodic=periodic)
    rng = np.random.default_rng(radius + 10 * len(shape))
    cells = np.flatnonzero(rng.random(grid.size) < 0.3)
    assert cells.size * dilation.DENSE_MIN_FRACTION_INV >= grid.size  # the dense path runs
    values = rng.uniform(-2, 2, size=grid.size)
    mark = np.zeros(grid.size, dtype=bool)
    full = brute_force(shape, periodic, radius, cells)
    if use_band:
        got = dilate_in_band(grid, radius, cells, values, -0.5, 1.0, mark)
        ref = full[(values[full] > -0.5) & (values[full] < 1.0)]
    else:
        got = dilate(grid, radius, cells, mark)
        ref = full
    np.testing.assert_array_equal(got, ref)
    assert not mark.any()
    sparse = dilation._dilate(cells, np.asarray(shape, dtype=np.int64), grid.strides,
                              np.asarray(periodic, dtype=np.bool_), radius, mark.view(np.uint8),
                              values, -0.5, 1.0, use_band)
    np.testing.assert_array_equal(got, sparse)


@pytest.mark.parametrize("shape,periodic", [((7, 9), (False, True)), ((6, 5, 7, 4), (False, False, True, True))])
@pytest.mark.parametrize("radius", [1, 3])
def test_stale_cells_matches_brute_force(shape, periodic, radius):
    """stale_cells keeps a cell when some cell of its cross changed at or after its last evaluation."""
    from march_ros.dilation import stale_cells

    grid = Grid(lo=[0.0] * len(shape), hi=[1.0] * len(shape), shape=shape, periodic=periodic)
    rng = np.random.default_rng(radius)
    last_change = rng.integers(-1, 30, size=grid.size).astype(np.int32)
    last_change[rng.random(grid.size) < 0.7] = -1  # most cells never changed
    last_eval = rng.integers(-1, 30, size=grid.size).astype(np.int32)
    cells = np.unique(rng.integers(0, grid.size, size=grid.size // 3))
    want = [c for c in cells
            if last_change[brute_force(shape, periodic, radius, np.array([c]))].max() >= last_eval[c]]
    np.testing.assert_array_equal(stale_cells(grid, radius, cells, last_change, last_eval), want)
    assert 0 < len(want) < cells.size  # both outcomes occur


@pytest.mark.parametrize("shape,periodic", [((75, 75), (False, False)), ((13, 9), (True, False)),
                                            ((6, 11, 7), (False, True, True)), ((5, 4, 9, 6), (True, False, True, False))])
@pytest.mark.parametrize("radius", [1, 2, 4, 9, 15])  # 9: cruise's outside_cells; 15: past every axis's length
@pytest.mark.parametrize("density", [0.01, 0.2, 0.7])
def test_near_kernel_mask_sweeps_give_the_dilation(shape, periodic, radius, density):
    """The line sweeps of near_kernel_mask give the brute-force cross dilation of the kernel, for
    sparse and dense kernels, periodic axes and radii past the axis lengths."""
    from march_ros.dilation import near_kernel_mask

    grid = Grid(lo=[0.0] * len(shape), hi=[1.0] * len(shape), shape=shape, periodic=periodic)
    rng = np.random.default_rng(radius + int(100 * density))
    values = np.where(rng.random(grid.size) < density, rng.random(grid.size), -0.5 - rng.random(grid.size))
    reach = np.zeros(grid.size, dtype=bool)
    reach[brute_force(shape, periodic, radius, np.flatnonzero(values >= 0))] = True
    np.testing.assert_array_equal(near_kernel_mask(grid, radius, values), reach)
    if 0 < (values >= 0).sum():
        assert reach.sum() > (values >= 0).sum() or reach.all()


@pytest.mark.parametrize("shape,periodic", [((7, 9), (False, True)), ((6, 5, 7, 4), (False, False, True, True))])
@pytest.mark.parametrize("radius", [1, 3, 6])
def test_near_kernel_matches_brute_force(shape, periodic, radius):
    """near_kernel keeps a cell when its cross holds a kernel cell (V >= 0); near_kernel_mask is the same
    test on every cell."""
    from march_ros.dilation import near_kernel, near_kernel_mask

    grid = Grid(lo=[0.0] * len(shape), hi=[1.0] * len(shape), shape=shape, periodic=periodic)
    rng = np.random.default_rng(10 + radius)
    values = -0.01 - rng.random(grid.size)
    values[rng.choice(grid.size, 2, replace=False)] = [0.0, 0.3]  # two kernel cells (V = 0 counts)
    reach = np.zeros(grid.size, dtype=bool)
    reach[brute_force(shape, periodic, radius, np.flatnonzero(values >= 0))] = True
    cells = np.unique(rng.integers(0, grid.size, size=grid.size // 2))
    np.testing.assert_array_equal(near_kernel(grid, radius, cells, values), cells[reach[cells]])
    np.testing.assert_array_equal(near_kernel_mask(grid, radius, values), reach)
    assert 0 < reach[cells].sum() < cells.size  # both outcomes occur
