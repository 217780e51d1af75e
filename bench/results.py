"""Benchmark results as files: what a run measured, with the command, the commit and the machine.

A benchmark run with ``--results`` writes ``bench/results/<name>.json``::

    {"name": ..., "command": "...", "commit": "abc1234", "dirty": false, "machine": "...",
     "load_average": 1.2, "load_average_start": 0.9, "date": "2026-12-21T18:00:00Z", "notes": "...",
     "tables": {"<table>": {"columns": [...], "rows": [[...], ...], "commands": [[...], ...]}}}

``commands`` (optional) gives, per row, the exact commands that measured it (``bench/refine_table.py``);
``load_average`` is the 1-min load average at the end, ``load_average_start`` (optional) at the start.

``scripts/render_benchmarks.py`` writes every ``<!-- results: <name>/<table> -->`` block of
docs/benchmarks.md from those files, and ``test/project/test_benchmarks_page.py`` fails when a
block differs from its file. No ROS imports.
"""
from __future__ import annotations

import datetime
import json
import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path

__all__ = ["RESULTS_DIR", "machine", "git_commit", "run_start", "write_results", "load_results"]

ROOT = Path(__file__).resolve().parent.parent
RESULTS_DIR = ROOT / "bench" / "results"


def machine() -> str:
    """``<cpu model>, <n> cores, <system>`` of this machine."""
    model = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{model or 'unknown CPU'}, {os.cpu_count()} cores, {platform.system()}"


#: the folders whose files decide what a benchmark measures (a change elsewhere, e.g. docs, is not "dirty")
CODE = ("march_ros", "bench", "config", "scripts", "setup.py", "requirements.txt")


def git_commit() -> tuple[str, bool]:
    """(short commit of the checkout, whether the tracked files of :data:`CODE` differ from it); ('unknown',
    True) outside git."""
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                                text=True, check=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", *CODE],
                                    cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip())
        return commit, dirty
    except (OSError, subprocess.CalledProcessError):
        return "unknown", True


def run_start() -> dict:
    """The commit, dirty flag and load average when a run starts: call it before measuring and pass it to
    :func:`write_results`, so that the file names the code that ran even if the tree changes meanwhile."""
    commit, dirty = git_commit()
    return {"commit": commit, "dirty": dirty, "load_average_start": round(os.getloadavg()[0], 2)}


def write_results(name: str, tables: dict, notes: str = "", argv: list[str] | None = None,
                  start: dict | None = None, extra: dict | None = None) -> Path:
    """Write ``bench/results/<name>.json`` (see the module docstring); returns its path. ``start`` is
    :func:`run_start` taken before the run (without it, the commit is read now); ``extra`` adds keys (raw
    records of the runs, e.g. ``runs``)."""
    if start is None:
        commit, dirty = git_commit()
        start = {"commit": commit, "dirty": dirty}
    argv = sys.argv if argv is None else argv
    script = os.path.relpath(os.path.abspath(argv[0]), ROOT) if argv else name
    doc = {"name": name, "command": shlex.join([".venv/bin/python", script, *argv[1:]]), "commit": start["commit"],
           "dirty": start["dirty"], "machine": machine(), "load_average": round(os.getloadavg()[0], 2),
           "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"), "notes": notes,
           "tables": tables}
    if "load_average_start" in start:
        doc["load_average_start"] = start["load_average_start"]
    doc.update(extra or {})
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    path = RESULTS_DIR / f"{name}.json"
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return path


def load_results(name: str) -> dict:
    """The results file ``bench/results/<name>.json``."""
    return json.loads((RESULTS_DIR / f"{name}.json").read_text())
