"""Input validation (issue 11, items 3-4): user dynamics on the grid, problem-file keys, CLI values,
the disturbance box from YAML, and result files that record how to rebuild their system.

User systems come from ``test/user_systems.py`` (on sys.path as ``user_systems``)."""
import json

import numpy as np
import pytest
import yaml

from march_ros.cli import main
from march_ros.dynamics_check import check_dynamics
from march_ros.grid import Grid
from march_ros.problem import RefineProblem
from march_ros.systems import make_system, system_spec
from march_ros.value_grid import ValueGrid, _checksum

import user_systems

DI = "user_systems:DisturbedIntegrator"
GRID = {"lo": [-1.5, -2.0], "hi": [1.5, 2.0], "shape": [31, 31]}


def _cfg(name=DI, **sections):
    cfg = {"system": {"name": name}, "grid": dict(GRID), "solver": {"scheme": "first", "eps": 2.0}}
    cfg.update(sections)
    return cfg


def _grid(shape=(31, 31)):
    return Grid(GRID["lo"], GRID["hi"], list(shape))


# ---- dynamics checked on the grid ----------------------------------------------------------------

def test_a_correct_user_system_passes_the_check():
    check_dynamics(make_system(DI), _grid())
    check_dynamics(make_system("cruise"), Grid([-20, 20], [20, 80], [11, 11]))


@pytest.mark.parametrize("cls, message", [
    ("FewRowsF", r"system 'user_systems:FewRowsF': f returned 1 row\(s\), expected 2 entries"),
    ("WideG", r"system 'user_systems:WideG': g\[0\] has 2 entries, expected 2 x 1 \(state axes x controls\)"),
    ("NarrowK", r"system 'user_systems:NarrowK': k\[0\] has 0 entries, expected 2 x 1 \(state axes x disturbances\)"),
    ("ShortEntryF", r"system 'user_systems:ShortEntryF': f\[0\] has shape \(960,\), expected a scalar or \(961,\)"),
    ("RaisingF", r"system 'user_systems:RaisingF': f raised TypeError: f\(\) needs the speed limit"),
    ("InfiniteControl", r"system 'user_systems:InfiniteControl': control bounds must be finite"),
])
def test_wrong_dynamics_are_refused_naming_system_function_and_shape(cls, message):
    with pytest.raises(ValueError, match=message):
        check_dynamics(make_system(f"user_systems:{cls}"), _grid())


def test_a_nan_in_one_cell_is_found_with_its_state():
    # the only bad cell is the grid's last corner (x = 1.5, v = 2): every cell is evaluated
    with pytest.raises(ValueError, match=r"system 'user_systems:NaNCornerF': f\[1\] is NaN/Inf at 1 cell\(s\), "
                                         r"first at state \(x=1.5, v=2\)"):
        check_dynamics(make_system("user_systems:NaNCornerF"), _grid())
    # in chunks (of 2 rows of the first axis): the last chunk holds it
    with pytest.raises(ValueError, match=r"f\[1\] is NaN/Inf at 1 cell\(s\) of the chunk checked, "
                                         r"first at state \(x=1.5, v=2\)"):
        check_dynamics(make_system("user_systems:NaNCornerF"), _grid(), chunk=62)


def test_the_check_runs_before_the_solver():
    p = RefineProblem.from_dict(_cfg("user_systems:NaNCornerF"))
    with pytest.raises(ValueError, match=r"f\[1\] is NaN/Inf"):
        p.solve()


@pytest.mark.parametrize("solver", ["march", "local", "global"])
def test_a_nan_hamiltonian_inside_a_solver_is_an_error_never_not_leaky(solver):
    """Past the dynamics check (solver called directly): a NaN Hamiltonian raises, naming the state."""
    from march_ros.solvers import SolverSettings, make_solver

    dyn = make_system("user_systems:NaNCornerF")
    grid = Grid([-1.5, -2.0], [1.5, 2.0], [31, 31])
    v0 = np.minimum(1.0 - np.abs(grid.mesh()[0]), 0.9)  # the NaN corner lies in every band
    run = make_solver(solver, grid, dyn, SolverSettings(eps=3.0, band_below=3.0, max_iterations=5))
    with pytest.raises(ValueError, match=r"non-finite (Hamiltonians|CFL rates) .*state \[1\.5, 2\.0\]"):
        run.run(v0)


