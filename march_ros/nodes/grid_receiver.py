"""The cbf_filter's grid receiver: a child process that takes ValueGrid messages off DDS.

Why a process: taking a large ValueGrid in rclpy holds the Python GIL for the
whole deserialisation (3000x3000 float64: 0.15-0.25 s measured here), which
stalls every other thread of the process, the command path included. This
child does the take and the structural decode (:func:`msg_to_value_grid`)
and hands each grid to the filter as an atomic, checksummed ``.npz``
(:meth:`ValueGrid.save`); the filter loads and validates it in a thread of
its own, which leaves the GIL free between numpy calls.

Protocol (lines): stdin ``SUB <topic>`` (subscribe, reliable + transient_local,
depth 1, replacing any earlier subscription) and ``UNSUB``; stdout ``READY``,
``GRID <path>`` (the filter loads the file and deletes it) and ``ERROR <text>``
(a message that does not decode, the text names the field). The child exits
when its stdin closes (the filter stopped or was killed) and removes its
folder. It takes the loopback environment from the filter.
"""
from __future__ import annotations

import os
import shutil
import sys
import tempfile
import threading

from march_ros.ros_env import apply_loopback_env


def main() -> int:
    apply_loopback_env()
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from march_ros.msg import ValueGrid as ValueGridMsg
    from march_ros.nodes.conversions import msg_to_value_grid

    name = sys.argv[1] if len(sys.argv) > 1 else "cbf_filter_grid_rx"
    namespace = sys.argv[2] if len(sys.argv) > 2 else "/"
    qos = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    folder = tempfile.mkdtemp(prefix="march_ros_grid_rx_")
    out_lock = threading.Lock()
    seq = [0]

    def emit(line: str) -> None:
        with out_lock:
            sys.stdout.write(line.replace("\n", " ") + "\n")
            sys.stdout.flush()

    rclpy.init(args=[])
    node = rclpy.create_node(name, namespace=namespace, use_global_arguments=False,
                             start_parameter_services=False)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    state = {"sub": None}

    def on_grid(msg):
        try:
            vg = msg_to_value_grid(msg)
        except Exception as exc:  # the message does not decode: the text names the field
            emit(f"ERROR {exc}")
            return
        seq[0] += 1
        try:
            path = vg.save(os.path.join(folder, f"grid-{seq[0]}.npz"))
        except Exception as exc:
            emit(f"ERROR ValueGrid: cannot be handed over ({type(exc).__name__}: {exc})")
            return
        emit(f"GRID {path}")

    def control():
        for line in sys.stdin:  # EOF: the filter is gone
            cmd, _, arg = line.strip().partition(" ")
            if cmd == "SUB" and arg:
                if state["sub"] is not None:
                    node.destroy_subscription(state["sub"])
                state["sub"] = node.create_subscription(ValueGridMsg, arg, on_grid, qos)
            elif cmd == "UNSUB" and state["sub"] is not None:
                node.destroy_subscription(state["sub"])
                state["sub"] = None
        rclpy.try_shutdown()

    threading.Thread(target=control, name="control", daemon=True).start()
    emit("READY")
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            node.destroy_node()
        except Exception:
            pass
        rclpy.try_shutdown()
        shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
