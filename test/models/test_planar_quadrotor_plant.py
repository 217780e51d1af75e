"""The 6-D planar-quadrotor plant, its nominal law and the braking family against the system's dynamics."""

import numpy as np

from march_ros.nominal_controllers.planar_braking import BRAKING_FAMILY, braking_command_batch, braking_witnesses
from march_ros.nominal_controllers.planar_quadrotor import planar_quadrotor_nominal_control_batch
from march_ros.plants.planar_quadrotor import (PLANAR_DEFAULTS, planar_quadrotor_rhs, planar_quadrotor_step,
                                               planar_quadrotor_step_batch)
from march_ros.systems.planar_quadrotor import PlanarQuadrotor

RNG = np.random.default_rng(2)
STATES = np.column_stack([RNG.uniform(-4, 4, 100), RNG.uniform(-8, 8, 100), RNG.uniform(1, 9, 100),
                          RNG.uniform(-8, 8, 100), RNG.uniform(-np.pi, np.pi, 100), RNG.uniform(-10, 10, 100)])


def test_plant_rhs_is_the_system():
    system = PlanarQuadrotor()
    u = RNG.uniform(0.0, 18.39375, (100, 2))
    rhs = planar_quadrotor_rhs(STATES, u, PLANAR_DEFAULTS)
    for x, ui, r in zip(STATES, u, rhs):
        np.testing.assert_allclose(r, system.dynamics(x, ui), rtol=0, atol=1e-12)


def test_hover_is_an_equilibrium_and_phi_wraps():
    hover = PLANAR_DEFAULTS["mass"] * PLANAR_DEFAULTS["gravity"] / 2
    x = (1.0, 0.0, 5.0, 0.0, 0.0, 0.0)
    for _ in range(100):
        x = planar_quadrotor_step(x, (hover, hover), 0.01)
    np.testing.assert_allclose(x, (1.0, 0.0, 5.0, 0.0, 0.0, 0.0), atol=1e-12)
    spun = planar_quadrotor_step_batch(np.array([[0, 0, 5, 0, 3.1, 10.0]]), np.array([[hover, hover]]), 0.05)
    assert -np.pi <= spun[0, 4] < np.pi and spun[0, 4] < 0   # passed +pi, wrapped


def test_controls_stay_in_the_bounds():
    u = planar_quadrotor_nominal_control_batch(STATES, np.linspace(0, 10, 100))
    assert u.min() >= 0.0 and u.max() <= 18.39375
    for law in BRAKING_FAMILY[:: 7]:
        b = braking_command_batch(STATES, law, PLANAR_DEFAULTS)
        assert b.shape == (100, 2) and b.min() >= -1e-12 and b.max() <= 18.39375 + 1e-12


def test_braking_witness_of_easy_and_hopeless_starts():
    starts = np.array([[0.0, 0.0, 5.0, 0.0, 0.0, 0.0],       # hover at the centre
                       [0.0, 3.0, 5.0, 1.0, 0.3, 1.0],       # moving, tilted: brakes
                       [3.9, 8.0, 5.0, 0.0, 0.0, 0.0],       # 0.1 m from x_max at 8 m/s: no thrust stops that
                       [0.0, 0.0, 1.2, -8.0, 0.0, 0.0]])     # 0.2 m above z_min falling at 8 m/s
    w = braking_witnesses(starts, {})
    assert w["witness"].tolist() == [True, True, False, False]
    assert w["min_margin"][2] < 0 and w["min_margin"][3] < 0