def test_an_exception_in_the_constructor_names_the_system():
    with pytest.raises(ValueError, match=r"system 'user_systems:RaisingConstructor': constructor raised "
                                         r"RuntimeError: calibration file missing"):
        make_system("user_systems:RaisingConstructor")


def test_failure_margin_exceptions_and_nan_name_the_source():
    p = RefineProblem.from_dict(_cfg("user_systems:RaisingMargin"))
    with pytest.raises(ValueError, match=r"system 'user_systems:RaisingMargin': failure_margin raised "
                                         r"ZeroDivisionError"):
        p.initial_values()
    p = RefineProblem.from_dict(_cfg("user_systems:NaNMargin"))
    with pytest.raises(ValueError, match=r"nominal.type failure_margin \(system 'user_systems:NaNMargin'\): "
                                         r"the initial values are NaN/Inf at \d+ cell\(s\), first at state \(x=0.6"):
        p.initial_values()


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_non_finite_grid_file_and_mlp_sources_are_named(tmp_path):
    good = RefineProblem.from_dict(_cfg())
    vg = ValueGrid(grid=good.grid, values=np.where(good.grid.mesh()[0] > 1.0, np.inf, 0.5), system=DI,
                   system_params={}, axis_names=["x", "v"], axis_units=["m", "m/s"], control_lo=[-1.0],
                   control_hi=[1.0])
    path = vg.save(str(tmp_path / "nan.npz"))
    p = RefineProblem.from_dict(_cfg(nominal={"type": "grid_file", "path": path}))
    with pytest.raises(ValueError, match=r"nominal.path \(.*nan.npz, nominal.type grid_file\): the initial values "
                                         r"are NaN/Inf at \d+ cell\(s\), first at state \(x=1.1"):
        p.initial_values()

    from march_ros.neural.mlp import MLP

    mlp = tmp_path / "huge.npz"
    MLP([np.array([[1e308, 0.0, 0.0, 0.0, 0.0]])], [np.zeros(1)]).save(str(mlp))  # h overflows where z > 1
    q = RefineProblem.from_dict({"system": {"name": "quadcopter"},
                                 "grid": {"lo": [0, -5, -np.pi, -5], "hi": [10, 5, np.pi, 5],
                                          "shape": [6, 5, 6, 5]},
                                 "nominal": {"type": "mlp", "path": str(mlp)}})
    with pytest.raises(ValueError, match=r"nominal.path \(.*huge.npz, nominal.type mlp\): the network output: "
                                         r"the initial values are NaN/Inf at"):
        q.initial_values()


def test_cli_user_code_error_is_exit_2_with_the_system_named(tmp_path, capsys):
    cfg = tmp_path / "raising.yaml"
    cfg.write_text(yaml.safe_dump(_cfg("user_systems:RaisingF")))
    assert main(["refine", "--config", str(cfg), "--json"]) == 2
    err = capsys.readouterr().err
    assert "march refine: error: system 'user_systems:RaisingF': f raised" in err and "Traceback" not in err
    cfg.write_text(yaml.safe_dump(_cfg("user_systems:RaisingConstructor")))
    assert main(["refine", "--config", str(cfg), "--json"]) == 2
    assert "constructor raised RuntimeError: calibration file missing" in capsys.readouterr().err


# ---- problem-file keys -----------------------------------------------------------------------------

