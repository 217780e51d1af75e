"""The executor choice shared by the nodes (rclpy imported only when called)."""
from __future__ import annotations

__all__ = ["make_executor"]


def make_executor(kind: str, node):
    """'single' = SingleThreadedExecutor, 'multi' = MultiThreadedExecutor (3 threads: callbacks of
    different callback groups run concurrently); anything else is refused by the node's parameter schema
    (:data:`march_ros.nodes.parameter_schema.EXECUTOR`) and falls back to 'single' with a warning here."""
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

    if kind == "multi":
        return MultiThreadedExecutor(num_threads=3)
    if kind != "single":
        node.get_logger().warning(f"parameter executor: unknown {kind!r} (single or multi); using 'single'")
    return SingleThreadedExecutor()


def run_node(name: str, factory, argv=None, on_exit=None) -> int:
    """rclpy.init, build the node (a bad parameter exits 2 with a clear message), spin, clean up.

    ``on_exit(node)`` runs once after spinning ends (Ctrl-C, shutdown); returns the exit code.
    """
    import sys

    import rclpy
    from rclpy.executors import ExternalShutdownException

    try:
        rclpy.init(args=sys.argv if argv is None else argv)
    except Exception as exc:  # e.g. "-p x:=[1.0, a]": rcl cannot parse the override
        print(f"{name}: bad parameter: {str(exc).split(', at /')[0]}; fix it with -p <name>:=<value> "
              "(see the module docstring)", file=sys.stderr, flush=True)
        return 2
    try:
        node = factory()
    except Exception as exc:  # bad parameter (value or type): clear message, no traceback
        print(f"{name}: bad parameter: {exc}; fix it with -p <name>:=<value> (see the module docstring)",
              file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return 2
    executor = make_executor(node.get_parameter("executor").value if node.has_parameter("executor")
                             else node.declare_parameter("executor", "single").value, node)
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
        # SIGINT shut the context down while a message was being taken: that is a shutdown too
    finally:
        if on_exit is not None:
            on_exit(node)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
