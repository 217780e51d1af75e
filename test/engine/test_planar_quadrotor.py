"""The 6-D planar quadrotor: dynamics against the 4-D quadcopter, the x-acceleration's sign, the
failure margin, parameter validation, the dynamics check on a grid, and the ``lifted`` nominal source."""

import numpy as np
import pytest

from march_ros.dynamics_check import check_dynamics
from march_ros.grid import Grid
from march_ros.problem import RefineProblem
from march_ros.systems import BUILTIN_SYSTEMS, PlanarQuadrotor, Quadcopter, make_system
from march_ros.systems.planar_quadrotor import QUADCOPTER_AXES
from march_ros.value_grid import ValueGrid

RNG = np.random.default_rng(5)
#: random states (x, v_x, z, v_z, phi, omega) and thrusts
STATES = np.column_stack([RNG.uniform(-5, 5, 200), RNG.uniform(-8, 8, 200), RNG.uniform(0, 10, 200),
                          RNG.uniform(-8, 8, 200), RNG.uniform(-np.pi, np.pi, 200), RNG.uniform(-10, 10, 200)])
THRUSTS = RNG.uniform(0.0, 18.39375, (200, 2))
QUAD_GRID_4D = {"lo": [0.0, -8.0, -np.pi, -10.0], "hi": [10.0, 8.0, np.pi, 10.0]}


def test_registered_with_the_quadcopter_parameters():
    assert BUILTIN_SYSTEMS["planar_quadrotor"] is PlanarQuadrotor
    sys6 = make_system("planar_quadrotor")
    assert sys6.state_dim == 6 and sys6.control_dim == 2 and sys6.periodic_axes == (4,)
    quad = Quadcopter()
    for key, value in quad.params.items():
        if key not in ("z_min", "z_max"):
            assert sys6.params[key] == value, key
    assert sys6.params["z_min"] == quad.params["z_min"] and sys6.params["z_max"] == quad.params["z_max"]
    np.testing.assert_array_equal(sys6.control_lo, quad.control_lo)
    np.testing.assert_array_equal(sys6.control_hi, quad.control_hi)


@pytest.mark.parametrize("params", [{}, {"mass": 1.3, "Cd_v": 0.7, "Cd_phi": 0.1, "Iyy": 0.4, "arm": 0.3}])
def test_vertical_and_attitude_components_are_the_4d_model(params):
    sys6, quad = PlanarQuadrotor(**params), Quadcopter(**params)
    for x, u in zip(STATES, THRUSTS):
        d6 = sys6.dynamics(x, u)
        d4 = quad.dynamics(x[list(QUADCOPTER_AXES)], u)
        np.testing.assert_allclose(d6[list(QUADCOPTER_AXES)], d4, rtol=0, atol=1e-12)
        m, cd = sys6.params["mass"], sys6.params["Cd_v"]
        assert d6[0] == x[1]
        assert d6[1] == pytest.approx(-cd / m * x[1] - np.sin(x[4]) * (u[0] + u[1]) / m, abs=1e-12)
    # the batch form agrees (f and g as the engine sees them)
    f6, g6 = sys6.drift_and_input_batch(STATES)
    f4, g4 = quad.drift_and_input_batch(STATES[:, list(QUADCOPTER_AXES)])
    np.testing.assert_allclose(f6[:, list(QUADCOPTER_AXES)], f4, atol=1e-12)
    np.testing.assert_allclose(g6[:, list(QUADCOPTER_AXES)], g4, atol=1e-12)


def test_sign_of_the_x_acceleration():
    sys6 = PlanarQuadrotor()
    m = sys6.params["mass"]
    hover = [m * 9.81 / 2] * 2
    # level: no horizontal force
    assert sys6.dynamics([0, 0, 5, 0, 0.0, 0], hover)[1] == 0.0
    # phi > 0 tilts the thrust towards -x; phi < 0 towards +x
    assert sys6.dynamics([0, 0, 5, 0, 0.3, 0], hover)[1] == pytest.approx(-np.sin(0.3) * 9.81)
    assert sys6.dynamics([0, 0, 5, 0, -0.3, 0], hover)[1] == pytest.approx(np.sin(0.3) * 9.81)
    # T2 > T1 spins phi positive (the 4-D model's omega'), which then pushes towards -x
    assert sys6.dynamics([0, 0, 5, 0, 0.0, 0], [0.0, 10.0])[5] > 0
    # drag opposes v_x
    assert sys6.dynamics([0, 2.0, 5, 0, 0.0, 0], [0.0, 0.0])[1] == pytest.approx(-0.25 / 2.5 * 2.0)


def test_failure_margin_is_the_box():
    sys6 = PlanarQuadrotor(x_min=-2.0, x_max=3.0, z_min=1.0, z_max=9.0)
    x = [np.array([0.0, -2.5, 3.5, 0.0, 0.0, 2.9]), 0, np.array([5.0, 5.0, 5.0, 0.5, 9.2, 8.8]), 0, 0, 0]
    np.testing.assert_allclose(sys6.failure_margin(x), [2.0, -0.5, -0.5, -0.5, -0.2, 0.1])