@pytest.mark.parametrize("section, value, message", [
    ("system", {"name": DI, "param": {"u_max": 2}},
     r"system: unknown key\(s\) \['param'\]; known: \['name', 'params', 'disturbance'\]"),
    ("grid", dict(GRID, shpe=[5, 5]), r"grid: unknown key\(s\) \['shpe'\]; known: \['lo', 'hi', 'shape'\]"),
    ("nominal", {"type": "failure_margin", "path": "x.npz"},
     r"nominal \(type failure_margin\): unknown key\(s\) \['path'\]; known: \['type'\]"),
    ("nominal", {"type": "boxes", "box": []},
     r"nominal \(type boxes\): unknown key\(s\) \['box'\]; known: \['type', 'boxes'\]"),
    ("nominal", {"type": "grid_file", "path": "x.npz", "shape": [3, 3]},
     r"nominal \(type grid_file\): unknown key\(s\) \['shape'\]; known: \['type', 'path'\]"),
    ("nominal", {"type": "mlp", "pth": "x.npz"},
     r"nominal \(type mlp\): unknown key\(s\) \['pth'\]; known: \['type', 'path'\]"),
    ("solver", {"band_below": "deep"},
     r"band_below: must be a number > 0, 'auto' \(the failure-side depth the certificate needs\) or null"),
    ("solver", {"band_below": 0}, r"band_below: must be a number > 0, 'auto'"),
    ("solver", {"band_below": True}, r"band_below: must be a number > 0, 'auto'"),
    ("certificate", {"epsilon": 1.0},
     r"certificate: unknown key\(s\) \['epsilon'\]; known: \['eps', 'below', 'tol'\]"),
    ("certificate", {"eps": 0}, r"certificate.eps: must be a number > 0, got 0"),
    ("certificate", {"below": -1.0}, r"certificate.below: must be a number > 0, got -1.0"),
    ("certificate", {"tol": -1e-3}, r"certificate.tol: must be a number >= 0, got -0.001"),
])
def test_every_section_refuses_unknown_keys_and_bad_values(section, value, message):
    cfg = _cfg()
    cfg[section] = value
    with pytest.raises(ValueError, match=message):
        RefineProblem.from_dict(cfg)


def test_box_entries_refuse_unknown_keys():
    cfg = _cfg(nominal={"type": "boxes", "boxes": [{"lo": [-9, -9], "hi": [-1, 9], "h": [0, 0]}]})
    with pytest.raises(ValueError, match=r"nominal.boxes\[0\]: unknown key\(s\) \['h'\]; known: \['lo', 'hi'\]"):
        RefineProblem.from_dict(cfg).initial_values()


@pytest.mark.parametrize("kind, what", [("grid_file", ".npz value-grid"), ("mlp", "MLP .npz")])
def test_missing_nominal_path_names_the_key(kind, what):
    with pytest.raises(ValueError, match=rf"nominal.path: give the {what} file for nominal.type {kind}"):
        RefineProblem.from_dict(_cfg(nominal={"type": kind}))


def test_certificate_values_are_used_when_given():
    p = RefineProblem.from_dict(_cfg(certificate={"eps": 0.5, "below": 0.25, "tol": 0.0}))
    assert (p.certificate_eps, p.certificate_below, p.certificate_tol) == (0.5, 0.25, 0.0)


def test_with_overrides_refuses_eps_zero_instead_of_keeping_the_configured_value():
    p = RefineProblem.from_dict(_cfg())
    assert p.with_overrides(eps=None).settings.eps == 2.0
    assert p.with_overrides(eps=0.75).settings.eps == 0.75
    for bad in (0, 0.0, -1.0):
        with pytest.raises(ValueError, match="eps: the band half-width must be a number > 0"):
            p.with_overrides(eps=bad)


# ---- CLI values --------------------------------------------------------------------------------------

