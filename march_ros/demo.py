"""Demo: the cruise closed loop over loopback DDS, ~20 s simulated at 100 Hz.

``python -m march_ros.demo [--duration 20] [--rate 100] [--x0 0 50] [--no-filter] [--out out/demo_cruise.png]``

``python -m march_ros.demo --system quadcopter [--grid-shape 21 17 31 17] [--x0 5 0 0 0] [--duration 10]``
runs the same loop for the planar quadcopter: the grid publisher refines
config/quadcopter_neural.yaml on the small grid, the filter runs with
``system:=quadcopter`` and the quadcopter nominal/plant nodes replace the
cruise ones (plot: z(t) with the 1..9 m band, phi(t) and the thrusts;
default out/demo_quadcopter.png; exit 1 if z ever left 1 <= z <= 9).

``python -m march_ros.demo --system unicycle [--duration 25] [--no-filter]`` runs the unicycle
ground robot with standard messages and a box that appears on its path
(:mod:`march_ros.demo_unicycle`; figure out/demo_unicycle.png; exit 1 on a collision).

Starts the grid publisher, the cbf_filter, the aggressive nominal controller
and the cruise plant as separate processes (march_ros.launcher), listens to
``filter_status`` to count interventions and fallbacks, prints a summary
(duration, steps, interventions, fallbacks, min/max r, violations), writes a
plot of the trajectory over the refined kernel to ``out/demo_cruise.png`` and
exits 1 if the gap ever left 40 <= r <= 60 (0 otherwise, 2 on a start failure).
This process sets the same loopback environment as its children before rclpy
is imported.
"""
from __future__ import annotations

import argparse
import glob
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from .launcher import ClosedLoop, LoopConfig
from .ros_env import default_domain_id, source_root

__all__ = ["main", "plot_demo"]


def _load_grid(cache_dir: str):
    from .problem import RefineProblem
    from .value_grid import ValueGrid

    files = sorted(glob.glob(os.path.join(cache_dir, "*.npz")), key=os.path.getmtime)
    for f in reversed(files):
        try:
            return ValueGrid.load(f)
        except (OSError, ValueError):
            continue
    from .config_files import resolve_config

    problem = RefineProblem.from_file(resolve_config("config/cruise.yaml"))
    return problem.value_grid(problem.solve())