@pytest.mark.parametrize("params, message", [
    ({"mass": 0.0}, "parameter 'mass' must be > 0"),
    ({"Iyy": -1.0}, "parameter 'Iyy' must be > 0"),
    ({"arm": 0.0}, "parameter 'arm' must be > 0"),
    ({"Cd_v": -0.1}, "parameter 'Cd_v' must be >= 0"),
    ({"gravity": float("nan")}, "parameter 'gravity' must be finite"),
    ({"T_min": 5.0, "T_max": 1.0}, "T_min <= T_max"),
    ({"x_min": 4.0, "x_max": -4.0}, "x_min < x_max"),
    ({"z_min": 9.0, "z_max": 9.0}, "z_min < z_max"),
    ({"x_max": "far"}, "parameter 'x_max' must be a number"),
    ({"y_max": 1.0}, "unknown parameter(s) ['y_max']"),
])
def test_bad_parameters_are_named(params, message):
    with pytest.raises(ValueError, match="planar_quadrotor") as info:
        make_system("planar_quadrotor", params)
    assert message in str(info.value)


def test_dynamics_check_on_a_grid():
    grid = Grid([-5, -8, 0, -8, -np.pi, -10], [5, 8, 10, 8, np.pi, 10], [5, 4, 5, 4, 6, 4],
                [False, False, False, False, True, False])
    check_dynamics(make_system("planar_quadrotor"), grid)  # raises on a bad shape or a NaN


def _quad_file(tmp_path, shape=(7, 5, 8, 5)):
    """A 4-D quadcopter value grid (values = a known function of the state) on the 6-D grid's axes."""
    grid = Grid(QUAD_GRID_4D["lo"], QUAD_GRID_4D["hi"], list(shape), [False, False, True, False])
    z, vz, phi, om = grid.mesh()
    values = np.minimum(z - 1.0, 9.0 - z) - 0.1 * vz ** 2 + 0.01 * phi + 0.001 * om
    vg = ValueGrid(grid=grid, values=values, system="quadcopter", system_params=Quadcopter().params,
                   axis_names=list(Quadcopter.axis_names), axis_units=list(Quadcopter.axis_units),
                   control_lo=Quadcopter().control_lo, control_hi=Quadcopter().control_hi)
    path = str(tmp_path / "quad.npz")
    vg.save(path)
    return path, values


def _lifted_problem(path, shape=(4, 5, 7, 5, 8, 5), **nominal):
    return RefineProblem.from_dict({
        "system": {"name": "planar_quadrotor", "params": {"x_min": -4.0, "x_max": 4.0}},
        "grid": {"lo": [-5.0, -8.0] + QUAD_GRID_4D["lo"], "hi": [5.0, 8.0] + QUAD_GRID_4D["hi"],
                 "shape": list(shape)},
        "nominal": {"type": "lifted", "path": path, **nominal}})


def test_lifted_source_broadcasts_the_4d_grid_and_joins_the_braking_and_failure_margins(tmp_path):
    path, v4 = _quad_file(tmp_path)
    braking = {"position": "x", "velocity": "v_x", "lo": -3.5, "hi": 3.5, "accel": 4.0}
    p = _lifted_problem(path, braking=braking)
    v0 = p.initial_values()
    assert v0.shape == p.grid.shape
    x, vx = p.grid.axes[0], p.grid.axes[1]
    for i in range(p.grid.shape[0]):
        for j in range(p.grid.shape[1]):
            b = min(x[i] + 3.5 - max(0.0, -vx[j]) ** 2 / 8.0, 3.5 - x[i] - max(0.0, vx[j]) ** 2 / 8.0)
            walls = np.minimum(x[i] + 4.0, 4.0 - x[i])
            z = p.grid.axes[2][:, None, None, None]
            expected = np.minimum(np.minimum(v4, b), np.minimum(walls, np.minimum(z - 1.0, 9.0 - z)))
            np.testing.assert_array_equal(v0[i, j], expected)
    # without braking: the 4-D grid and the walls only; the source is hashed by its file's checksum
    plain = _lifted_problem(path)
    z = p.grid.axes[2][:, None, None, None]
    np.testing.assert_array_equal(plain.initial_values()[2, 3], np.minimum(v4, np.minimum(
        np.minimum(p.grid.axes[0][2] + 4.0, 4.0 - p.grid.axes[0][2]), np.minimum(z - 1.0, 9.0 - z))))
    assert plain.problem_hash() != p.problem_hash()


def test_lifted_source_checks_the_axes_it_is_given(tmp_path):
    path, v4 = _quad_file(tmp_path, shape=(7, 5, 8, 5))
    # the 4-D file given as the 6-D system's (x, v_x, phi, omega): refused, the x grid axis differs
    with pytest.raises(ValueError, match="nominal.path: axis 0 of .* differs from the grid's axis 'x'"):
        _lifted_problem(path, axes=["x", "v_x", "phi", "omega"]).initial_values()
    # an explicit axes list equal to the file's names gives the same values
    same = _lifted_problem(path, axes=["z", "v_z", "phi", "omega"]).initial_values()
    np.testing.assert_array_equal(same, _lifted_problem(path).initial_values())