@pytest.mark.parametrize("flag, value, message", [
    ("--eps", "0", "must be a number > 0"), ("--eps", "-1", "must be a number > 0"),
    ("--eps", "nan", "must be a number > 0"), ("--tol", "-1", "must be a number >= 0"),
    ("--cfl", "0", r"must be a number in (0, 1]"), ("--cfl", "1.5", r"must be a number in (0, 1]"),
    ("--band-below", "0", "must be a number > 0 or auto"), ("--band-below", "deep", "must be a number > 0 or auto"),
    ("--halo", "0", "must be a whole number >= 1"),
    ("--max-iterations", "0", "must be a whole number >= 1"), ("--grid", "0,5", "every axis needs >= 2"),
    ("--grid", ",", "expected comma-separated integers"), ("--grid", "a,b", "expected comma-separated integers"),
    ("--outside-cells", "-2", "must be a number of cells >= 1 or none"),
    ("--oracle", "-1", "must be a whole number >= 0"),
])
def test_cli_refuses_invalid_values_naming_the_flag(flag, value, message, capsys):
    assert main(["refine", "--grid", "11,11", flag, value]) == 2
    err = capsys.readouterr().err
    assert f"argument {flag}: {message}" in err, err


# ---- disturbance from YAML ---------------------------------------------------------------------------

def test_disturbance_bounds_from_yaml_override_the_class():
    p = RefineProblem.from_dict(_cfg(system={"name": DI, "disturbance": {"lo": [-0.5], "hi": [0.3]}}))
    assert p.dynamics.disturbance_lo.tolist() == [-0.5] and p.dynamics.disturbance_hi.tolist() == [0.3]
    assert make_system(DI).disturbance_lo.tolist() == [-0.2]  # the class keeps its own
    x, pv = [np.array([0.0]), np.array([0.0])], [np.array([0.0]), np.array([1.0])]
    # H = max_u min_d p_v (u + d) = u_max + d_lo
    assert p.dynamics.hamiltonian(x, pv)[0] == pytest.approx(0.5)
    assert make_system(DI).hamiltonian(x, pv)[0] == pytest.approx(0.8)
    assert p.problem_hash() != RefineProblem.from_dict(_cfg()).problem_hash()
    # a system that has k but declares no bounds takes them from the file
    q = RefineProblem.from_dict(_cfg(system={"name": "user_systems:NoDeclaredBounds",
                                             "disturbance": {"lo": [-0.1], "hi": [0.1]}}))
    assert q.dynamics.disturbance_dim == 1


@pytest.mark.parametrize("system, message", [
    ({"name": "cruise", "disturbance": {"lo": [-1], "hi": [1]}},
     r"system.disturbance: system 'cruise' has no disturbance input k\(x\)"),
    ({"name": DI, "disturbance": {"lo": [-1, -1], "hi": [1, 1]}},
     r"system.disturbance.lo: system 'user_systems:DisturbedIntegrator' has 1 disturbance input\(s\)"),
    ({"name": DI, "disturbance": {"lo": [0.3], "hi": [0.1]}},
     r"system.disturbance: need lo <= hi, got lo\[0\]=0.3 > hi\[0\]=0.1"),
    ({"name": DI, "disturbance": {"lo": [-0.1], "hi": [np.inf]}}, r"system.disturbance.hi: entries must be finite"),
    ({"name": DI, "disturbance": {"lo": [-0.1]}}, r"system.disturbance.hi: required"),
    ({"name": DI, "disturbance": {"lo": [-0.1], "hi": [0.1], "mid": [0]}},
     r"system.disturbance: unknown key\(s\) \['mid'\]; known: \['lo', 'hi'\]"),
    ({"name": "user_systems:NoDeclaredBounds", "disturbance": {"lo": [-0.1, 0], "hi": [0.1, 0]}},
     r"k\[0\] has 1 entries, expected 2 x 2"),
])
def test_bad_disturbance_bounds_are_refused(system, message):
    with pytest.raises(ValueError, match=message):
        p = RefineProblem.from_dict(_cfg(system=system))
        check_dynamics(p.dynamics, p.grid)


