"""The simulated plants' watchdog laws (ROS-free cores of march_ros/nodes/*_plant.py)."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from march_ros.plants.cruise import PLANT_DEFAULTS, brake_command, cruise_step
from march_ros.plants.quadcopter import QUAD_DEFAULTS, level_command, quadcopter_step
from march_ros.systems import Cruise, cruise_exact_kernel


def test_cruise_brake_reaches_zero_speed_without_overshoot_and_keeps_the_kernel():
    m, umax, dt = PLANT_DEFAULTS["mass"], PLANT_DEFAULTS["u_max"], 0.01
    rng = np.random.default_rng(0)
    kept = 0
    for _ in range(400):
        v, r = rng.uniform(-12, 12), rng.uniform(40, 60)
        if not cruise_exact_kernel(Cruise(), v, r):
            continue
        kept += 1
        x = (v, r)
        for _ in range(1200):
            u = brake_command(x[0], dt, m, umax)
            assert -umax <= u <= umax
            x2 = cruise_step(x, u, dt, m)
            assert x2[0] * np.sign(x[0]) >= -1e-12  # never changes sign (round-off aside): no overshoot
            x = x2
            assert 40.0 - 1e-9 <= x[1] <= 60.0 + 1e-9, (v, r, x)
        assert x[0] == pytest.approx(0.0, abs=1e-12)
    assert kept > 100


@pytest.mark.parametrize("x0", list(itertools.product([3.0, 5.0, 7.0], [-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0],
                                                      [-2.0, 0.0, 2.0])))
def test_quadcopter_level_law_recovers_and_stays_in_the_band(x0):
    x, lo, hi = tuple(x0), QUAD_DEFAULTS["T_min"], QUAD_DEFAULTS["T_max"]
    for _ in range(800):
        u = level_command(x)
        assert all(lo - 1e-12 <= t <= hi + 1e-12 for t in u)
        x = quadcopter_step(x, u, 0.01)
        assert QUAD_DEFAULTS["z_min"] <= x[0] <= QUAD_DEFAULTS["z_max"], (x0, x)
    assert abs(x[2]) < 0.05 and abs(x[1]) < 0.3  # level and nearly at rest after 8 s
