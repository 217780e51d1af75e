"""The executor choice shared by the nodes (rclpy imported only when called)."""
from __future__ import annotations

__all__ = ["make_executor"]


def make_executor(kind: str, node):
    """'single' = SingleThreadedExecutor, 'events' = rclpy.experimental.EventsExecutor (experimental)."""
    from rclpy.executors import SingleThreadedExecutor

    if kind == "events":
        node.get_logger().warning(
            "executor 'events' (rclpy.experimental.EventsExecutor) is experimental: with the PyPI Kilted "
            "wheels of this project it delivered no timer or subscription callbacks in our runs")
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor()
        except Exception as exc:  # pragma: no cover
            node.get_logger().warning(f"EventsExecutor unavailable ({exc}); using SingleThreadedExecutor")
    elif kind != "single":
        node.get_logger().warning(f"parameter executor: unknown {kind!r}; using 'single'")
    return SingleThreadedExecutor()
