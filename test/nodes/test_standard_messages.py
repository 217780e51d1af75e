"""Odometry / Twist <-> state and control vectors, and the kernel slice as an occupancy grid (ROS-free core)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from march_ros.grid import Grid
from march_ros.nodes.kernel_slice import (FREE, OCCUPIED, kernel_slice, occupancy_to_mask,
                                          slice_to_occupancy)
from march_ros.nodes.standard_messages import (CONTROL_FIELDS, control_to_twist, euler_from_quaternion,
                                               odometry_to_state, parse_fields, quaternion_from_yaw,
                                               twist_to_control, wrap_angle, yaw_from_quaternion)

S = math.sqrt(0.5)


@pytest.mark.parametrize("q, yaw", [
    ((0.0, 0.0, 0.0, 1.0), 0.0),
    ((0.0, 0.0, S, S), math.pi / 2),
    ((0.0, 0.0, -S, S), -math.pi / 2),
    ((0.0, 0.0, 1.0, 0.0), -math.pi),     # +pi is reported as -pi
    ((0.0, 0.0, -1.0, 0.0), -math.pi),
    ((0.0, 0.0, S, -S), -math.pi / 2),    # -q is the same rotation
    ((0.0, 0.0, 2.0, 2.0), math.pi / 2),  # not normalised
    ((0.0, 0.0, math.sin(1.5), math.cos(1.5)), 3.0),
    ((0.0, 0.0, math.sin(-1.5), math.cos(-1.5)), -3.0),
])
def test_yaw_of_known_quaternions(q, yaw):
    assert yaw_from_quaternion(*q) == pytest.approx(yaw, abs=1e-12)


def test_yaw_round_trip_and_wrap():
    for yaw in np.linspace(-math.pi, math.pi, 41)[:-1]:
        q = quaternion_from_yaw(yaw)
        assert q[3] >= 0 and q[0] == q[1] == 0.0
        assert yaw_from_quaternion(*q) == pytest.approx(yaw, abs=1e-12)
    # headings past +-pi come back wrapped
    assert yaw_from_quaternion(*quaternion_from_yaw(math.pi + 0.25)) == pytest.approx(-math.pi + 0.25, abs=1e-12)
    assert yaw_from_quaternion(*quaternion_from_yaw(-math.pi - 0.25)) == pytest.approx(math.pi - 0.25, abs=1e-12)
    assert wrap_angle(math.pi) == -math.pi and wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    with pytest.raises(ValueError, match="non-zero"):
        yaw_from_quaternion(0.0, 0.0, 0.0, 0.0)


def test_roll_and_pitch_of_known_quaternions():
    roll, pitch, yaw = euler_from_quaternion(S, 0.0, 0.0, S)   # 90 deg about x
    assert (roll, pitch, yaw) == pytest.approx((math.pi / 2, 0.0, 0.0), abs=1e-12)
    roll, pitch, yaw = euler_from_quaternion(0.0, 0.5, 0.0, math.sqrt(0.75))   # 60 deg about y
    assert (roll, pitch, yaw) == pytest.approx((0.0, math.pi / 3, 0.0), abs=1e-12)


def _odom(x, y, yaw, v=0.0, w=0.0):
    from nav_msgs.msg import Odometry

    m = Odometry()
    m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z = x, y, 0.5
    qx, qy, qz, qw = quaternion_from_yaw(yaw)
    o = m.pose.pose.orientation
    o.x, o.y, o.z, o.w = qx, qy, qz, qw
    m.twist.twist.linear.x, m.twist.twist.angular.z = v, w
    return m


def test_odometry_to_state_with_mappings():
    m = _odom(1.25, -0.5, 2.5, v=0.2, w=-0.3)
    assert odometry_to_state(m) == pytest.approx([1.25, -0.5, 2.5], abs=1e-12)
    assert odometry_to_state(m, ("yaw", "position.y", "position.x")) == pytest.approx([2.5, -0.5, 1.25], abs=1e-12)
    assert odometry_to_state(m, ("position.z", "linear.x", "angular.z")) == pytest.approx([0.5, 0.2, -0.3])
    yaw = odometry_to_state(_odom(0.0, 0.0, math.pi))[2]  # the heading pi, within [-pi, pi]
    assert -math.pi <= yaw <= math.pi and abs(math.remainder(yaw - math.pi, 2 * math.pi)) < 1e-12


def test_twist_round_trip_and_stamped():
    from geometry_msgs.msg import Twist, TwistStamped

    t = control_to_twist([0.15, -1.25], Twist())
    assert (t.linear.x, t.linear.y, t.angular.z) == (0.15, 0.0, -1.25)
    assert twist_to_control(t) == [0.15, -1.25]
    ts = control_to_twist([0.15, -1.25], TwistStamped(), ("angular.z", "linear.x"))
    assert (ts.twist.linear.x, ts.twist.angular.z) == (-1.25, 0.15)
    assert twist_to_control(ts, ("angular.z", "linear.x")) == [0.15, -1.25]
    t.linear.y = 9.0  # a field outside the mapping is zeroed on write, ignored on read
    assert twist_to_control(t) == [0.15, -1.25]
    assert control_to_twist([0.1, 0.2], t).linear.y == 0.0
    with pytest.raises(ValueError, match="1 entries"):
        control_to_twist([0.1], Twist())


@pytest.mark.parametrize("value, match", [
    (["position.x", "heading"], r"unknown field\(s\) \['heading'\]"),
    (["yaw", "yaw"], "twice"),
    ("linear.x", "list of field names"),
    (["position.x"], "needs 3 fields"),
])
def test_bad_mappings_name_the_parameter(value, match):
    with pytest.raises(ValueError, match=match) as exc:
        parse_fields(value, "state_fields", n=3)
    assert "state_fields" in str(exc.value)
    assert parse_fields(["linear.x", "angular.z"], "control_fields", CONTROL_FIELDS, 2) == ("linear.x", "angular.z")
    with pytest.raises(ValueError, match="unknown"):
        parse_fields(["yaw"], "control_fields", CONTROL_FIELDS)


# ---------------------------------------------------------------- kernel slice
GRID = Grid([-1.0, -2.0, -math.pi], [1.0, 1.0, math.pi], [5, 7, 8], [False, False, True])


def test_known_mask_round_trips_through_the_occupancy_layout():
    rng = np.random.default_rng(0)
    mask = rng.random((5, 7)) < 0.5
    mask[0, 0], mask[4, 0], mask[0, 6] = True, False, False
    occ = slice_to_occupancy(mask, GRID)
    assert (occ["width"], occ["height"]) == (5, 7)
    assert occ["resolution"] == pytest.approx(0.5)
    assert (occ["origin_x"], occ["origin_y"]) == pytest.approx((-1.25, -2.25))
    d = occ["data"]
    assert set(np.unique(d)) <= {FREE, OCCUPIED}
    assert d[0] == FREE and d[4] == OCCUPIED and d[6 * 5 + 0] == OCCUPIED  # (col x, row y)
    np.testing.assert_array_equal(occupancy_to_mask(d, 5, 7), mask)
    # the map cell of a grid point contains it: point (x_i, y_j) -> cell (i, j)
    axes = GRID.axes
    for i, j in [(0, 0), (3, 5), (4, 6)]:
        col = math.floor((axes[0][i] - occ["origin_x"]) / occ["resolution"])
        row = math.floor((axes[1][j] - occ["origin_y"]) / occ["resolution"])
        assert (col, row) == (i, j)
        assert (d[row * 5 + col] == FREE) == mask[i, j]


def test_kernel_slice_at_a_heading_nearest_and_interpolated():
    h = GRID.spacing[2]  # pi / 4
    theta = GRID.axes[2]
    x = GRID.mesh()
    values = np.where(np.abs(x[2]) < 1e-9, 1.0, -1.0) + 0.0 * x[0]  # only the heading cell 0 rad is safe
    values[0, 0, :] = 1.0                                           # one plane cell safe at every heading
    k0 = int(np.argmin(np.abs(theta)))
    np.testing.assert_array_equal(kernel_slice(GRID, values, 0.0, mode="nearest"), values[:, :, k0] >= 0)
    assert kernel_slice(GRID, values, 0.4 * h, mode="nearest").all()
    assert kernel_slice(GRID, values, 0.4 * h).all()            # 0.6 * 1 + 0.4 * (-1) >= 0
    s = kernel_slice(GRID, values, 0.6 * h)                      # 0.4 - 0.6 < 0
    assert s[0, 0] and s.sum() == 1
    # periodic: the last heading cell (3 pi / 4) interpolates with the first (-pi); pi = -pi
    values2 = np.full(GRID.shape, -1.0)
    values2[:, :, 0] = 1.0
    assert kernel_slice(GRID, values2, math.pi).all()
    assert kernel_slice(GRID, values2, -math.pi - 0.4 * h).all()
    assert not kernel_slice(GRID, values2, math.pi - 0.6 * h).any()
    # the mask of a 3-D grid whose heading is the first axis
    moved = np.moveaxis(values, 2, 0)
    g2 = Grid([-math.pi, -1.0, -2.0], [math.pi, 1.0, 1.0], [8, 5, 7], [True, False, False])
    np.testing.assert_array_equal(kernel_slice(g2, moved, 0.6 * h, plane_axes=(1, 2), heading_axis=0), s)


def test_kernel_slice_refuses_unequal_spacings_and_bad_input():
    g = Grid([-1.0, -1.0, -math.pi], [1.0, 2.0, math.pi], [5, 5, 8], [False, False, True])
    with pytest.raises(ValueError, match="one resolution"):
        slice_to_occupancy(np.ones((5, 5), bool), g)
    with pytest.raises(ValueError, match="mode"):
        kernel_slice(GRID, np.zeros(GRID.shape), 0.0, mode="linear")
    with pytest.raises(ValueError, match="does not match"):
        slice_to_occupancy(np.ones((7, 5), bool), GRID)


def test_kernel_slice_message():
    from march_ros.nodes.kernel_slice import kernel_slice_msg

    values = np.where(GRID.mesh()[0] > 0, 1.0, -1.0)
    m = kernel_slice_msg(GRID, values, 0.3, frame_id="map")
    assert m.header.frame_id == "map" and (m.info.width, m.info.height) == (5, 7)
    assert m.info.resolution == pytest.approx(0.5) and m.info.origin.orientation.w == 1.0
    np.testing.assert_array_equal(occupancy_to_mask(m.data, 5, 7), GRID.mesh()[0][:, :, 0] > 0)
