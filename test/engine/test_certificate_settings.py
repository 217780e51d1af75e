"""The settings a certificate is recomputed with are checked: a NaN or infinite tolerance, depth or
tube width would turn the comparisons that count leaks off (found by a review: ``tol: NaN`` in a
file's metadata passed a grid with 240 leaky cells through the filter's tolerance cap)."""
import copy

import numpy as np
import pytest

from march_ros import cli
from march_ros.certificate import certificate_settings, certify, certify_value_grid
from march_ros.grid import Grid
from march_ros.problem import RefineProblem
from march_ros.solvers import SolverSettings


@pytest.fixture(scope="module")
def cruise():
    p = RefineProblem.from_file("config/cruise.yaml").with_overrides(grid_shape=[31, 31])
    r = p.solve()
    assert r.certificate.passed
    return p, p.value_grid(r)


def _leaky(vg):
    bad = copy.deepcopy(vg)
    bad.values = vg.values + 0.5  # a larger kernel than the certified one: it leaks
    return bad


@pytest.mark.parametrize("tol", [float("nan"), float("inf"), -1.0])
def test_a_bad_tolerance_in_the_file_is_refused_not_read_as_passed(cruise, tol):
    p, vg = cruise
    bad = _leaky(vg)
    assert not certify_value_grid(bad, p.dynamics)[0].passed
    bad.meta = copy.deepcopy(bad.meta)
    bad.meta["certificate"]["tol"] = tol
    with pytest.raises(ValueError, match="certificate tol"):
        certify_value_grid(bad, p.dynamics, max_tol=1e-3)


def test_the_consumers_cap_holds_for_a_large_tolerance(cruise):
    p, vg = cruise
    bad = _leaky(vg)
    bad.meta = copy.deepcopy(bad.meta)
    bad.meta["certificate"]["tol"] = 1e9
    # the file's own tolerance lets every leak through: refused on it alone (tol against the rate scale)
    own = certify_value_grid(bad, p.dynamics)[0]
    assert own.leaky_cells == 0 and not own.passed
    assert [w for w in own.reasons() if w.startswith("tol 1e+09 is")], own.reasons()
    c, s = certify_value_grid(bad, p.dynamics, max_tol=1e-3)
    assert s["tol"] == 1e-3 and not c.passed


@pytest.mark.parametrize("key, value", [("below", float("nan")), ("below", -1.0), ("eps", float("nan")),
                                        ("outside_cells", 0), ("outside_cells", -3), ("outside_cells", 1.5),
                                        ("outside_cells", True)])
def test_bad_failure_side_settings_are_refused(key, value):
    meta = {"certificate": {"eps": 1.0, "below": 3.0, "tol": 1e-3, key: value}, "settings": {}}
    with pytest.raises(ValueError, match=f"certificate {key}"):
        certificate_settings(meta)


@pytest.mark.parametrize("flag", ["nan", "inf", "-1"])
def test_verify_refuses_a_bad_tolerance_flag(cruise, tmp_path, flag, capsys):
    _, vg = cruise
    path = str(tmp_path / "bad.npz")
    _leaky(vg).save(path)
    assert cli.main(["verify", path]) == 3
    assert cli.main(["verify", path, "--tol", flag]) == 2
    assert "certificate tol" in capsys.readouterr().err


@pytest.mark.parametrize("tol", [float("nan"), float("inf"), True])
def test_the_solver_refuses_a_bad_tolerance(tol):
    with pytest.raises(ValueError, match="tol"):
        SolverSettings(tol=tol).validate()


def test_an_empty_kernel_is_not_certified():
    p = RefineProblem.from_file("config/cruise.yaml")
    g = Grid(p.grid.lo, p.grid.hi, [9, 9])
    c = certify(g, p.dynamics, -np.ones(g.shape), "weno5", 1.0, 1e-3, below=3.0)
    assert c.leaky_cells == 0 and not c.passed
    assert c.reasons() == ["the kernel is empty: no state is certified safe"]


@pytest.mark.parametrize("kw, field", [(dict(max_dt=-1.0), "max_dt"), (dict(max_dt=float("nan")), "max_dt"),
                                       (dict(max_dt=0.0), "max_dt"), (dict(max_dt="abc"), "max_dt"),
                                       (dict(max_iterations=float("inf")), "max_iterations"),
                                       (dict(max_iterations=2.7), "max_iterations"),
                                       (dict(max_iterations=True), "max_iterations"), (dict(cfl=True), "cfl"),
                                       (dict(eps=True), "eps")])
def test_the_solver_refuses_bad_steps_and_counts_naming_the_field(kw, field):
    """A review ran ``max_dt: -1`` into "non-finite Hamiltonians", ``max_dt: 0`` to the iteration cap, and
    ``max_iterations: .inf`` into an OverflowError."""
    with pytest.raises(ValueError, match=field):
        SolverSettings(**kw).validate()
    SolverSettings(max_dt=0.1, max_iterations=20000.0).validate()  # a whole float count is fine