@pytest.mark.parametrize("nominal, message", [
    ({"axes": ["z", "v_z", "phi"]}, "nominal.axes: give 4 axis names"),
    ({"axes": ["z", "z", "phi", "omega"]}, "must be distinct axis names"),
    ({"axes": ["z", "v_z", "phi", "yaw"]}, "must be distinct axis names"),
    ({"braking": {"position": "x", "velocity": "v_x", "lo": -1, "hi": 1}}, "nominal.braking.accel"),
    ({"braking": {"position": "x", "velocity": "v_x", "lo": -1, "hi": 1, "accel": 0}},
     "nominal.braking.accel: must be > 0"),
    ({"braking": {"position": "x", "velocity": "x", "lo": -1, "hi": 1, "accel": 1}}, "different axes"),
    ({"braking": {"position": "y", "velocity": "v_x", "lo": -1, "hi": 1, "accel": 1}}, "nominal.braking.position"),
    ({"braking": {"position": "x", "velocity": "v_x", "lo": 1, "hi": -1, "accel": 1}}, "need lo < hi"),
    ({"braking": {"position": "x", "velocity": "v_x", "lo": -1, "hi": 1, "accel": 1, "jerk": 2}},
     "nominal.braking: unknown key"),
    ({"boxes": []}, r"nominal \(type lifted\): unknown key"),
])
def test_lifted_source_refuses_bad_settings(tmp_path, nominal, message):
    path, _ = _quad_file(tmp_path)
    with pytest.raises(ValueError, match=message):
        _lifted_problem(path, **nominal).initial_values()


def test_lifted_source_refuses_a_grid_that_does_not_match(tmp_path):
    path, _ = _quad_file(tmp_path)
    with pytest.raises(ValueError, match="axis 0 of .* differs from the grid's axis 'z'"):
        _lifted_problem(path, shape=(4, 5, 9, 5, 8, 5)).initial_values()
    with pytest.raises(ValueError, match="nominal.path: give the .npz value-grid file for nominal.type lifted"):
        RefineProblem.from_dict({"system": "planar_quadrotor",
                                 "grid": {"lo": [0, 0, 0, 0, -np.pi, 0], "hi": [1, 1, 1, 1, np.pi, 1],
                                          "shape": [5] * 6},
                                 "nominal": {"type": "lifted"}})


def test_lifted_source_transposes_a_file_given_in_another_axis_order(tmp_path):
    """A 2-D file whose axis 0 is v_z's grid and axis 1 z's, lifted with axes [v_z, z]."""
    grid = Grid([-8.0, 0.0], [8.0, 10.0], [5, 7])
    a0, a1 = grid.mesh()
    values = 100.0 + a0 + 10.0 * a1   # large: the failure margin decides nowhere inside the box
    vg = ValueGrid(grid=grid, values=values, system="double_integrator", system_params={},
                   axis_names=["s", "t"], axis_units=["", ""], control_lo=[-1.0], control_hi=[1.0])
    path = str(tmp_path / "two.npz")
    vg.save(path)
    p = _lifted_problem(path, axes=["v_z", "z"])
    v0 = p.initial_values()
    z, vz = p.grid.axes[2], p.grid.axes[3]
    walls = np.minimum(np.minimum(p.grid.axes[0][1] + 4.0, 4.0 - p.grid.axes[0][1]),
                       np.minimum(z - 1.0, 9.0 - z)[:, None])
    expected = np.minimum(100.0 + vz[None, :] + 10.0 * z[:, None], walls)
    for phi_i in (0, 3):
        np.testing.assert_array_equal(v0[1, 2, :, :, phi_i, 4], expected)
    with pytest.raises(ValueError, match="axis 0 of .* differs from the grid's axis 'z'"):
        _lifted_problem(path, axes=["z", "v_z"]).initial_values()


def test_the_cell_function_gives_f_and_g_to_the_bit():
    from march_ros.dynamics_table import dynamics_arrays
    from march_ros.systems.planar_quadrotor import planar_quadrotor_cell_py

    for params in ({}, {"mass": 1.3, "Cd_v": 0.7, "Cd_phi": 0.1, "Iyy": 0.4, "arm": 0.3}):
        system = PlanarQuadrotor(**params)
        f, g, _ = dynamics_arrays(system, [STATES[:, d] for d in range(6)], STATES.shape[0])
        p = system.cell_parameters()
        for t, x in enumerate(STATES):
            fc, gc, kc = np.full(6, np.nan), np.full((6, 2), np.nan), np.zeros((6, 0))
            planar_quadrotor_cell_py(x, p, fc, gc, kc)
            np.testing.assert_array_equal(fc, f[:, t])
            np.testing.assert_array_equal(gc, g[:, :, t])
