"""Bad input gets a clear error naming the field."""
import numpy as np
import pytest

from march_ros import BoundaryMarch, Cruise, Grid, SolverSettings, make_system
from march_ros.problem import RefineProblem
from march_ros.cli import main


def _solver(**kw):
    return BoundaryMarch(Grid([-20, 20], [20, 80], [11, 11]), Cruise(), SolverSettings(**kw))


def test_values_shape_mismatch():
    with pytest.raises(ValueError, match="values: shape"):
        _solver().run(np.zeros((10, 11)))


def test_nan_in_values():
    v = np.zeros((11, 11))
    v[3, 4] = np.nan
    with pytest.raises(ValueError, match=r"values: 1 NaN/Inf entries \(first at index \(3, 4\)\)"):
        _solver().run(v)


def test_unknown_system():
    with pytest.raises(ValueError, match="unknown system 'bicycle'"):
        make_system("bicycle")
    with pytest.raises(ValueError, match="cannot import module"):
        make_system("no_such_mod:Thing")


def test_lo_not_below_hi():
    with pytest.raises(ValueError, match=r"lo\[1\]=80.0 must be < hi\[1\]=20.0"):
        Grid([-20, 80], [20, 20], [11, 11])


@pytest.mark.parametrize("eps", [0, -1, float("nan")])
def test_eps_must_be_positive(eps):
    with pytest.raises(ValueError, match="eps: the band half-width must be a number > 0"):
        _solver(eps=eps)


def test_unknown_scheme():
    with pytest.raises(ValueError, match="scheme: unknown scheme 'weno7'"):
        _solver(scheme="weno7")


def test_unknown_dissipation():
    with pytest.raises(ValueError, match=r"dissipation: must be one of \['auto', 'upwind', 'llf'\], got 'godunov'"):
        _solver(dissipation="godunov")


def test_unknown_parameter_and_config_field():
    with pytest.raises(ValueError, match=r"unknown parameter\(s\) \['mas'\]"):
        Cruise(mas=3)
    cfg = {"system": {"name": "cruise"}, "grid": {"lo": [0, 0], "hi": [1, 1], "shape": [5]}}
    with pytest.raises(ValueError, match="grid.shape: must have 2 entries"):
        RefineProblem.from_dict(cfg)


def test_cli_reports_errors_with_exit_code_2(capsys):
    assert main(["refine", "--grid", "75", "--json"]) == 2
    assert "grid.shape: must have 2 entries" in capsys.readouterr().err


def test_cli_oracle_needs_an_mlp_nominal(capsys):
    assert main(["refine", "--grid", "11,11", "--oracle", "0"]) == 2
    assert "--oracle: needs nominal.type mlp" in capsys.readouterr().err


@pytest.mark.parametrize("meta, what", [({"scheme": "weno9"}, "scheme: unknown scheme 'weno9'"),
                                        ({"settings": {"boundary": "mirror"}}, "boundary: unknown boundary"),
                                        ({"settings": {"dissipation": "magic"}}, "dissipation: unknown")])
def test_a_grid_files_bad_certificate_setting_is_named_with_where_it_comes_from(meta, what):
    from march_ros.certificate import certificate_settings

    with pytest.raises(ValueError, match=f"certificate settings: {what}.*the file's meta 'scheme'/'settings'"):
        certificate_settings(meta)
