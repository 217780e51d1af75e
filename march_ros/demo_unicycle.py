"""Demo: the unicycle ground robot over loopback DDS, with a box that appears on its path.

``python -m march_ros.demo --system unicycle [--duration 25] [--grid-shape 31 31 24] [--no-filter]
[--out out/demo_unicycle.png]``

Starts the refiner (config/unicycle.yaml on the small grid), the cbf_filter
(state from nav_msgs/Odometry, geometry_msgs/Twist in and out, the kernel slice
at the robot's heading on ``kernel_slice``), the goal-seeking nominal (it
drives straight at the goal behind the pillar) and the unicycle plant as
separate processes. Once the robot moves, a box appears on its straight path
(``/refiner/obstacles``): the refiner re-refines warm-started and the filter
swaps the new grid in. Prints the plant's summary and the grid swap, writes a
figure (the trajectory over the kernel slices at heading 0 before and after the
box appears, the obstacles) and exits 1 if the robot collided (0 otherwise, 2
on a start failure). With ``--no-filter`` the nominal drives the plant
directly. This process sets the same loopback environment as its children
before rclpy is imported.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

from .filter.safety_filter import hold_time_for
from .ros_env import default_domain_id, loopback_env, source_root

__all__ = ["main", "CRATE"]

#: the box that appears, on the straight line from the start to the goal, before the pillar
#: plant rate (Hz) and watchdog (s); the filter's hold_time covers the plant's whole hold,
#: hold_time_for(COMMAND_TIMEOUT, PLANT_RATE) = 0.56 s (docs/filter.md, "How long a command is held")
PLANT_RATE = 50.0
COMMAND_TIMEOUT = 0.5
CRATE = {"name": "crate", "box": {"lo": [-0.2, -0.15], "hi": [0.0, 0.15]}}
GOAL = [1.6, 0.0]
X0 = [-1.2, 0.0, 0.0]


def plot_unicycle(traj, before, after, obstacles, appeared_at, path: str, title: str) -> str:
    """Two panels: the kernel slice at heading 0 before and after the box appears, the obstacles and
    the trajectory (before / after the appearance) on both."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from .nodes.kernel_slice import kernel_slice

    fig, axes = plt.subplots(1, 2, figsize=(11, 5.2))
    for ax, vg, label in zip(axes, (before, after), ("before the box appears", "after (warm-started)")):
        g = vg.grid
        mask = kernel_slice(g, vg.values, 0.0)
        ax.contourf(g.axes[0], g.axes[1], mask.T.astype(float), levels=[0.5, 1.5], colors=["#cfe8cf"])
        ax.contour(g.axes[0], g.axes[1], mask.T.astype(float), levels=[0.5], colors=["green"], linewidths=1)
        for ob in obstacles:
            if ob.kind == "circle":
                ax.add_patch(plt.Circle(ob.center, ob.radius, color="0.4"))
            else:
                ax.add_patch(plt.Rectangle(ob.lo, ob.hi[0] - ob.lo[0], ob.hi[1] - ob.lo[1],
                                           color="firebrick" if ob.name == CRATE["name"] else "0.4"))
        t, x, y = traj[:, 0], traj[:, 1], traj[:, 2]
        k = np.searchsorted(t, appeared_at) if appeared_at is not None else len(t)
        ax.plot(x[:k + 1], y[:k + 1], color="tab:blue", lw=1.5, label="before")
        ax.plot(x[k:], y[k:], color="tab:orange", lw=1.5, label="after the box appears")
        ax.plot(x[0], y[0], "ko", ms=4)
        ax.plot(*GOAL, "k*", ms=10, label="goal")
        ax.set_xlim(g.lo[0], g.hi[0])
        ax.set_ylim(g.lo[1], g.hi[1])
        ax.set_aspect("equal")
        ax.set_title(f"kernel at heading 0, {label}", fontsize=10)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    axes[0].legend(loc="lower left", fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m march_ros.demo --system unicycle",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=25.0, help="simulated seconds (default 25)")
    ap.add_argument("--grid-shape", type=int, nargs=3, default=[31, 31, 24], help="refiner grid (default 31 31 24)")
    ap.add_argument("--margin", type=float, default=0.05, help="filter margin (default 0.05, for the coarse grid)")
    ap.add_argument("--no-filter", action="store_true", help="wire the nominal command straight to the plant")
    ap.add_argument("--out", default="out/demo_unicycle.png", help="figure file")
    ap.add_argument("--log-dir", default="out/demo_unicycle_logs", help="node logs")
    args = ap.parse_args(argv)
    if not args.duration > 0 or min(args.grid_shape) < 5:
        ap.error("need --duration > 0 and every --grid-shape entry >= 5")
    root = source_root() or Path.cwd()
    from .launcher import ChildProcess
    from .config_files import resolve_config
    from .problem import RefineProblem

    config = resolve_config("config/unicycle.yaml")
    log_dir = Path(args.log_dir).resolve()
    grids = log_dir / "grids"
    grids.mkdir(parents=True, exist_ok=True)
    for old in grids.glob("*.npz"):
        old.unlink()
    env = loopback_env(domain_id=default_domain_id(), log_dir=str(log_dir / "ros_log"), base=dict(os.environ))
    env["PYTHONUNBUFFERED"] = "1"
    os.environ.update(env)
    problem = RefineProblem.from_file(config)
    traj_file = log_dir / "trajectory.csv"
    pf = log_dir / "params.yaml"
    import yaml

    pf.write_text(yaml.safe_dump({
        "cbf_filter": {"ros__parameters": {
            "system": "unicycle", "system_params_json": json.dumps(problem.dynamics.params),
            "state_message": "odometry", "command_message": "twist", "margin": float(args.margin),
            "hold_time": hold_time_for(COMMAND_TIMEOUT, PLANT_RATE), "kernel_slice_topic": "kernel_slice"}},
        "unicycle_plant": {"ros__parameters": {
            "config": config, "initial_state": X0, "wait_for_command": True, "rate": PLANT_RATE,
            "command_timeout": COMMAND_TIMEOUT,
            "duration": float(args.duration), "log_file": str(traj_file), "extra_obstacles": json.dumps([CRATE])}},
        "unicycle_nominal": {"ros__parameters": {
            "waypoints": GOAL, "cmd_vel_topic": "cmd_vel" if args.no_filter else "cmd_vel_nominal"}},
        "refiner": {"ros__parameters": {
            "config_file": config, "grid_shape": list(args.grid_shape), "output_dir": str(grids)}}}))
    ros = ["--params-file", str(pf)]
    children = []

    def spawn(name, module):
        c = ChildProcess(name, f"march_ros.nodes.{module}", ros, env, log_dir)
        children.append(c)
        return c

    import rclpy
    from nav_msgs.msg import Odometry
    from std_msgs.msg import String

    from .nodes.standard_messages import odometry_to_state

    rclpy.init()
    node = rclpy.create_node(f"unicycle_demo_{os.getpid()}")
    odom = []
    node.create_subscription(Odometry, "odom", lambda m: odom.append(odometry_to_state(m)), 50)
    pub = node.create_publisher(String, "/refiner/obstacles", 10)
    summary, appeared_at, swapped = None, None, None
    try:
        refiner = spawn("refiner", "refiner_node")
        refiner.wait_for(r"published value grid (\w+)", 300)
        if not args.no_filter:
            flt = spawn("cbf_filter", "filter_node")
            first = flt.wait_for(r"accepted ValueGrid: .*problem_hash=(\w+)", 120).group(1)
        spawn("unicycle_nominal", "unicycle_nominal").wait_for(r"unicycle_nominal ready", 60)
        plant = spawn("unicycle_plant", "unicycle_plant")
        plant.wait_for(r"unicycle_plant: x0=", 60)
        deadline = time.monotonic() + 120
        while not (odom and math.dist(odom[-1][:2], X0[:2]) > 0.05):
            rclpy.spin_once(node, timeout_sec=0.02)
            if time.monotonic() > deadline or not plant.alive():
                raise RuntimeError(f"the robot does not move; plant log:\n{plant.log_text()[-2000:]}")
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.02)
        pub.publish(String(data=json.dumps({"add": [CRATE]})))
        appeared_at = time.monotonic()
        x_appeared = odom[-1]
        print(f"box {CRATE['name']} appears at (x, y) = ({x_appeared[0]:.3f}, {x_appeared[1]:.3f})", flush=True)
        if not args.no_filter:
            m = flt.wait_for(r"accepted ValueGrid: .*problem_hash=(?!" + first + r")(\w+)", 60)
            swapped = time.monotonic() - appeared_at
            print(f"filter swapped in grid {m.group(1)} {swapped:.2f} s after the box appeared", flush=True)
        while plant.wait_for_or_none(r"^PLANT_SUMMARY (.*)$", 0.0) is None:
            rclpy.spin_once(node, timeout_sec=0.05)
            if not plant.alive():
                raise RuntimeError(f"plant exited; log:\n{plant.log_text()[-2000:]}")
        summary = json.loads(plant.wait_for(r"^PLANT_SUMMARY (.*)$", 5).group(1))
        t_plant_appeared = None
        import numpy as np

        traj = np.loadtxt(traj_file, delimiter=",", skiprows=1, ndmin=2)
        if len(traj):  # the simulated time of the appearance: the first state past the appearance point
            d = np.hypot(traj[:, 1] - x_appeared[0], traj[:, 2] - x_appeared[1])
            t_plant_appeared = float(traj[int(np.argmin(d)), 0])
    except (RuntimeError, TimeoutError) as exc:
        print(f"demo failed to run: {exc}", file=sys.stderr)
        return 2
    finally:
        for c in reversed(children):
            c.stop()
        node.destroy_node()
        rclpy.try_shutdown()
    print("PLANT_SUMMARY " + json.dumps(summary))
    from .obstacles import parse_obstacles
    from .value_grid import ValueGrid

    files = sorted(grids.glob("*.npz"), key=os.path.getmtime)
    out = None
    if len(files) >= 2:
        before, after = ValueGrid.load(str(files[0])), ValueGrid.load(str(files[-1]))
        obstacles = problem.obstacles() + parse_obstacles([CRATE])
        title = (f"unicycle {'with' if not args.no_filter else 'WITHOUT'} the filter: "
                 f"{summary['collisions']} collision steps, least margin {summary['min_margin']:.3f} m"
                 + (f", grid swapped {swapped:.2f} s after the box appeared" if swapped is not None else ""))
        out = plot_unicycle(traj, before, after, obstacles, t_plant_appeared, str(root / args.out)
                            if not os.path.isabs(args.out) else args.out, title)
        print(f"figure: {out}")
    return 1 if summary["collisions"] > 0 else 0


if __name__ == "__main__":
    sys.exit(main())
