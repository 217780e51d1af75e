"""Grid geometry and signed distance in state units."""
import numpy as np

from march_ros import Grid, signed_distance
from march_ros.problem import RefineProblem
from march_ros.value_grid import ValueGrid


def test_spacing_and_periodic_axes():
    g = Grid([0, -np.pi], [10, np.pi], [11, 8], [False, True])
    np.testing.assert_allclose(g.spacing, [1.0, np.pi / 4])
    assert g.axes[0][-1] == 10 and g.axes[1][-1] < np.pi


def test_signed_distance_is_in_state_units():
    g = Grid([0, 0], [10, 1], [101, 11])
    x, _ = g.mesh()
    sd = signed_distance(g, x >= 4.0)
    # the boundary lies half-way between 3.9 and 4.0, at 3.95
    np.testing.assert_allclose(sd[60, 5], 2.05, atol=1e-9)
    np.testing.assert_allclose(sd[20, 5], -1.95, atol=1e-9)


def test_signed_distance_wraps_periodic_axes():
    g = Grid([-np.pi, 0], [np.pi, 1], [40, 5], [True, False])
    th, _ = g.mesh()
    inside = np.abs(th) > 2.5  # one connected set across the wrap
    sd = signed_distance(g, inside)
    assert sd[0, 2] > 0 and sd[-1, 2] > 0 and abs(sd[0, 2] - sd[-1, 2]) < g.spacing[0] + 1e-9


def test_boxes_nominal_matches_failure_margin():
    base = {"system": {"name": "cruise"}, "grid": {"lo": [-20, 20], "hi": [20, 80], "shape": [41, 61]}}
    a = RefineProblem.from_dict(dict(base, nominal={"type": "failure_margin"})).initial_values()
    b = RefineProblem.from_dict(dict(base, nominal={"type": "boxes", "boxes": [
        {"lo": [-20, 20], "hi": [20, 39.99]}, {"lo": [-20, 60.01], "hi": [20, 80]}]})).initial_values()
    assert np.array_equal(a >= 0, b >= 0)
    assert np.abs(a - b).max() <= 0.5 + 1e-9  # half a cell


def test_value_grid_file_roundtrip_and_checksum(tmp_path):
    p = RefineProblem.from_file("config/cruise.yaml").with_overrides(grid_shape=[31, 31])
    r = p.solve()
    path = p.value_grid(r).save(str(tmp_path / "r.npz"))
    with np.load(path, allow_pickle=False) as z:
        assert {"values", "lo", "hi", "periodic", "axis_0", "axis_1"} <= set(z.files)
    vg = ValueGrid.load(path)
    assert np.array_equal(vg.values, r.values) and vg.meta["problem_hash"] == p.problem_hash()
    raw = dict(np.load(path, allow_pickle=False))
    raw["values"] = raw["values"] + 1e-9
    np.savez(tmp_path / "bad.npz", **raw)
    import pytest

    with pytest.raises(ValueError, match="checksum mismatch"):
        ValueGrid.load(str(tmp_path / "bad.npz"))


def _signed_distance_brute_force(g: Grid, inside: np.ndarray) -> np.ndarray:
    """Every cell against every cell of the other side, periodic axes by their shortest wrap."""
    idx = np.stack(np.unravel_index(np.arange(inside.size), inside.shape), axis=1)
    flat = inside.reshape(-1)
    out = np.empty(inside.size)
    n = np.array(inside.shape)
    for c in range(inside.size):
        other = idx[flat != flat[c]]
        off = np.abs(other - idx[c])
        off = np.where(np.array(g.periodic), np.minimum(off, n - off), off)
        d = np.sqrt((((off * g.spacing) ** 2).sum(axis=1)).min()) - 0.5 * float(np.min(g.spacing))
        out[c] = d if flat[c] else -d
    return out.reshape(inside.shape)


def test_signed_distance_equals_brute_force_on_random_masks():
    """Up to three axes, any of them periodic, odd and even lengths down to 2 nodes."""
    rng = np.random.default_rng(7)
    checked = 0
    while checked < 60:
        nd = int(rng.integers(1, 4))
        shape = [int(s) for s in rng.integers(2, 10, nd)]
        periodic = [bool(b) for b in rng.integers(0, 2, nd)]
        g = Grid([0.0] * nd, list(rng.uniform(1.0, 5.0, nd)), shape, periodic)
        inside = rng.random(shape) < rng.uniform(0.05, 0.95)
        if inside.all() or not inside.any():
            continue
        np.testing.assert_allclose(signed_distance(g, inside), _signed_distance_brute_force(g, inside),
                                   rtol=0, atol=1e-12, err_msg=f"shape {shape} periodic {periodic}")
        checked += 1


def test_a_file_with_a_valid_checksum_and_a_malformed_field_gives_a_value_error(tmp_path):
    """A field of the wrong kind (here ``axis_names`` as a 0-d array), with the checksum recomputed:
    ValueError naming the file, not a TypeError (the filter node's configure catches ValueError and
    reports the parameter)."""
    import pytest

    from march_ros.value_grid import _checksum

    p = RefineProblem.from_file("config/cruise.yaml").with_overrides(grid_shape=[31, 31])
    path = p.value_grid(p.solve()).save(str(tmp_path / "r.npz"))
    raw = dict(np.load(path, allow_pickle=False))
    raw["axis_names"] = np.array("v")
    raw["checksum"] = np.array(_checksum(raw))
    bad = str(tmp_path / "bad.npz")
    np.savez(bad, **raw)
    with pytest.raises(ValueError, match="bad.npz: not a valid value grid file"):
        ValueGrid.load(bad)


def test_a_periodic_axis_must_span_its_period_and_hold_three_points():
    """A review wrapped rotating_drift's theta over [pi/3, 5 pi/3) and got a certified kernel 21 cells
    beyond the exact one: such grids are refused, in problem files and in grids to certify."""
    import copy

    import pytest

    from march_ros.certificate import certify_value_grid

    cfg = {"system": {"name": "rotating_drift"}, "grid": {"lo": [np.pi / 3, -1.5], "hi": [5 * np.pi / 3, 1.5],
                                                          "shape": [32, 31]}}
    with pytest.raises(ValueError, match="periodic axis theta must be its period"):
        RefineProblem.from_dict(cfg)
    ok = RefineProblem.from_dict(dict(cfg, grid={"lo": [-np.pi, -1.5], "hi": [np.pi, 1.5], "shape": [32, 31]}))
    vg = ok.value_grid(ok.solve())
    assert certify_value_grid(vg, ok.dynamics)[0].passed
    bad = copy.deepcopy(vg)
    bad.grid = Grid([np.pi / 3, -1.5], [5 * np.pi / 3, 1.5], [32, 31], [True, False])
    with pytest.raises(ValueError, match="ValueGrid.grid.hi - ValueGrid.grid.lo along the periodic axis theta"):
        certify_value_grid(bad, ok.dynamics)
    bad.grid = Grid([-np.pi, -1.5], [np.pi, 1.5], [32, 31], [False, False])
    with pytest.raises(ValueError, match="ValueGrid.grid.periodic: axis theta is periodic"):
        certify_value_grid(bad, ok.dynamics)
    from march_ros.hamiltonian import HamiltonianEvaluator

    short = Grid([-np.pi, -1.5], [np.pi, 1.5], [2, 31], [True, False])
    with pytest.raises(ValueError, match="periodic axis needs at least 3 points for scheme weno5"):
        HamiltonianEvaluator(short, ok.dynamics, "weno5")
    HamiltonianEvaluator(short, ok.dynamics, "eno2")  # radius 2: two points wrap once