def test_a_wider_disturbance_box_from_yaml_shrinks_the_kernel():
    kernels = []
    for d in (0.1, 0.5):
        p = RefineProblem.from_dict(_cfg(system={"name": DI, "disturbance": {"lo": [-d], "hi": [d]}}))
        r = p.solve()
        assert r.succeeded and r.certificate.passed
        kernels.append(r.values >= 0)
    small_d, big_d = kernels
    assert big_d.sum() < small_d.sum() and not (big_d & ~small_d).any()


# ---- result files record how to rebuild the system ---------------------------------------------------

def test_result_file_records_spec_display_name_and_disturbance(tmp_path):
    p = RefineProblem.from_dict(_cfg(system={"name": DI, "params": {"u_max": 1.5},
                                             "disturbance": {"lo": [-0.3], "hi": [0.1]}}))
    path = p.value_grid(p.solve()).save(str(tmp_path / "R.npz"))
    vg = ValueGrid.load(path)
    assert vg.system == DI and vg.system_name == "disturbed double integrator"
    assert vg.disturbance_lo.tolist() == [-0.3] and vg.disturbance_hi.tolist() == [0.1]
    dyn = vg.rebuild_system()
    assert type(dyn) is user_systems.DisturbedIntegrator and dyn.params == {"u_max": 1.5}
    assert dyn.disturbance_lo.tolist() == [-0.3] and dyn.disturbance_hi.tolist() == [0.1]
    assert system_spec(dyn) == DI
    # a built-in keeps its name, and records an empty disturbance box
    c = ValueGrid.from_result(p.solve(), make_system("cruise"))
    assert c.system == "cruise" and c.system_name == "cruise" and c.disturbance_lo.size == 0


def test_march_verify_rebuilds_a_user_system_with_its_disturbance(tmp_path, capsys):
    cfg = tmp_path / "di.yaml"
    cfg.write_text(yaml.safe_dump(_cfg(system={"name": DI, "disturbance": {"lo": [-0.4], "hi": [0.4]}})))
    out = str(tmp_path / "R.npz")
    assert main(["refine", "--config", str(cfg), "--out", out, "--json"]) == 0
    capsys.readouterr()
    assert main(["verify", out, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["leaky_cells"] == 0
    # the same values judged with the class's smaller box would not match the file's system
    assert ValueGrid.load(out).rebuild_system().disturbance_hi.tolist() == [0.4]


def test_files_without_the_new_keys_still_load(tmp_path):
    p = RefineProblem.from_dict({"system": {"name": "cruise"},
                                 "grid": {"lo": [-20, 20], "hi": [20, 80], "shape": [11, 11]},
                                 "solver": {"eps": 10.0}})
    arrays = p.value_grid(p.solve()).to_arrays()
    for key in ("system_name", "disturbance_lo", "disturbance_hi", "checksum"):
        arrays.pop(key)
    arrays["checksum"] = np.array(_checksum(arrays))
    path = tmp_path / "old.npz"
    np.savez(path, **arrays)
    vg = ValueGrid.load(str(path))
    assert vg.system == "cruise" and vg.system_name == "" and vg.disturbance_lo is None
    dyn = vg.rebuild_system()
    assert type(dyn).__name__ == "Cruise" and dyn.disturbance_dim == 0
    assert vg.save(str(tmp_path / "again.npz"))  # and it can be written again
    assert ValueGrid.load(str(tmp_path / "again.npz")).disturbance_lo is None


def test_malformed_yaml_and_params_are_exit_2_naming_them(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("system: {name: cruise\ngrid: [")
    assert main(["refine", "--config", str(bad)]) == 2
    assert "bad.yaml: not valid YAML" in capsys.readouterr().err
    with pytest.raises(ValueError, match=r"system.params: must be a mapping of parameter names to values, got \[1, 2\]"):
        RefineProblem.from_dict(_cfg(system={"name": DI, "params": [1, 2]}))
