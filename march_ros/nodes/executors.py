"""How every node process runs: the executor choice and the one run/shutdown path (rclpy imported when called)."""
from __future__ import annotations

__all__ = ["StopSignal", "make_executor", "run_node"]


class StopSignal(BaseException):
    """What the first SIGINT or SIGTERM raises in a node's main thread (:func:`run_node`).

    Not KeyboardInterrupt: CPython remembers a KeyboardInterrupt that ended a code object it ran, even one
    that was caught later, and at exit kills its own process with SIGINT. A grid_server stopped by SIGTERM
    while numba loaded its cached kernels exited -2 instead of 0 this way (3 of 22 runs). A BaseException of
    its own is not caught by ``except Exception`` in callbacks and libraries, as KeyboardInterrupt is not.
    """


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


def run_node(name: str, factory, argv=None, on_exit=None, executor_factory=None) -> int:
    """The one run and shutdown path of every node process; returns the exit code.

    1. ``rclpy.init`` without rclpy's signal handlers; the first SIGINT or SIGTERM raises :class:`StopSignal`
       in the main thread, so the shutdown below runs while the context is still valid; later signals
       (``ros2 launch`` forwards Ctrl-C and then sends SIGTERM) are ignored.
    2. ``factory()`` builds the node. A ValueError (a bad parameter) exits 2 with the message and no
       traceback; any other exception exits 2 naming the node; a signal while it builds exits 0.
    3. A lifecycle node whose ``autostart`` parameter is true is configured and activated (a failed
       configure is logged; the node stays up, unconfigured, for a lifecycle manager).
    4. The node spins on ``executor_factory()`` (default: the executor its ``executor`` parameter names,
       :func:`make_executor`) until a signal or an external shutdown. A signal that lands inside rclpy's
       native code (e.g. while it converts a message taken from DDS) can come out of ``spin_once`` as some
       other exception (pybind11's RuntimeError "Unable to convert call argument"): after a signal, any
       exception of the spin is the stop, exit 0; without one, it propagates.
    5. ``on_exit(node)`` (once), the executor's shutdown, ``destroy_node``, ``rclpy.try_shutdown``.
    """
    import signal
    import sys

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    try:
        rclpy.init(args=sys.argv if argv is None else argv, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # e.g. "-p x:=[1.0, a]": rcl cannot parse the override
        print(f"{name}: bad parameter: {str(exc).split(', at /')[0]}; fix it with -p <name>:=<value> "
              "(see the module docstring)", file=sys.stderr, flush=True)
        return 2

    stopping = []

    def _interrupt(signum, frame):
        if not stopping:  # the first signal ends the spin; later ones (launch forwards them) are ignored
            stopping.append(signum)
            raise StopSignal(signum)

    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        node = factory()
    except ValueError as exc:  # bad parameter (value or type): clear message, no traceback
        print(f"{name}: bad parameter: {exc}; fix it with -p <name>:=<value> (see the module docstring)",
              file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return 2
    except (StopSignal, KeyboardInterrupt):  # stopped while it was starting: a clean stop
        print(f"{name}: stopped while starting", file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return 0
    except Exception as exc:
        print(f"{name}: cannot start: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return 2
    executor = None
    try:  # (a signal while the executor is built is a stop like any other)
        if executor_factory is None:
            kind = node.get_parameter("executor").value if node.has_parameter("executor") else "single"
            executor = make_executor(kind, node)
        else:
            executor = executor_factory()
        executor.add_node(node)
        _autostart(node)
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.2)  # returns regularly, so a signal is seen at once
    except (StopSignal, KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:
        if rclpy.ok() and not stopping:
            raise
        # the context was shut down while a message was being taken, or the signal's StopSignal
        # was raised inside rclpy's native code (while it built a Python message) and came out as another
        # exception: that is the shutdown too
        if stopping:
            print(f"{name}: stopping on a signal (it interrupted rclpy: {type(exc).__name__}: {exc})",
                  file=sys.stderr, flush=True)
    finally:
        stopping.append("cleanup")  # from here on signals are ignored: the shutdown below runs to its end
        for step in ((lambda: on_exit(node)) if on_exit is not None else None,
                     executor.shutdown if executor is not None else None, node.destroy_node, rclpy.try_shutdown):
            if step is None:
                continue
            try:
                step()
            except (StopSignal, KeyboardInterrupt):  # a signal that arrived before the flag above
                pass
        # the process is exiting: a late signal must not kill the interpreter's own finalisation (it
        # restores the default handlers of Python-level ones, not of ignored signals)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    return 0


def _autostart(node) -> None:
    """Configure and activate a lifecycle node whose ``autostart`` parameter is true."""
    from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

    if not isinstance(node, LifecycleNode) or not node.has_parameter("autostart") \
            or node.get_parameter("autostart").value is not True:
        return
    if node.trigger_configure() == TransitionCallbackReturn.SUCCESS:
        node.trigger_activate()
    else:
        node.get_logger().error(f"autostart: configure failed (see above); staying unconfigured. Fix the parameter "
                                f"and call {node.get_fully_qualified_name()}/change_state configure")
