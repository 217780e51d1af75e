"""Tables of ``march refine ... --json`` runs, by named suite, written to bench/results/refine_<suite>.json.

    .venv/bin/python bench/refine_table.py cruise_settings --results   # cruise 75x75, march and global, other flags
    .venv/bin/python bench/refine_table.py tube --results              # cruise, grid x --outside-cells
    .venv/bin/python bench/refine_table.py quad_schemes --results      # quadcopter from l, schemes and time steps
    .venv/bin/python bench/refine_table.py scheme_stability --results  # quadcopter 15x13x21x13, scheme x dissipation
    .venv/bin/python bench/refine_table.py quad_tube --results         # quadcopter from l with the tube
    .venv/bin/python bench/refine_table.py planar_band --results       # 6-D planar quadrotor: band floor, time steps, filter
    .venv/bin/python bench/refine_table.py --list                      # the suites and their commands

Every run is one ``march refine`` command (``march_ros.cli.main``, called in this process, so that the
numba kernels are compiled once: each command first runs untimed with ``--max-iterations 2``). The file
records, per table row, the exact commands that made it; the ``--json`` summary of every run is kept
under ``runs``. Cruise runs write their grid to out/refine_table/ and take the IoU against the exact
kernel as ``march compare F F --json`` gives it (``iou_a_exact``). Hamiltonians, iterations and kernels
are deterministic; the wall time is the solver's own (``wall_time`` of the summary).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import shlex
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.results import run_start, write_results  # noqa: E402

OUT = "out/refine_table"
#: flags whose value does not change which numba kernels a run compiles (left out of the warm-up key)
_SHAPE_FLAGS = ("--grid", "--outside-cells", "--out", "--cfl", "--eps")


def march_command(args: list[str]) -> str:
    return shlex.join([".venv/bin/march", *args])


class Runner:
    """Runs ``march`` commands in-process, warm-up first, and keeps every summary."""

    def __init__(self, dry: bool = False):
        self.dry, self.warm, self.runs = dry, set(), []

    def _call(self, args: list[str]) -> tuple[int, dict]:
        from march_ros.cli import main as march_main

        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            code = march_main(args)
        lines = [ln for ln in buf.getvalue().splitlines() if ln.startswith("{")]
        return code, (json.loads(lines[-1]) if lines else {})

    def refine(self, args: list[str]) -> dict:
        """The ``--json`` summary of ``march refine *args --json`` (plus ``command``)."""
        args = ["refine", *args, "--json"]
        cmd = march_command(args)
        if self.dry:
            print(cmd)
            return {"command": cmd}
        key = tuple(a for i, a in enumerate(args) if a not in _SHAPE_FLAGS and args[i - 1] not in _SHAPE_FLAGS)
        if key not in self.warm:
            warm = [a for i, a in enumerate(args) if a != "--out" and args[i - 1] != "--out"]
            self._call(warm + ["--max-iterations", "2"])
            self.warm.add(key)
        t0 = time.perf_counter()
        code, out = self._call(args)
        out = {"command": cmd, "exit_code": code, **out}
        self.runs.append(out)
        print(f"{time.perf_counter() - t0:7.1f} s  {out.get('stop_reason')} it={out.get('iterations')} "
              f"H={out.get('hamiltonians', 0):,} kernel={out.get('kernel_cells')}  {cmd}", flush=True)
        return out

    def compare(self, a: str, b: str) -> dict:
        args = ["compare", a, b, "--json"]
        if self.dry:
            print(march_command(args))
            return {"command": march_command(args)}
        _, out = self._call(args)
        return {"command": march_command(args), **out}


def _out(suite: str, tag: str) -> str:
    return f"{OUT}/{suite}_{tag}.npz"


def _cruise(run: Runner, suite: str, tag: str, flags: list[str]) -> tuple[dict, list[str]]:
    """One cruise run with its grid written and compared with the exact kernel."""
    path = _out(suite, tag)
    r = run.refine(["--system", "cruise", *flags, "--out", path])
    cmds = [r["command"]]
    if run.dry or not r.get("out"):
        return r, cmds
    c = run.compare(path, path)
    r["iou_exact"], r["exact_cells"] = c.get("iou_a_exact"), c.get("exact_cells")
    return r, cmds + [c["command"]]


def _iou(v) -> float | str:
    return "" if v is None else round(float(v), 5)


def cruise_settings(run: Runner, args) -> tuple[dict, str]:
    rows_flags = [("(config: `outside_cells` 9)", []), ("`--outside-cells 6`", ["--outside-cells", "6"]),
                  ("`--outside-cells 3`", ["--outside-cells", "3"]),
                  ("`--outside-cells none` (no tube)", ["--outside-cells", "none"]),
                  ("`--time-step uniform`", ["--time-step", "uniform"])]
    rows, cmds = [], []
    for i, (label, flags) in enumerate(rows_flags):
        m, cm = _cruise(run, "cruise_settings", f"{i}_march", ["--solver", "march", *flags])
        g, cg = _cruise(run, "cruise_settings", f"{i}_global", ["--solver", "global", *flags])
        cmds.append(cm + cg)
        if run.dry:
            continue
        rows.append([label, m["hamiltonians"], g["hamiltonians"], f"{g['hamiltonians'] / m['hamiltonians']:.1f}x",
                     m["iterations"], g["iterations"], m["kernel_cells"], g["kernel_cells"], _iou(m.get("iou_exact")),
                     _iou(g.get("iou_exact")), m["leaky_cells"], g["leaky_cells"], round(m["wall_time"], 3),
                     round(g["wall_time"], 3)])
    cols = ["flags", "H march", "H global", "H global / march", "iterations march", "iterations global",
            "kernel march", "kernel global", "IoU march/exact", "IoU global/exact", "leaky march",
            "leaky global", "wall march [s]", "wall global [s]"]
    return {"runs": {"columns": cols, "rows": rows, "commands": cmds}}, \
        "cruise 75x75 (config/cruise.yaml), march and global with the same flags; one run each"


def tube(run: Runner, args) -> tuple[dict, str]:
    widths = [("no tube", "none"), ("3 cells", "3"), ("6 cells", "6"), ("9 cells (config)", "9"), ("12 cells", "12")]
    grids = [int(n) for n in args.tube_grids.split(",")]
    big = {int(n) for n in args.tube_big.split(",") if n}
    rows, cmds = [], []
    for n in grids + sorted(big):
        row, rc = [f"{n}x{n}"], []
        for label, w in widths:
            if n in big and w not in ("none", "9"):
                row.append("not run")
                continue
            r, c = _cruise(run, "tube", f"{n}_{w}", ["--solver", "march", "--grid", f"{n},{n}", "--outside-cells", w])
            rc += c
            if not run.dry:
                row.append(f"{r['hamiltonians']:,} H, {r['kernel_cells']}, {_iou(r.get('iou_exact'))}")
        rows.append(row)
        cmds.append(rc)
    return {"cells": {"columns": ["grid", *[w[0] for w in widths]], "rows": rows, "commands": cmds}}, \
        ("cruise (config/cruise.yaml), the march; each cell: Hamiltonians, kernel cells, IoU against the exact "
         "kernel; one run each")


def _inside(path: str, ref: str) -> float | str:
    """Share of the kernel of ``path`` that lies inside the kernel of ``ref`` (both .npz)."""
    from march_ros.value_grid import ValueGrid

    try:
        a, b = ValueGrid.load(path).values >= 0, ValueGrid.load(ref).values >= 0
    except (OSError, ValueError):
        return ""
    return round(100.0 * np.count_nonzero(a & b) / max(np.count_nonzero(a), 1), 2)


def quad_schemes(run: Runner, args) -> tuple[dict, str]:
    base = ["--config", "config/quadcopter.yaml"]
    specs = [("`--scheme first` (upwind)", ["--scheme", "first"]), ("`--scheme eno2`", ["--scheme", "eno2"]),
             ("`--scheme weno3`", ["--scheme", "weno3"]), ("`--scheme weno5` (config)", ["--scheme", "weno5"]),
             ("`--scheme weno5 --dissipation upwind`", ["--scheme", "weno5", "--dissipation", "upwind"]),
             ("`--cfl 0.75`", ["--cfl", "0.75"]), ("`--time-step local --cfl 0.75`", ["--time-step", "local", "--cfl", "0.75"]),
             ("`--time-step local --cfl 0.75 --solver global`",
              ["--time-step", "local", "--cfl", "0.75", "--solver", "global"])]
    ref = _out("quad_schemes", "3")
    runs, rows, cmds = [], [], []
    for i, (label, flags) in enumerate(specs):
        r = run.refine([*base, *flags, "--out", _out("quad_schemes", str(i))])
        cmds.append([r["command"]])
        runs.append((label, i, r))
    for label, i, r in runs if not run.dry else []:
        rows.append([label, r["solver"], r["stop_reason"], r["iterations"], r["hamiltonians"], round(r["wall_time"], 1),
                     r["kernel_cells"], _inside(_out("quad_schemes", str(i)), ref), r["leaky_cells"], r["certified"]])
    cols = ["flags", "solver", "stop", "iterations", "Hamiltonians", "wall [s]", "kernel cells",
            "% of the kernel inside weno5's", "leaky cells", "certified"]
    return {"runs": {"columns": cols, "rows": rows, "commands": cmds}}, \
        "quadcopter 31x25x41x25 from l (config/quadcopter.yaml), one run each"


def _kernel_iou(a: str, b: str) -> float | str:
    from march_ros.cli import kernel_iou
    from march_ros.value_grid import ValueGrid

    try:
        return round(kernel_iou(ValueGrid.load(a).values >= 0, ValueGrid.load(b).values >= 0), 5)
    except (OSError, ValueError):
        return ""


def quad_tube(run: Runner, args) -> tuple[dict, str]:
    base = ["--config", "config/quadcopter.yaml"]
    specs = [("(config: no tube)", []), ("`--outside-cells 6`", ["--outside-cells", "6"]),
             ("`--outside-cells 9`", ["--outside-cells", "9"])]
    ref = _out("quad_tube", "0")
    done, rows, cmds = [], [], []
    for i, (label, flags) in enumerate(specs):
        r = run.refine([*base, *flags, "--out", _out("quad_tube", str(i))])
        cmds.append([r["command"]])
        done.append((label, i, r))
    for label, i, r in done if not run.dry else []:
        rows.append([label, r["stop_reason"], r["iterations"], r["hamiltonians"], round(r["wall_time"], 1),
                     r["kernel_cells"], _kernel_iou(_out("quad_tube", str(i)), ref), r["leaky_cells"], r["certified"]])
    cols = ["flags", "stop", "iterations", "Hamiltonians", "wall [s]", "kernel cells", "kernel IoU with no tube",
            "leaky cells", "certified"]
    return {"runs": {"columns": cols, "rows": rows, "commands": cmds}}, \
        "quadcopter 31x25x41x25 from l (config/quadcopter.yaml), the march; one run each"


def scheme_stability(run: Runner, args) -> tuple[dict, str]:
    base = ["--config", "config/quadcopter.yaml", "--grid", "15,13,21,13", "--rk", "3", "--cfl", "0.75"]
    skip = {tuple(s.split(":")) for s in args.skip.split(",") if s}
    rows, cmds = [], []
    for scheme, name in (("first", "first"), ("eno2", "ENO2"), ("weno3", "WENO3"), ("weno5", "WENO5")):
        row, rc = [name], []
        for diss in ("llf", "upwind"):
            if (scheme, diss) in skip:
                row.append("not run")
                continue
            r = run.refine([*base, "--scheme", scheme, "--dissipation", diss])
            rc.append(r["command"])
            if not run.dry:
                stop = "" if r["stop_reason"] == "no_leaks" else f"`{r['stop_reason']}`, "
                row.append(f"{r['kernel_cells']:,} ({stop}{r['iterations']}, {r['hamiltonians']:,})")
        rows.append(row)
        cmds.append(rc)
    return {"cells": {"columns": ["scheme", "`llf`", "`upwind`"], "rows": rows, "commands": cmds}}, \
        ("quadcopter 15x13x21x13 from l, TVD-RK3 and CFL 0.75 (the config's settings at commit 63a6356); each "
         "cell: the march's kernel cells (stop reason unless no_leaks, iterations, Hamiltonians); one run each")


def _planar_config(run: Runner, n: int) -> str:
    """out/pq_<n>.yaml: config/planar_quadrotor.yaml on n^6 with V4 refined on n^4 (the 4-D run is made
    here, with config/quadcopter.yaml, into out/quadcopter_<n>.npz)."""
    import yaml

    quad = f"out/quadcopter_{n}.npz"
    run.refine(["--config", "config/quadcopter.yaml", "--grid", ",".join([str(n)] * 4), "--out", quad])
    cfg = yaml.safe_load((ROOT / "config" / "planar_quadrotor.yaml").read_text())
    cfg["grid"]["shape"] = [n] * 6
    cfg["nominal"]["path"] = quad
    path = f"out/pq_{n}.yaml"
    if not run.dry:
        (ROOT / path).write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def _witnessed_difference(path: str, ref: str, samples: int) -> str:
    """Braking witnesses (nominal_controllers/planar_braking) of ``samples`` random nodes of each kernel
    that the other does not hold: ``"a of k / b of k"`` (this kernel only / the reference only)."""
    from bench.planar_quadrotor_checks import sample_nodes
    from march_ros.nominal_controllers.planar_braking import braking_witnesses
    from march_ros.value_grid import ValueGrid

    try:
        a, b = ValueGrid.load(path), ValueGrid.load(ref)
    except (OSError, ValueError):
        return ""
    ka, kb = a.values >= 0, b.values >= 0
    out = []
    for mask in (ka & ~kb, kb & ~ka):
        if not mask.any():
            out.append("none")
            continue
        starts = sample_nodes(a.grid, mask, samples, seed=1)
        out.append(f"{int(braking_witnesses(starts, a.system_params)['witness'].sum())} of {len(starts)}")
    return " / ".join(out)


def _filter_monte_carlo(path: str, starts: int) -> tuple[str, str]:
    """The filter Monte Carlo of test/filter/test_planar_quadrotor_monte_carlo.py on the grid ``path``:
    ``("violations of starts (without the filter)", "infeasible QPs of steps, smallest box margin")``."""
    from bench.planar_quadrotor_checks import filter_monte_carlo
    from march_ros.value_grid import ValueGrid

    try:
        vg = ValueGrid.load(path)
    except (OSError, ValueError):
        return "", ""
    bare, f = filter_monte_carlo(vg, starts)
    return (f"{f['violating_starts']} of {len(f['violating'])} ({bare['violating_starts']})",
            f"{f['reasons'].get('qp_infeasible', 0)} of {f['steps']}, {float(f['min_margin'].min()):.3f} m")


def planar_band(run: Runner, args) -> tuple[dict, str]:
    specs = [("(config: symmetric band, uniform steps)", []),
             ("`--band-below auto`", ["--band-below", "auto"]),
             ("`--band-below auto --time-step local`", ["--band-below", "auto", "--time-step", "local"])]
    rows, cmds = [], []
    for n in [int(k) for k in args.planar_grids.split(",")]:
        cfg = _planar_config(run, n)
        ref = _out("planar_band", f"{n}_0")
        for i, (label, flags) in enumerate(specs):
            path = _out("planar_band", f"{n}_{i}")
            r = run.refine(["--config", cfg, *flags, "--out", path])
            cmds.append([r["command"]])
            if run.dry:
                continue
            cert = r.get("certificate") or {}
            rows.append([f"{n}^6", label, r["stop_reason"], r["iterations"], r["hamiltonians"],
                         round(r["wall_time"], 1), r["kernel_cells"], _kernel_iou(path, ref),
                         "" if i == 0 else _witnessed_difference(path, ref, args.witness_samples),
                         round(float(cert.get("below") or 0.0), 3), r["leaky_cells"], r["certified"],
                         *_filter_monte_carlo(path, args.planar_starts)])
    cols = ["grid", "flags", "stop", "iterations", "Hamiltonians", "wall [s]", "kernel cells",
            "kernel IoU with the symmetric band", "witnessed: only in this kernel / only in the symmetric band's",
            "band floor", "leaky cells", "certified", "filter Monte Carlo: violating starts (without the filter)",
            "infeasible QPs of filter steps, smallest box margin"]
    return {"runs": {"columns": cols, "rows": rows, "commands": cmds}}, \
        ("planar quadrotor n^6 (config/planar_quadrotor.yaml as out/pq_n.yaml, V4 refined on n^4 with "
         "config/quadcopter.yaml), the march; witnesses: the braking family, RK4 at 100 Hz for 10 s, on random "
         "nodes of each difference; filter Monte Carlo: test/filter/test_planar_quadrotor_monte_carlo.py's (seed 11, "
         "2.5 s at 100 Hz); one run each")


SUITES = {"cruise_settings": cruise_settings, "tube": tube, "quad_schemes": quad_schemes,
          "scheme_stability": scheme_stability, "quad_tube": quad_tube, "planar_band": planar_band}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("suites", nargs="*", metavar="SUITE", help=f"{', '.join(SUITES)} (default: all)")
    ap.add_argument("--list", action="store_true", help="print the commands of the suites, run nothing")
    ap.add_argument("--tube-grids", default="75,201,401,601", help="tube: grids with every width")
    ap.add_argument("--tube-big", default="1201", help="tube: grids run without the tube and with 9 cells only")
    ap.add_argument("--skip", default="first:llf", help="scheme_stability: scheme:dissipation cells not run "
                    "(first:llf takes hundreds of millions of Hamiltonians to an empty kernel)")
    ap.add_argument("--planar-grids", default="9,13", help="planar_band: n of the n^6 grids")
    ap.add_argument("--witness-samples", type=int, default=150, help="planar_band: witnessed nodes per difference")
    ap.add_argument("--planar-starts", type=int, default=40, help="planar_band: filter Monte Carlo starts per grid")
    ap.add_argument("--results", action="store_true", help="write bench/results/refine_<suite>.json")
    args = ap.parse_args()
    unknown = [s for s in args.suites if s not in SUITES]
    if unknown:
        ap.error(f"unknown suite(s) {unknown}; choose from {list(SUITES)}")
    os.chdir(ROOT)  # the commands name config/ and out/ relative to the checkout
    Path(ROOT / OUT).mkdir(parents=True, exist_ok=True)
    for suite in args.suites or list(SUITES):
        run = Runner(dry=args.list)
        start = run_start()
        tables, notes = SUITES[suite](run, args)
        if args.results and not args.list:
            argv = [sys.argv[0], suite, *[a for a in sys.argv[1:] if a not in SUITES]]
            path = write_results(f"refine_{suite}", tables, notes=notes, argv=argv, start=start,
                                 extra={"runs": run.runs})
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
