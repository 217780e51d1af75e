"""Closed loop over loopback DDS at 100, 500, 1000 Hz: achieved rate and latency.

Runs march_ros.launcher.ClosedLoop (grid publisher, cbf_filter, nominal_controller,
cruise_plant as separate processes) for a few seconds per setting. The plant
measures, for every safe command it receives, the time from the state stamp the
filter copied into the command to the receipt (state -> nominal -> filter ->
plant, two DDS hops plus the filter), and its achieved step rate. Prints a
table; nothing is asserted.

    PYTHONPATH=. .venv/bin/python bench/closed_loop_rate.py [--seconds 4] [--rates 100 500 1000]
                                                            [--executors single multi] [--results]

``--results`` writes bench/results/closed_loop_rate.json (bench/results.py).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from march_ros.launcher import ClosedLoop, LoopConfig  # noqa: E402
from march_ros.ros_env import default_domain_id  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=4.0, help="wall seconds per run (approx.)")
    ap.add_argument("--rates", type=float, nargs="+", default=[100.0, 500.0, 1000.0])
    ap.add_argument("--executors", nargs="+", default=["single"],
                    help="single and/or multi (the nominal's and the plant's executor)")
    ap.add_argument("--results", action="store_true", help="write bench/results/closed_loop_rate.json")
    args = ap.parse_args()
    from bench.results import run_start

    start = run_start()
    base = Path(tempfile.mkdtemp(prefix="march_ros_bench_"))
    cache = str(base / "grids")
    rows = []
    for ex in args.executors:
        for rate in args.rates:
            cfg = LoopConfig(rate=rate, duration=args.seconds, initial_state=(0.0, 50.0), executor=ex,
                             grid_cache_dir=cache, command_timeout=max(0.05, 20.0 / rate))
            loop = ClosedLoop(cfg, log_dir=str(base / f"{ex}_{int(rate)}"), domain_id=default_domain_id())
            try:
                loop.start(timeout=60)
                s = loop.wait_done(timeout=args.seconds * 10 + 30)
            except (RuntimeError, TimeoutError) as exc:
                print(f"{ex} {rate:g} Hz: failed: {exc}", file=sys.stderr)
                s = None
            finally:
                loop.stop()
            if s:
                rows.append((ex, rate, s))
                print(f"done {ex} {rate:g} Hz: {s['achieved_rate_hz']} Hz, p50 {s['latency_ms_p50']} ms, "
                      f"p99 {s['latency_ms_p99']} ms", file=sys.stderr)
    print(f"\nclosed loop over loopback DDS (4 processes), ~{args.seconds:g} s per run; latency = state stamp "
          "-> safe command received by the plant")
    print(f"{'executor':<9}{'target Hz':>10}{'achieved Hz':>13}{'steps':>7}{'cmds':>7}{'timeouts':>9}"
          f"{'p50 [ms]':>10}{'p99 [ms]':>10}{'violations':>11}")
    for ex, rate, s in rows:
        print(f"{ex:<9}{rate:>10g}{s['achieved_rate_hz']:>13.1f}{s['steps']:>7}{s['commands']:>7}"
              f"{s['timeouts']:>9}{s['latency_ms_p50']:>10.3f}{s['latency_ms_p99']:>10.3f}{s['violations']:>11}")
    if args.results and rows:
        from bench.results import write_results

        out = [[ex, rate, round(s["achieved_rate_hz"], 1), s["steps"], s["commands"], s["timeouts"],
                round(s["latency_ms_p50"], 2), round(s["latency_ms_p99"], 2), s["violations"]] for ex, rate, s in rows]
        path = write_results("closed_loop_rate", {"rates": {"columns": [
            "executor", "target [Hz]", "achieved [Hz]", "steps", "commands", "timeouts", "latency p50 [ms]",
            "latency p99 [ms]", "violations"], "rows": out}}, start=start,
            notes=f"4 processes over loopback DDS, about {args.seconds:g} s per run; latency: state stamp -> safe "
                  "command received by the plant")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
