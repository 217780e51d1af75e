"""The kernel slice at one heading as a ``nav_msgs/OccupancyGrid`` (RViz and Foxglove show it as a map).

For a value grid over ``(x, y, theta)`` (two plane axes and one heading axis),
:func:`kernel_slice` gives the 2-D mask ``V(x, y, theta) >= 0`` at one heading:
``interpolate`` (default) interpolates V linearly between the two neighbouring
heading cells (periodic), ``nearest`` takes the nearest heading cell.
:func:`slice_to_occupancy` lays the mask out as an occupancy grid:

* ``data[row * width + col]`` with ``col`` along the first plane axis (x) and
  ``row`` along the second (y), as nav_msgs/OccupancyGrid stores it;
* 0 = inside the kernel (free), 100 = outside (occupied);
* ``resolution`` is the grid spacing of the plane axes (they must be equal),
  ``origin`` the corner of cell (0, 0): the first grid point minus half a cell,
  so each grid point sits at the centre of its map cell.

:func:`occupancy_to_mask` inverts the layout. These three are ROS-free;
:func:`kernel_slice_msg` builds the message and :class:`KernelSlicePublisher`
publishes it (both import nav_msgs when called).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["FREE", "OCCUPIED", "kernel_slice", "slice_to_occupancy", "occupancy_to_mask",
           "kernel_slice_msg", "KernelSlicePublisher"]

FREE = 0
OCCUPIED = 100


def kernel_slice(grid, values: np.ndarray, heading: float, plane_axes=(0, 1), heading_axis: int = 2,
                 mode: str = "interpolate") -> np.ndarray:
    """Mask ``V >= 0`` over the plane axes at ``heading`` (shape ``(n_x, n_y)``, indexing ij)."""
    if grid.ndim != 3 or sorted([*plane_axes, heading_axis]) != [0, 1, 2]:
        raise ValueError(f"kernel slice: needs a 3-D grid with two plane axes and one heading axis, "
                         f"got ndim={grid.ndim}, plane_axes={list(plane_axes)}, heading_axis={heading_axis}")
    if mode not in ("interpolate", "nearest"):
        raise ValueError(f"kernel slice: mode must be 'interpolate' or 'nearest', got {mode!r}")
    if not math.isfinite(heading):
        raise ValueError(f"kernel slice: heading must be finite, got {heading}")
    v = np.moveaxis(np.asarray(values, dtype=float), (plane_axes[0], plane_axes[1], heading_axis), (0, 1, 2))
    d = heading_axis
    n = grid.shape[d]
    h = float(grid.spacing[d])
    s = (heading - grid.lo[d]) / h  # fractional heading index
    if grid.periodic[d]:
        s = s % n
    else:
        s = min(max(s, 0.0), n - 1.0)
    if mode == "nearest":
        k = int(np.floor(s + 0.5)) % n if grid.periodic[d] else int(round(s))
        return v[:, :, k] >= 0
    k0 = int(np.floor(s))
    w = s - k0
    k1 = (k0 + 1) % n if grid.periodic[d] else min(k0 + 1, n - 1)
    k0 = k0 % n
    return (1.0 - w) * v[:, :, k0] + w * v[:, :, k1] >= 0


def slice_to_occupancy(mask: np.ndarray, grid, plane_axes=(0, 1)) -> dict:
    """The occupancy-grid layout of ``mask`` (``(n_x, n_y)``): width, height, resolution, origin, data."""
    mask = np.asarray(mask, dtype=bool)
    ax, ay = plane_axes
    if mask.shape != (grid.shape[ax], grid.shape[ay]):
        raise ValueError(f"kernel slice: mask shape {mask.shape} does not match the plane axes "
                         f"({grid.shape[ax]}, {grid.shape[ay]})")
    hx, hy = float(grid.spacing[ax]), float(grid.spacing[ay])
    if not math.isclose(hx, hy, rel_tol=1e-6):
        raise ValueError(f"kernel slice: an occupancy grid has one resolution; the plane axes have spacings "
                         f"{hx} and {hy} (make grid lo/hi/shape give equal spacings)")
    data = np.where(mask.T, FREE, OCCUPIED).astype(np.int8)  # row = y index, col = x index
    return {"width": int(mask.shape[0]), "height": int(mask.shape[1]), "resolution": hx,
            "origin_x": float(grid.lo[ax]) - 0.5 * hx, "origin_y": float(grid.lo[ay]) - 0.5 * hy,
            "data": data.ravel()}


def occupancy_to_mask(data, width: int, height: int) -> np.ndarray:
    """The ``(n_x, n_y)`` mask (True = free) of occupancy data laid out by :func:`slice_to_occupancy`."""
    arr = np.asarray(data, dtype=np.int64)
    if arr.size != width * height:
        raise ValueError(f"occupancy data has {arr.size} cells, width * height = {width * height}")
    return (arr.reshape(height, width) == FREE).T.copy()


def kernel_slice_msg(grid, values, heading: float, frame_id: str = "odom", stamp=None, plane_axes=(0, 1),
                     heading_axis: int = 2, mode: str = "interpolate"):
    """A nav_msgs/OccupancyGrid of the kernel slice at ``heading``."""
    from nav_msgs.msg import OccupancyGrid

    occ = slice_to_occupancy(kernel_slice(grid, values, heading, plane_axes, heading_axis, mode), grid, plane_axes)
    m = OccupancyGrid()
    m.header.frame_id = frame_id
    if stamp is not None:
        m.header.stamp = stamp
        m.info.map_load_time = stamp
    m.info.resolution = occ["resolution"]
    m.info.width, m.info.height = occ["width"], occ["height"]
    m.info.origin.position.x, m.info.origin.position.y = occ["origin_x"], occ["origin_y"]
    m.info.origin.orientation.w = 1.0
    m.data = occ["data"].tolist()
    return m


class KernelSlicePublisher:
    """Publishes the kernel slice of a value grid at a heading on ``topic`` (latched, depth 1).

    ``publish(vg, heading)`` sends a new map when the grid or the heading cell changed
    (``min_heading_change`` rad, default half a heading cell), so it may be called at
    every state."""

    def __init__(self, node, topic: str = "kernel_slice", frame_id: str = "odom", mode: str = "interpolate",
                 min_heading_change: float | None = None):
        from nav_msgs.msg import OccupancyGrid

        from march_ros.nodes.qos import LATCHED_QOS

        self.node, self.frame_id, self.mode = node, frame_id, mode
        self.min_change = min_heading_change
        self.pub = node.create_publisher(OccupancyGrid, topic, LATCHED_QOS)
        self._last = None

    def publish(self, vg, heading: float, heading_axis: int = 2, plane_axes=(0, 1)) -> bool:
        """Publish the slice of ``vg`` (a ValueGrid) at ``heading`` if it changed; True if sent."""
        step = self.min_change if self.min_change is not None else 0.5 * float(vg.grid.spacing[heading_axis])
        if self._last is not None and self._last[0] is vg:
            dh = abs(math.remainder(heading - self._last[1], 2.0 * math.pi))
            if dh < step:
                return False
        msg = kernel_slice_msg(vg.grid, vg.values, heading, self.frame_id, self.node.get_clock().now().to_msg(),
                               plane_axes, heading_axis, self.mode)
        self.pub.publish(msg)
        self._last = (vg, heading)
        return True
