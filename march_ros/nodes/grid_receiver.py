"""The cbf_filter's grid receiver: a child process that takes ValueGrid messages off DDS.

Why a process: taking a large ValueGrid in rclpy holds the Python GIL for the
whole deserialisation (3000x3000 float64: 0.15-0.25 s measured here), which
stalls every other thread of the process, the command path included. This
child does the take, the structural decode (:func:`msg_to_value_grid`) and
the certificate recomputed from the values (:func:`recertify`, seconds for a 4-D
grid, GIL-holding compiled code) and hands each grid to the filter as two files written atomically
(:func:`write_handover`); the filter reads them (:func:`read_handover`, a
memory map copied with ``np.copyto``) and validates the grid in a thread of its
own; neither step holds the GIL for long (an ``.npz`` with its sha256 check did:
0.11 s for 3000x3000).

Protocol (lines): stdin ``SUB <topic>`` (subscribe, reliable + transient_local,
depth 1, replacing any earlier subscription) and ``UNSUB``; stdout ``READY``,
``GRID <base>`` (``<base>.npy`` holds the values, ``<base>.json`` the rest; the
filter reads them with :func:`read_handover`, which deletes them) and ``ERROR <text>``
(a message that does not decode, the text names the field). The child exits
when its stdin closes (the filter stopped or was killed) and removes its
folder. It runs in the filter's ROS environment (domain, discovery range), unchanged.
"""
from __future__ import annotations

import os
import shutil
import sys
import tempfile
import threading



def write_handover(vg, base: str) -> str:
    """Write ``<base>.npy`` (the values) and then ``<base>.json`` (everything else), each atomically."""
    import json

    import numpy as np

    np.save(base + ".tmp.npy", np.ascontiguousarray(vg.values, dtype=np.float64))
    os.replace(base + ".tmp.npy", base + ".npy")
    g = vg.grid
    doc = {"lo": [float(v) for v in g.lo], "hi": [float(v) for v in g.hi], "shape": [int(n) for n in g.shape],
           "periodic": [bool(p) for p in g.periodic], "system": vg.system, "system_params": vg.system_params,
           "axis_names": list(vg.axis_names), "axis_units": list(vg.axis_units),
           "control_lo": [float(v) for v in vg.control_lo], "control_hi": [float(v) for v in vg.control_hi],
           "meta": vg.meta, "disturbance": vg.disturbance_box()}
    with open(base + ".tmp.json", "w") as fh:
        json.dump(doc, fh)
    os.replace(base + ".tmp.json", base + ".json")
    return base


def recertify(vg, max_tol: float | None = None, keep: dict | None = None) -> dict:
    """The certificate of ``vg`` recomputed from its values (its own system, rebuilt; the settings its
    message carries, the tolerance capped at ``max_tol``, default
    :data:`march_ros.filter.safety_filter.MAX_CERTIFICATE_TOL`): ``{passed, reasons, checked_cells,
    evaluated, disturbance}`` (``disturbance``: the box it was certified for, ``[lo, hi]`` or None; the
    filter refuses a verdict whose box is not the grid's).

    ``keep``: a dict this process keeps between grids. It holds the
    :class:`~march_ros.certificate.IncrementalCertifier` of the last grid certified here; the next grid
    on the same grid and system with the same scheme, boundary and dissipation re-evaluates only the
    cells whose stencil holds a value that differs, bit for bit, from that grid's (found here, from
    the values: nothing the sender says about what changed is used). The certificate is the full one,
    field for field (``evaluated`` says how many Hamiltonians that took)."""
    from march_ros.certificate import IncrementalCertifier, certificate_settings, certify_value_grid
    from march_ros.filter.safety_filter import MAX_CERTIFICATE_TOL
    dyn = vg.rebuild_system()  # with the disturbance box the grid was refined for
    certifier = None
    if keep is not None:
        s = certificate_settings(vg.meta)
        certifier = keep.get("certifier")
        if certifier is None or not certifier.matches(vg.grid, dyn, s["scheme"], s["boundary"], s["dissipation"]):
            certifier = IncrementalCertifier(vg.grid, dyn, s["scheme"], s["boundary"], s["dissipation"])
            keep["certifier"] = certifier if certifier.incremental else None
    c, s = certify_value_grid(vg, dyn, max_tol=MAX_CERTIFICATE_TOL if max_tol is None else max_tol,
                              certifier=certifier)
    return {"passed": bool(c.passed), "reasons": c.reasons(), "checked_cells": int(c.band_cells),
            "tol": float(s["tol"]), "disturbance": vg.disturbance_box(),
            "evaluated": int(certifier.evaluated) if certifier is not None else int(c.band_cells)}


