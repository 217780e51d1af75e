"""kill -9 the filter of a running cruise loop, restart it, measure how long until it commands again.

    .venv/bin/python bench/restart_after_kill.py [--cycles 3] [--wait 1.0] [--profile FILE]

Starts the closed loop (march_ros.launcher, loopback DDS), and per cycle: kill -9 of
``cbf_filter``, ``--wait`` s later a new filter process with the same parameters. Printed per
cycle: restart -> the filter's "activated" log line (process start, imports, configure), restart -> first
``safe_command`` seen on DDS, restart -> first command filtered with a grid and a state
(FilterStatus reason ok/inactive/qp_infeasible), and the Fast DDS error lines in the
restarted filter's and the plant's logs (shared-memory transport errors included). The
plant summary at the end gives the violations and the watchdog's timeout steps.
``--profile`` replaces the Fast DDS profile of every child (to compare transports). ``--results`` writes
bench/results/restart_after_kill.json (bench/results.py).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from march_ros.launcher import FILTER_MODULE, ChildProcess, ClosedLoop, LoopConfig  # noqa: E402
from march_ros.ros_env import apply_loopback_env, default_domain_id  # noqa: E402

ERR = re.compile(r"\[(\w+) Error\][^\n]*")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=3)
    ap.add_argument("--wait", type=float, default=1.0, help="seconds between kill -9 and restart")
    ap.add_argument("--profile", default=None, help="Fast DDS profile XML for every child")
    ap.add_argument("--domain", type=int, default=None)
    ap.add_argument("--results", action="store_true", help="write bench/results/restart_after_kill.json")
    args = ap.parse_args()
    from bench.results import run_start

    start = run_start()
    dom = args.domain or default_domain_id()
    os.environ["ROS_DOMAIN_ID"] = str(dom)
    log_dir = tempfile.mkdtemp(prefix="march_ros_restart_")
    os.environ["ROS_LOG_DIR"] = os.path.join(log_dir, "ros_log_bench")
    if args.profile:
        os.environ["FASTDDS_DEFAULT_PROFILES_FILE"] = os.path.abspath(args.profile)
    apply_loopback_env()
    import rclpy

    from march_ros.msg import Control, FilterStatus

    per_cycle = 12.0
    cfg = LoopConfig(duration=4.0 + per_cycle * args.cycles, initial_state=(0.0, 50.0),
                     grid_cache_dir=os.path.join(log_dir, "grids"))
    loop = ClosedLoop(cfg, log_dir=log_dir, domain_id=dom)
    if args.profile:
        loop.env["FASTDDS_DEFAULT_PROFILES_FILE"] = os.path.abspath(args.profile)
    rclpy.init()
    node = rclpy.create_node("restart_bench")
    cmds, status = [], []
    node.create_subscription(Control, "/safe_command", lambda m: cmds.append(time.monotonic()), 200)
    node.create_subscription(FilterStatus, "/filter_status", lambda m: status.append((time.monotonic(), m.reason)),
                             200)

    def spin(seconds, until=None):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.01)
            if until is not None and until():
                return True
        return False

    rows = []
    try:
        loop.start(timeout=120)
        spin(60, lambda: len(cmds) >= 200)
        for k in range(args.cycles):
            flt = loop.children[[c.name.startswith("cbf_filter") for c in loop.children].index(True)] \
                if k == 0 else loop.children[-1]
            ros_args = flt.cmd[flt.cmd.index("--ros-args") + 1:]
            os.kill(flt.pid, signal.SIGKILL)
            flt.popen.wait(timeout=10)
            t_kill = time.monotonic()
            spin(args.wait)
            n0, s0 = len(cmds), len(status)
            t0 = time.monotonic()
            new = ChildProcess(f"cbf_filter_r{k}", FILTER_MODULE, ros_args, loop.env, loop.log_dir)
            loop.children.append(new)
            spin(60, lambda: len(cmds) > n0 and any(r in ("ok", "inactive", "qp_infeasible")
                                                   for _, r in status[s0:]))
            # the ROS log line carries its wall-clock stamp: "[INFO] [<seconds>] [cbf_filter]: activated: ..."
            ready = new.wait_for_or_none(r"\[([0-9]+\.[0-9]+)\] \[cbf_filter\]: activated", 5.0)
            t_ready = float(ready.group(1)) - (time.time() - time.monotonic()) if ready else float("nan")
            t_first = cmds[n0] if len(cmds) > n0 else float("nan")
            t_ok = next((t for t, r in status[s0:] if r in ("ok", "inactive", "qp_infeasible")), float("nan"))
            spin(per_cycle - (time.monotonic() - t_kill))
            errs = ERR.findall(re.sub(r"\x1b\[[0-9;]*m", "", new.log_text()))
            rows.append({"cycle": k, "restart_to_ready_s": round(t_ready - t0, 3),
                         "restart_to_first_command_s": round(t_first - t0, 3),
                         "restart_to_first_filtered_s": round(t_ok - t0, 3),
                         "kill_to_first_command_s": round(t_first - t_kill, 3),
                         "fastdds_errors_restarted_filter": sorted(set(errs))})
            print(json.dumps(rows[-1]), flush=True)
        summary = loop.wait_done(timeout=per_cycle * args.cycles + 60)
        plant_errs = ERR.findall(re.sub(r"\x1b\[[0-9;]*m", "", loop.child("cruise_plant").log_text()))
        print("PLANT_SUMMARY " + json.dumps(summary))
        print("plant Fast DDS errors:", sorted(set(plant_errs)))
    finally:
        loop.stop()
        node.destroy_node()
        rclpy.try_shutdown()
    print(f"logs: {log_dir}")
    if args.results and rows:
        from bench.results import write_results

        out = [[r["cycle"], r["restart_to_ready_s"], r["restart_to_first_command_s"], r["restart_to_first_filtered_s"],
                r["kill_to_first_command_s"], ", ".join(r["fastdds_errors_restarted_filter"]) or "none"] for r in rows]
        path = write_results("restart_after_kill", {"cycles": {"columns": [
            "cycle", "restart -> ready [s]", "restart -> first command [s]", "restart -> first filtered command [s]",
            "kill -> first command [s]", "Fast DDS errors (restarted filter)"], "rows": out}}, start=start,
            extra={"plant_summary": summary, "plant_fastdds_errors": sorted(set(plant_errs))},
            notes=f"kill -9 of the filter of the running cruise loop, a new filter {args.wait:g} s later; the plant "
                  f"counted {summary.get('violations') if summary else '?'} violations over the run")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