def plot_demo(traj: np.ndarray, vg, path: str, title: str) -> str:
    """Trajectory (v, r) over the refined kernel and the exact one; r(t) and u(t) below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dyn = vg.rebuild_system()
    v_ax, r_ax = vg.grid.axes
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12, 5))
    V, R = np.meshgrid(v_ax, r_ax, indexing="ij")
    ax0.contourf(V, R, vg.values, levels=[0, max(1e-9, float(vg.values.max()))], colors=["#cde8cd"])
    ax0.contour(V, R, vg.values, levels=[0], colors=["green"], linewidths=1.5)
    a = dyn.params["u_max"] / dyn.params["mass"]
    vv = np.linspace(0, math.sqrt(2 * a * 20), 200)
    ax0.plot(vv, dyn.params["r_min"] + vv ** 2 / (2 * a), "k--", lw=1, label="exact kernel")
    ax0.plot(-vv, dyn.params["r_max"] - vv ** 2 / (2 * a), "k--", lw=1)
    ax0.axhline(dyn.params["r_min"], color="r", lw=0.8)
    ax0.axhline(dyn.params["r_max"], color="r", lw=0.8)
    ax0.plot(traj[:, 1], traj[:, 2], "b-", lw=1.2, label="trajectory")
    ax0.plot(traj[0, 1], traj[0, 2], "bo", label="start")
    ax0.set_xlabel("v [m/s] (closing speed)")
    ax0.set_ylabel("r [m] (gap)")
    ax0.set_xlim(-12, 12)
    ax0.set_ylim(35, 65)
    ax0.legend(loc="upper right", fontsize=8)
    ax0.set_title("refined kernel (green, V >= 0) and trajectory")
    ax1.plot(traj[:, 0], traj[:, 2], "b-", label="r [m]")
    ax1.axhline(dyn.params["r_min"], color="r", lw=0.8)
    ax1.axhline(dyn.params["r_max"], color="r", lw=0.8)
    ax1.set_xlabel("t [s]")
    ax1.set_ylabel("r [m]")
    ax2 = ax1.twinx()
    ax2.plot(traj[:, 0], traj[:, 3], "0.5", lw=0.8, label="u [N]")
    ax2.set_ylabel("u [N]")
    ax1.set_title(title)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_quadcopter_demo(traj: np.ndarray, path: str, title: str, band=(1.0, 9.0)) -> str:
    """Quadcopter trajectory (CSV t,z,v_z,phi,omega,T1,T2): z(t) with the safe band, phi(t), thrusts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1, ax2) = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    ax0.plot(traj[:, 0], traj[:, 1], "b-", label="z [m]")
    for b in band:
        ax0.axhline(b, color="r", lw=0.8)
    ax0.set_ylabel("z [m]")
    ax0.set_title(title)
    ax1.plot(traj[:, 0], traj[:, 3], "g-", label="phi [rad]")
    ax1.set_ylabel("phi [rad]")
    ax2.plot(traj[:, 0], traj[:, 5], "0.3", lw=0.8, label="T1")
    ax2.plot(traj[:, 0], traj[:, 6], "0.6", lw=0.8, label="T2")
    ax2.set_ylabel("thrust [N]")
    ax2.set_xlabel("t [s]")
    ax2.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    raw = sys.argv[1:] if argv is None else list(argv)
    for i, a in enumerate(raw):  # the unicycle demo has flags of its own
        if a == "--system=unicycle" or (a == "--system" and raw[i + 1:i + 2] == ["unicycle"]):
            from .demo_unicycle import main as unicycle_main

            return unicycle_main(raw[:i] + raw[i + (1 if "=" in a else 2):])
    ap = argparse.ArgumentParser(prog="python -m march_ros.demo", description=__doc__.splitlines()[0])
    ap.add_argument("--system", choices=("cruise", "quadcopter", "unicycle"), default="cruise",
                    help="which closed loop (default cruise; unicycle: see python -m march_ros.demo_unicycle -h)")
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated seconds (default 20 cruise, 10 quadcopter)")
    ap.add_argument("--rate", type=float, default=100.0, help="plant rate in Hz (default 100)")
    ap.add_argument("--x0", type=float, nargs="+", default=None,
                    help="initial state: V R (cruise, default 0 50) or Z VZ PHI OMEGA (quadcopter, default 5 0 0 0)")
    ap.add_argument("--grid-shape", type=int, nargs="+", default=None,
                    help="grid override for the refiner (quadcopter default 21 17 31 17)")
    ap.add_argument("--no-filter", action="store_true", help="wire the nominal command straight to the plant")
    ap.add_argument("--out", default=None, help="plot file (default out/demo_cruise.png)")
    ap.add_argument("--log-dir", default=None, help="node logs (default out/demo_logs)")
    args = ap.parse_args(argv)
    root = source_root() or Path.cwd()
    quad = args.system == "quadcopter"
    out = args.out or str(root / "out" / f"demo_{args.system}.png")
    log_dir = args.log_dir or str(root / "out" / ("demo_logs" if not quad else "demo_logs_quadcopter"))
    domain = int(os.environ["ROS_DOMAIN_ID"]) if os.environ.get("ROS_DOMAIN_ID") else default_domain_id()
    over = {"rate": args.rate, "use_filter": not args.no_filter}
    if args.duration is not None:
        over["duration"] = args.duration
    elif not quad:
        over["duration"] = 20.0
    if args.x0 is not None:
        over["initial_state"] = tuple(args.x0)
    if args.grid_shape is not None:
        over["grid_shape"] = tuple(args.grid_shape)
    try:
        cfg = LoopConfig.for_system(args.system, **over)
        loop = ClosedLoop(cfg, log_dir=log_dir, domain_id=domain)
    except ValueError as exc:
        ap.error(str(exc))
    # this process joins the same loopback domain before rclpy is imported
    for key in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID", "ROS_LOG_DIR", "FASTDDS_DEFAULT_PROFILES_FILE"):
        if key in loop.env:
            os.environ[key] = loop.env[key]
    os.environ.pop("ROS_STATIC_PEERS", None)
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from march_ros.msg import FilterStatus

    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("march_demo", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    status: list = []
    node.create_subscription(FilterStatus, "filter_status", status.append, 200)
    t_wall = time.monotonic()
    summary = None
    try:
        try:
            loop.start(timeout=60)
        except (RuntimeError, TimeoutError) as exc:
            print(f"demo: the closed loop did not start: {exc}", file=sys.stderr)
            return 2
        plant = loop.child(loop.plant_name)
        deadline = time.monotonic() + cfg.duration * 2 + 30
        while time.monotonic() < deadline and plant.alive():
            ex.spin_once(timeout_sec=0.02)
            if "PLANT_SUMMARY" in plant.log_text():
                break
        summary = loop.wait_done(timeout=5)
        for _ in range(20):
            ex.spin_once(timeout_sec=0.01)
    finally:
        loop.stop()
        ex.shutdown()
        node.destroy_node()
        ctx.try_shutdown()
    wall = time.monotonic() - t_wall
    moving = [s for s in status]
    reasons: dict[str, int] = {}
    for s in moving:
        reasons[s.reason] = reasons.get(s.reason, 0) + 1
    interventions = sum(1 for s in moving if s.intervened and not s.fallback)
    fallbacks = sum(1 for s in moving if s.fallback)
    traj = np.loadtxt(loop.trajectory_file, delimiter=",", skiprows=1, ndmin=2)
    key, unit, band = ("z", "m", "1..9") if quad else ("r", "m", "40..60")
    title = (f"{'filtered' if cfg.use_filter else 'UNFILTERED'}: {summary['violations']} violation steps, "
             f"{key} in [{summary['min_' + key]:.2f}, {summary['max_' + key]:.2f}]")
    if quad:
        plot_quadcopter_demo(traj, out, title)
    else:
        plot_demo(traj, _load_grid(os.path.join(log_dir, "grids")), out, title)
    lines = [
        f"march_ros {args.system} demo (closed loop over loopback DDS)",
        f"  grid publisher     {loop.grid_module}",
        f"  filter             {'on' if cfg.use_filter else 'OFF (nominal -> plant)'}",
        f"  duration           {summary['sim_time']:.2f} s simulated at {cfg.rate:g} Hz ({wall:.1f} s wall)",
        f"  steps              {summary['steps']}",
        f"  filtered commands  {len(moving)} seen on filter_status  {reasons}",
        f"  interventions      {interventions}",
        f"  fallbacks          {fallbacks}",
        f"  min {key} / max {key}      {summary['min_' + key]:.3f} / {summary['max_' + key]:.3f} {unit}   "
        f"(safe band {band})",
        f"  violations         {summary['violations']} steps" + (
            f" (first at t={summary['first_violation_t']} s)" if summary["violations"] else ""),
        f"  plot               {out}",
        f"  node logs          {log_dir}",
    ]
    print("\n".join(lines), flush=True)
    return 1 if summary["violations"] else 0


if __name__ == "__main__":
    sys.exit(main())