def read_handover(base: str):
    """The ValueGrid written by :func:`write_handover`; both files are removed. The values are copied
    from a memory map with ``np.copyto`` (which releases the GIL), so reading a large grid never
    holds up the other threads of the reader."""
    import json

    import numpy as np

    from march_ros.grid import Grid
    from march_ros.value_grid import ValueGrid

    try:
        with open(base + ".json") as fh:
            d = json.load(fh)
        mm = np.load(base + ".npy", mmap_mode="r", allow_pickle=False)
        values = np.empty(mm.shape, dtype=np.float64)
        np.copyto(values, mm)
        del mm
    finally:
        for ext in (".json", ".npy"):
            try:
                os.unlink(base + ext)
            except OSError:
                pass
    grid = Grid(d["lo"], d["hi"], d["shape"], d["periodic"])
    box = d.get("disturbance")
    disturbance = {} if box is None else {"disturbance_lo": np.array(box[0], dtype=float),
                                          "disturbance_hi": np.array(box[1], dtype=float)}
    return ValueGrid(grid=grid, values=values.reshape(grid.shape), system=d["system"],
                     system_params=d["system_params"], axis_names=d["axis_names"], axis_units=d["axis_units"],
                     control_lo=np.array(d["control_lo"], dtype=float),
                     control_hi=np.array(d["control_hi"], dtype=float), meta=d["meta"], **disturbance)


def main() -> int:
    try:  # background work: never take the cores from the filter's command path
        os.nice(10)
    except OSError:
        pass
    try:
        import numba

        numba.set_num_threads(1)
    except Exception:
        pass
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from march_ros.msg import ValueGrid as ValueGridMsg
    from march_ros.nodes.conversions import msg_to_value_grid
    from march_ros.nodes.qos import LATCHED_QOS

    name = sys.argv[1] if len(sys.argv) > 1 else "cbf_filter_grid_rx"
    namespace = sys.argv[2] if len(sys.argv) > 2 else "/"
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
    kept: dict = {}  # the certifier of the last grid certified here (reused for the next one)

    def on_grid(msg):
        try:
            vg = msg_to_value_grid(msg)
        except Exception as exc:  # the message does not decode: the text names the field
            emit(f"ERROR {exc}")
            return
        try:  # the certificate, recomputed from the values here, off the filter's process and GIL
            vg.meta["receiver_certificate"] = recertify(vg, keep=kept)
        except Exception as exc:  # a failed verdict; the filter's own checks name the field first
            vg.meta["receiver_certificate"] = {
                "passed": False, "reasons": [f"it cannot be recomputed ({type(exc).__name__}: {exc})"]}
        seq[0] += 1
        try:
            base = write_handover(vg, os.path.join(folder, f"grid-{seq[0]}"))
        except Exception as exc:
            emit(f"ERROR ValueGrid: cannot be handed over ({type(exc).__name__}: {exc})")
            return
        emit(f"GRID {base}")

    def control():
        for line in sys.stdin:  # EOF: the filter is gone
            cmd, _, arg = line.strip().partition(" ")
            if cmd == "SUB" and arg:
                if state["sub"] is not None:
                    node.destroy_subscription(state["sub"])
                state["sub"] = node.create_subscription(ValueGridMsg, arg, on_grid, LATCHED_QOS)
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
